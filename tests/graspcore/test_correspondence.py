"""The correspondence Markov network and loopy belief propagation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from graspcore.correspondence import (
    CorrespondenceParams,
    correspond,
    landmark_costs,
    landmark_relabel,
    loopy_bp,
    pairwise_potentials,
    refine,
)
from graspcore.errors import GraspError
from graspcore.features import FeatureParams, compute_features
from graspcore.mesh_io import mesh_from_arrays
from tests.graspcore.test_features import blob, rot_z


@pytest.fixture(scope="module")
def body():
    return blob()


@pytest.fixture(scope="module")
def demo(body):
    return compute_features(body, 40, seed=0)


def test_identical_mesh_and_samples_give_the_identity_quickly(demo):
    c = correspond(demo, demo)
    assert np.array_equal(c.new_samples, np.arange(demo.n_samples))
    assert np.array_equal(c.new_vertices, demo.sample_vertices)
    assert np.array_equal(c.demo_vertices, demo.sample_vertices)
    assert c.converged and c.iterations <= 5  # thesis section 6.2.3
    assert not c.new_vertices.flags.writeable


def test_rotation_about_z_maps_samples_to_their_images(body, demo):
    angle = 2.1
    r = rot_z(angle)
    moved = body.transformed(r)
    new = compute_features(moved, 250, seed=7)  # other samples: the identity is not available
    c = correspond(demo, new)
    truth = demo.points @ r[:3, :3].T
    err = np.linalg.norm(moved.vertices[c.new_vertices] - truth, axis=1) / moved.scale
    assert np.mean(err <= 0.05) >= 0.95
    # with refinement onto the full mesh the error shrinks below the sample spacing
    cr = correspond(demo, new, new_mesh=moved)
    err_r = np.linalg.norm(moved.vertices[cr.new_vertices] - truth, axis=1) / moved.scale
    assert np.mean(err_r <= 0.05) >= 0.95
    assert err_r.mean() < err.mean()
    assert np.allclose(cr.new_points, moved.vertices[cr.new_vertices])


def test_beliefs_are_distributions(body, demo):
    new = compute_features(body.transformed(rot_z(0.7)), 90, seed=3)
    c = correspond(demo, new, params=CorrespondenceParams(top_k=16, max_iterations=3))
    assert c.beliefs.shape == (demo.n_samples, 16) == c.labels.shape
    assert (c.beliefs >= 0).all()
    np.testing.assert_allclose(c.beliefs.sum(axis=1), 1.0)
    np.testing.assert_allclose(c.confidence, c.beliefs.max(axis=1))
    assert np.array_equal(c.new_samples, c.labels[np.arange(demo.n_samples), c.beliefs.argmax(1)])
    assert c.iterations <= 2 * 3  # max_iterations bounds each of the two BP passes
    assert {"single", "pairwise", "bp", "relabel", "total"} <= set(c.seconds)


def test_bp_is_exact_on_a_tree():
    """On a chain (pairwise potentials 1 off the tree) sum-product gives the exact marginals."""
    rng = np.random.default_rng(1)
    s, k = 4, 3
    log_single = rng.normal(size=(s, k))
    psi = np.ones((s, s, k, k), dtype=np.float32)
    for i in range(s - 1):
        p = rng.random((k, k)).astype(np.float32) + 0.1
        psi[i, i + 1] = p
        psi[i + 1, i] = p.T
    belief, it, converged = loopy_bp(log_single, psi, max_iterations=30, tolerance=1e-9)
    joint = np.zeros((k,) * s)
    for x in itertools.product(range(k), repeat=s):
        v = np.exp(sum(log_single[i, x[i]] for i in range(s)))
        for i in range(s - 1):
            v *= psi[i, i + 1, x[i], x[i + 1]]
        joint[x] = v
    joint /= joint.sum()
    for i in range(s):
        marg = joint.sum(axis=tuple(a for a in range(s) if a != i))
        np.testing.assert_allclose(belief[i], marg, atol=1e-5)
    assert converged and it < 30


def test_pairwise_potentials_match_the_formulas(demo):
    labels = np.random.default_rng(0).integers(0, demo.n_samples, size=(demo.n_samples, 5))
    psi = pairwise_potentials(demo, demo, labels, 0.3, 0.4)
    i, j, a, b = 3, 7, 2, 4
    la, lb = labels[i, a], labels[j, b]
    want = np.exp(-((demo.geodesic[la, lb] - demo.geodesic[i, j]) ** 2) / (2 * 0.3**2)
                  - ((demo.cross[la, lb] - demo.cross[i, j]) ** 2) / (2 * 0.4**2))
    assert psi[i, j, a, b] == pytest.approx(want, rel=1e-5)
    np.testing.assert_allclose(psi[j, i, b, a], psi[i, j, a, b], rtol=1e-6)
    assert (psi[np.arange(demo.n_samples), np.arange(demo.n_samples)] == 0).all()


def _pair_correlations(demo, new, assigned):
    """Correlations, over all sample pairs, of the demo's geodesic distances and cross-product
    relations with those of the assigned new samples."""
    iu = np.triu_indices(demo.n_samples, 1)
    pairs = np.ix_(assigned, assigned)
    geo = np.corrcoef(new.geodesic[pairs][iu], demo.geodesic[iu])[0, 1]
    cross = np.corrcoef(new.cross[pairs][iu], demo.cross[iu])[0, 1]
    return float(geo), float(cross)


def test_mirror_image_is_not_matched_to_itself(body, demo):
    """The z-up cross relations and shape-context azimuth tell left from right.

    The bumps at +x and -y: a true map of a mirror image exists only through the reflection,
    which keeps every geodesic distance and flips the sign of every cross-product relation.
    correspond() must detect the flip and refuse it: its map keeps the geodesic distances *and*
    the handedness of the demo (cross relations agree), so it is a rotation-like map onto the
    mirror image, not the reflection (which the nearest-sample image of each mirrored demo point
    is) and not noise (where neither distances nor relations agree).
    """
    mirror = np.diag([1.0, -1.0, 1.0, 1.0])
    new = compute_features(body.transformed(mirror), 120, seed=7)
    c = correspond(demo, new)
    mirrored_truth = demo.points * [1.0, -1.0, 1.0]
    reflection = np.linalg.norm(new.points[None] - mirrored_truth[:, None], axis=2).argmin(1)
    geo_r, cross_r = _pair_correlations(demo, new, reflection)
    assert geo_r > 0.9 and cross_r < -0.9  # the reflection: distances kept, handedness flipped

    geo, cross = _pair_correlations(demo, new, c.new_samples)
    assert geo > 0.9, f"the map does not keep geodesic distances (r = {geo:.3f})"
    assert cross > 0.8, f"the map flips left and right (cross relations r = {cross:.3f})"
    err = np.linalg.norm(new.points[c.new_samples] - mirrored_truth, axis=1) / body.scale
    assert np.mean(err <= 0.05) < 0.5  # most samples are not sent to their mirror images
    assert c.converged and (c.confidence > 0).all()


def test_bad_input(demo, body):
    other = compute_features(body, 30, seed=0, params=FeatureParams(azimuth_bins=4))
    with pytest.raises(GraspError, match="feature versions"):
        correspond(demo, other)
    with pytest.raises(GraspError, match="sigma_g"):
        correspond(demo, demo, params=CorrespondenceParams(sigma_g=0.0))
    with pytest.raises(GraspError, match="damping"):
        correspond(demo, demo, params=CorrespondenceParams(damping=1.0))


def test_landmark_costs_match_the_formula(demo):
    rng = np.random.default_rng(1)
    a = rng.integers(demo.n_samples, size=demo.n_samples)
    w = rng.random(demo.n_samples)
    cost = landmark_costs(demo, demo, a, tau=0.2, cross_weight=0.5, weights=w)
    g, x = demo.geodesic, demo.cross
    for k, j in ((0, 3), (7, 7), (12, 30)):
        others = [m for m in range(demo.n_samples) if m != k]
        r = g[j, a[others]] - g[k, others]
        rc = x[j, a[others]] - x[k, others]
        term = r**2 / (r**2 + 0.2**2) + 0.5 * rc**2
        assert cost[k, j] == pytest.approx((w[others] * term).sum() / w[others].sum())


def test_landmark_scale_fits_each_sample_its_own_clipped_scale(demo):
    from types import SimpleNamespace

    rng = np.random.default_rng(2)
    a = rng.integers(demo.n_samples, size=demo.n_samples)
    w = rng.random(demo.n_samples)
    g, x = demo.geodesic, demo.cross
    cost = landmark_costs(demo, demo, a, tau=0.2, cross_weight=0.5, weights=w, max_scale=1.25)
    for k, j in ((0, 3), (7, 7), (12, 30)):
        others = [m for m in range(demo.n_samples) if m != k]
        gx = g[k, others]
        at = g[a[k], a[others]]  # the scale is fitted at k's current image, for every label j
        s = np.clip((w[others] * at * gx).sum() / (w[others] * gx * gx).sum(), 0.8, 1.25)
        r = g[j, a[others]] - s * gx
        rc = x[j, a[others]] - x[k, others]
        term = r**2 / (r**2 + 0.2**2) + 0.5 * rc**2
        assert cost[k, j] == pytest.approx((w[others] * term).sum() / w[others].sum(), rel=1e-4)
    # new geodesics 1.2x the demo's: the true labels cost nothing with the scale, more without
    same = np.arange(demo.n_samples)
    longer = SimpleNamespace(geodesic=1.2 * g, cross=x, n_samples=demo.n_samples)
    scaled = landmark_costs(demo, longer, same, max_scale=1.25)  # type: ignore[arg-type]
    plain = landmark_costs(demo, longer, same)  # type: ignore[arg-type]
    assert np.diag(scaled).max() < 1e-6 < np.diag(plain).min()
    with pytest.raises(GraspError, match="landmark_scale"):
        CorrespondenceParams(landmark_scale=0.9)


def test_landmark_relabel_recovers_the_identity_from_a_scrambled_start(demo):
    rng = np.random.default_rng(0)
    start = np.arange(demo.n_samples)
    moved = rng.choice(demo.n_samples, size=demo.n_samples // 4, replace=False)
    start[moved] = rng.permutation(start[moved])
    assert not np.array_equal(start, np.arange(demo.n_samples))
    labels, weights = landmark_relabel(demo, demo, start)
    assert np.array_equal(labels, np.arange(demo.n_samples))
    assert ((weights > 0) & (weights <= 1)).all()


def bend(v: np.ndarray, angle_deg: float = 50.0) -> np.ndarray:
    """Bend about a horizontal axis (y) so the top tilts towards +x (as bench.correspondence)."""
    z0 = v[:, 2].min()
    height = np.ptp(v[:, 2])
    radius = height / np.radians(angle_deg)
    th = (v[:, 2] - z0) / radius
    rx = radius - v[:, 0]
    return np.stack([radius - rx * np.cos(th), v[:, 1], z0 + rx * np.sin(th)], 1)


def test_relabelling_helps_on_a_bent_copy():
    tall = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(tall.vertices) * [0.03, 0.025, 0.12]
    v = v * (1 + 0.4 * np.exp(-((v - [0.03, 0, 0.06]) ** 2).sum(1) / 0.0003))[:, None]
    v = v * (1 + 0.3 * np.exp(-((v - [0, -0.025, -0.05]) ** 2).sum(1) / 0.0003))[:, None]
    body = mesh_from_arrays(v, np.asarray(tall.faces))
    bent = mesh_from_arrays(bend(v), np.asarray(tall.faces))
    d = compute_features(body, 50, seed=0)
    n = compute_features(bent, 150, seed=1)
    truth = bend(np.asarray(body.vertices))[d.sample_vertices]

    def error(params):
        c = correspond(d, n, params=params)
        return np.linalg.norm(bent.vertices[c.new_vertices] - truth, axis=1) / bent.scale

    without = error(CorrespondenceParams(relabel_iterations=0))
    with_ = error(CorrespondenceParams())
    assert with_.mean() < 0.8 * without.mean()  # 0.101 vs 0.149 when written


def test_refinement_rounds_average_out_noisy_assignments(body, demo):
    rot = rot_z(0.4)
    new = body.transformed(rot)
    truth = np.asarray(demo.points) @ rot[:3, :3].T
    spacing = float(np.sqrt(new.area / 120))
    noisy = truth + np.random.default_rng(2).normal(scale=0.5 * spacing, size=truth.shape)
    conf = np.ones(len(truth))
    err = {"noisy": np.linalg.norm(noisy - truth, axis=1).mean()}
    for rounds in (1, 2):
        _, pts = refine(demo, noisy, conf, new, search_radius=1.5 * spacing, rounds=rounds)
        err[rounds] = np.linalg.norm(pts - truth, axis=1).mean()
    assert err[1] < 0.7 * err["noisy"]
    assert err[2] < err[1]
