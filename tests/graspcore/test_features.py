"""Features of the correspondence network: sampling, shape contexts, chi^2, geodesics, cross."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh

from graspcore.errors import GraspError
from graspcore.features import (
    FEATURE_VERSION,
    FeatureParams,
    MeshFeatures,
    chi2_cost,
    compute_features,
    connected_graph,
    cross_relations,
    farthest_point_sampling,
    geodesic_matrix,
)
from graspcore.mesh_io import mesh_from_arrays


def mug_like(subdiv: float = 0.006):
    """A cylinder with a box handle on +x (not a surface of revolution), two parts."""
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=48)
    handle = trimesh.creation.box([0.03, 0.012, 0.05])
    handle.apply_translation([0.05, 0.0, 0.0])
    tm = trimesh.util.concatenate([body, handle]).subdivide_to_size(subdiv)
    return mesh_from_arrays(tm.vertices, tm.faces)


def blob(subdivisions: int = 4):
    """A connected, smooth, asymmetric body: an ellipsoid with a bump on +x and one on -y, high."""
    tm = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(tm.vertices) * [0.05, 0.04, 0.07]
    bump = 0.4 * np.exp(-((v - [0.05, 0, 0]) ** 2).sum(1) / 0.0008)
    bump += 0.3 * np.exp(-((v - [0, -0.04, 0.04]) ** 2).sum(1) / 0.0005)
    v = v * (1 + bump)[:, None]
    return mesh_from_arrays(v, np.asarray(tm.faces))


def rot_z(angle: float) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, [0, 0, 1])


# -- sampling ----------------------------------------------------------------------------------
def test_fps_includes_given_vertices_first_and_is_seeded():
    m = mug_like()
    inc = [5, 17, 5, 300]
    s = farthest_point_sampling(m.vertices, 40, include=inc, seed=3)
    assert list(s[:3]) == [5, 17, 300]
    assert len(np.unique(s)) == 40
    assert np.array_equal(s, farthest_point_sampling(m.vertices, 40, include=inc, seed=99))
    a = farthest_point_sampling(m.vertices, 40, seed=1)
    assert np.array_equal(a, farthest_point_sampling(m.vertices, 40, seed=1))
    assert not np.array_equal(a, farthest_point_sampling(m.vertices, 40, seed=2))


def test_fps_spreads_samples():
    m = mug_like()
    s = farthest_point_sampling(m.vertices, 50, seed=0)
    p = m.vertices[s]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(50)
    rnd = np.random.default_rng(0).choice(m.n_vertices, 50, replace=False)
    q = m.vertices[rnd]
    dq = np.linalg.norm(q[:, None] - q[None], axis=-1) + np.eye(50)
    assert d.min() > 2 * dq.min()


def test_fps_rejects_bad_counts():
    m = mug_like()
    with pytest.raises(GraspError, match="n_samples"):
        farthest_point_sampling(m.vertices, m.n_vertices + 1)
    with pytest.raises(GraspError, match="include_vertices"):
        farthest_point_sampling(m.vertices, 2, include=[0, 1, 2])
    with pytest.raises(GraspError, match="include_vertices"):
        farthest_point_sampling(m.vertices, 5, include=[m.n_vertices])


# -- shape contexts ----------------------------------------------------------------------------
def test_shape_contexts_sum_to_one_and_are_invariant_under_rotation_about_z():
    m = blob()
    f = compute_features(m, 30, seed=4)
    assert f.shape_contexts.shape == (30, FeatureParams().n_bins)
    np.testing.assert_allclose(f.shape_contexts.sum(axis=1), 1.0)
    g = compute_features(m.transformed(rot_z(1.3)), 30, seed=4)
    assert np.array_equal(f.sample_vertices, g.sample_vertices)
    assert np.abs(f.shape_contexts - g.shape_contexts).max() < 1e-9
    np.testing.assert_allclose(f.geodesic, g.geodesic, atol=1e-9)
    np.testing.assert_allclose(f.cross, g.cross, atol=1e-12)


def test_shape_contexts_see_a_mirror_image():
    m = blob()
    mirror = np.diag([1.0, -1.0, 1.0, 1.0])
    f = compute_features(m, 30, seed=4)
    g = compute_features(m.transformed(mirror), 30, seed=4)
    # the mirrored surface is sampled differently (winding flips), so only sampling noise remains
    # where the shape is mirror-symmetric; the cross relations flip sign up to that noise
    assert np.array_equal(f.sample_vertices, g.sample_vertices)
    assert np.diag(chi2_cost(f.shape_contexts, g.shape_contexts)).max() > 0.1
    assert np.abs(f.cross + g.cross).max() < 0.05
    assert np.abs(f.cross - g.cross).max() > 0.5


def test_shape_contexts_do_not_depend_on_tessellation_density():
    coarse = mug_like(0.012)
    fine = mug_like(0.003)
    assert fine.n_vertices > 8 * coarse.n_vertices
    fc = compute_features(coarse, 20, seed=0)
    # the same positions on the fine mesh (vertices of the coarse mesh are vertices of the fine one)
    idx = fine.nearest_vertices(fc.points)
    assert np.abs(fine.vertices[idx] - fc.points).max() < 1e-9
    ff = compute_features(fine, 20, include_vertices=idx, seed=1)
    cost = np.diag(chi2_cost(fc.shape_contexts, ff.shape_contexts))
    other = chi2_cost(fc.shape_contexts, fc.shape_contexts) + np.eye(20)
    assert cost.max() < 0.06  # sampling noise only
    assert cost.mean() < 0.5 * np.median(other)


def test_chi2_cost_range_and_values():
    rng = np.random.default_rng(0)
    h = rng.random((5, 12))
    h /= h.sum(axis=1, keepdims=True)
    c = chi2_cost(h, h)
    np.testing.assert_allclose(np.diag(c), 0.0, atol=1e-12)
    np.testing.assert_allclose(c, c.T, atol=1e-12)
    assert (c >= 0).all() and (c <= 1).all()
    a = np.array([[0.5, 0.5, 0.0, 0.0]])
    b = np.array([[0.0, 0.0, 0.5, 0.5], [0.5, 0.0, 0.5, 0.0]])
    np.testing.assert_allclose(chi2_cost(a, b), [[1.0, 0.5]])
    # explicit formula of eq. 6.2
    x, y = h[0], h[1]
    np.testing.assert_allclose(c[0, 1], 0.5 * np.sum((x - y) ** 2 / (x + y)))


# -- geodesics ---------------------------------------------------------------------------------
@pytest.mark.parametrize("nodes", [0, 1000])
def test_geodesics_on_a_sphere_match_great_circles(nodes):
    tm = trimesh.creation.icosphere(subdivisions=4)
    m = mesh_from_arrays(tm.vertices, tm.faces)
    idx = farthest_point_sampling(m.vertices, 60, seed=0)
    v = m.vertices[idx]
    exact = np.arccos(np.clip(v @ v.T, -1, 1))
    d = geodesic_matrix(m, idx, nodes=nodes)
    off = ~np.eye(60, dtype=bool)
    ratio = d[off] / exact[off]
    assert ratio.min() > 0.999  # graph paths never undercut the surface
    assert ratio.mean() < (1.10 if nodes == 0 else 1.25)
    normalised = np.abs(d / d[off].mean() - exact / exact[off].mean())[off]
    assert normalised.mean() < 0.04


def test_geodesics_bridge_disconnected_parts():
    a = trimesh.creation.icosphere(subdivisions=2)
    b = trimesh.creation.icosphere(subdivisions=2)
    b.apply_translation([3.0, 0, 0])
    m = mesh_from_arrays(*_arrays(trimesh.util.concatenate([a, b])))
    g = connected_graph(m)
    f = compute_features(m, 20, seed=0)
    assert np.isfinite(f.geodesic).all()
    ends = [np.argmin(m.vertices[:, 0]), np.argmax(m.vertices[:, 0])]
    # from the far side of one sphere to the far side of the other: about pi + 1 + pi
    real = geodesic_matrix(m, ends, nodes=0, graph=g)[0, 1]
    assert 2 * np.pi + 1 - 0.3 < real < 1.15 * (2 * np.pi + 1)


def _arrays(tm):
    return np.asarray(tm.vertices), np.asarray(tm.faces)


# -- cross-product relations -------------------------------------------------------------------
X_POINTS = np.array([[0.0, 0.0], [1.0, -0.5], [0.0, 1.0], [-1.0, -0.5]])
Y_POINTS = np.array([[1.0, -0.5], [0.0, 1.0], [0.0, 0.0], [-1.0, -0.5]])


def _npdf(x, mu, sigma):
    return np.exp(-((x - mu) ** 2) / (2 * sigma**2)) / (sigma * np.sqrt(2 * np.pi))


def test_cross_relations_reproduce_table_6_1():
    cx = cross_relations(X_POINTS)
    cy = cross_relations(Y_POINTS)
    np.testing.assert_array_equal(
        cx, [[0, 0, 0, 0], [0, 0, 1, -1], [0, -1, 0, 1], [0, 1, -1, 0]]
    )
    np.testing.assert_array_equal(
        cy, [[0, 1, 0, -1], [-1, 0, 0, 1], [0, 0, 0, 0], [1, -1, 0, 0]]
    )
    off = ~np.eye(4, dtype=bool)
    # eq. 6.8: identity assignment, with the thesis's normal PDF and sigma_c = 0.4
    assert np.prod(_npdf(cy, cx, 0.4)[off]) == pytest.approx(1.8684e-22, rel=1e-4)
    # eq. 6.9: c1 = 3, c2 = 1, c3 = 2, c4 = 4 preserves every relation (0.9692 in the thesis)
    perm = np.array([2, 0, 1, 3])
    assert np.prod(_npdf(cy[np.ix_(perm, perm)], cx, 0.4)[off]) == pytest.approx(0.9692, rel=1e-3)


def test_cross_relations_brute_force_and_properties():
    rng = np.random.default_rng(5)
    p = rng.normal(size=(12, 3))
    ref = rng.normal(size=(40, 3))
    c = cross_relations(p, ref)
    for k in range(12):
        for m in range(12):
            if k == m:
                continue
            z = np.cross(p[m] - p[k], ref - p[k])[:, 2]
            assert c[k, m] == pytest.approx(np.sign(z).sum() / 40)
    np.testing.assert_allclose(c, -c.T)
    assert np.abs(c).max() <= 1.0


# -- the bundle --------------------------------------------------------------------------------
def test_features_round_trip_through_plain_arrays():
    m = mug_like()
    f = compute_features(m, 25, include_vertices=[3, 9], seed=2)
    assert f.version.startswith(FEATURE_VERSION)
    assert list(f.sample_vertices[:2]) == [3, 9]
    buf = io.BytesIO()
    np.savez(buf, **f.to_arrays())
    buf.seek(0)
    g = MeshFeatures.from_arrays(dict(np.load(buf)))
    for name in ("sample_vertices", "points", "shape_contexts", "geodesic", "cross"):
        assert np.array_equal(getattr(f, name), getattr(g, name))
        assert not getattr(g, name).flags.writeable
    assert g.geodesic_scale == f.geodesic_scale and g.version == f.version
    off = ~np.eye(25, dtype=bool)
    assert f.geodesic[off].mean() == pytest.approx(1.0)
    with pytest.raises(GraspError, match="cross"):
        MeshFeatures.from_arrays({k: v for k, v in f.to_arrays().items() if k != "cross"})


def test_feature_params_validated():
    with pytest.raises(GraspError, match="r_inner"):
        FeatureParams(r_inner=2.0, r_outer=1.0)
    with pytest.raises(GraspError, match="radial_bins"):
        FeatureParams(radial_bins=0)


def test_bridges_follow_intersections_not_buried_ends():
    # a mug's handle ends are buried in the wall, between its outer and inner surfaces: the
    # handle must join the outer wall only, so the same surface at two resolutions has the same
    # geodesics (bridging the buried end caps to the inner wall made a short cut through the wall)
    from graspcore.datasets.families import generate

    rng = np.random.default_rng(0)
    objs = [generate("mug", resolution=r) for r in (1.0, 1.6)]
    part = rng.integers(0, len(objs[0].part_names), 80)
    uv = rng.random((80, 2))
    geo = []
    for o in objs:
        m = o.mesh()
        g = geodesic_matrix(m, m.nearest_vertices(o.surface_point(part, uv)), nodes=0)
        geo.append(g / g.mean())
    assert np.abs(geo[0] - geo[1]).mean() < 0.03
    inner = list(objs[0].part_names).index("inner_bottom")
    outer = list(objs[0].part_names).index("bottom")
    m = objs[0].mesh()
    a = m.nearest_vertices(objs[0].surface_point(np.array([outer]), np.array([[0.0, 0.0]])))
    b = m.nearest_vertices(objs[0].surface_point(np.array([inner]), np.array([[0.0, 1.0]])))
    # from the outer to the inner bottom centre: over the rim, at least twice the height
    d = geodesic_matrix(m, np.concatenate([a, b]), nodes=0)[0, 1]
    assert d > 1.8 * float(np.ptp(m.vertices[:, 2]))
