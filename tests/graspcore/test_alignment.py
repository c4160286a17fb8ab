"""Rotation recovery under random SO(3) rotations, with and without symmetry.

Success is measured on the surface, not on the rotation matrix: the new object turned by the
estimated rotation must lie on the reference as closely as two independent samples of the same
surface lie on each other, so that any rotation of a can's symmetry set counts as right.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from graspcore.alignment import (
    THOROUGH,
    UP_SEPARATION_DEG,
    AlignParams,
    align,
    aligned_mesh,
    geodesic_deg,
    grid_rotations,
    icp_rotations,
    pca_candidates,
    refine_rotations,
    sample_surface,
)
from graspcore.datasets.families import generate
from graspcore.errors import GraspError
from graspcore.mesh import Mesh


def _rotated(mesh: Mesh, rotation: np.ndarray, shift=(0.3, -0.2, 0.5)) -> Mesh:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = shift
    return mesh.transformed(t)


def _surface_gap(a: Mesh, b: Mesh, n: int = 3000) -> float:
    """Mean symmetric distance between area samples of two meshes after matching centroids."""
    rng = np.random.default_rng(5)
    pa = sample_surface(a, n, rng) - a.area_centroid
    pb = sample_surface(b, n, rng) - b.area_centroid
    return 0.5 * (cKDTree(pb).query(pa)[0].mean() + cKDTree(pa).query(pb)[0].mean())


def _random_rotations(k: int, seed: int) -> np.ndarray:
    return Rotation.random(k, random_state=np.random.default_rng(seed)).as_matrix()


@pytest.mark.parametrize(
    ("category", "symmetric"),
    [("mug", False), ("coffee_pot", False), ("glass", True), ("bottle", True), ("hat", True)],
)
def test_self_alignment_under_random_rotations(category: str, symmetric: bool) -> None:
    ref = generate(category).mesh()
    floor = _surface_gap(ref, ref)  # two independent samples of the same surface
    for r0 in _random_rotations(2, seed=zlib.crc32(category.encode()) % 1000):  # stable seed
        new = _rotated(ref, r0)
        a = align(new, ref)
        back = aligned_mesh(new, a)
        # the aligned surface lies on the reference (any rotation of the symmetry set is fine)
        assert _surface_gap(back, ref) < 1.25 * floor, category
        # while the unaligned one does not (unless the rotation barely tilts a symmetric object)
        if not symmetric or r0[2, 2] < np.cos(np.radians(30)):
            assert _surface_gap(new, ref) > 2 * floor
        assert a.symmetric is symmetric
        # the centroid stays put: the rotation is about it
        np.testing.assert_allclose(back.area_centroid, new.area_centroid, atol=1e-9)
        if not symmetric:  # a unique answer: the inverse of the applied rotation
            assert float(geodesic_deg(a.rotation, r0.T)) < 5.0
            assert a.confidence > 0.1
        else:  # every equivalent rotation maps the surface onto the reference too
            for r in a.equivalent[:3]:
                t = np.eye(4)
                t[:3, :3] = r
                assert _surface_gap(new.transformed(t), ref) < 1.25 * floor


@pytest.mark.parametrize("category", ["mug", "coffee_pot"])
def test_another_instance_is_turned_into_the_demo_frame(category: str) -> None:
    """A new instance of the family (other proportions) rotated at random: the handle and the
    up axis come back to the demo's."""
    ref = generate(category).mesh()
    new0 = generate(category, seed=3).mesh()
    for r0 in _random_rotations(2, seed=11):
        a = align(_rotated(new0, r0), ref)
        assert float(geodesic_deg(a.rotation, r0.T)) < 10.0
        up = a.rotation @ r0 @ np.array([0.0, 0.0, 1.0])
        assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 10.0


@pytest.mark.parametrize("category", ["glass", "bottle", "tiki_glass", "cup"])
def test_symmetric_instances_recover_the_up_axis(category: str) -> None:
    ref = generate(category).mesh()
    new0 = generate(category, seed=4).mesh()
    for r0 in _random_rotations(2, seed=12):
        a = align(_rotated(new0, r0), ref)
        up = a.rotation @ r0 @ np.array([0.0, 0.0, 1.0])
        assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 5.0, category
        assert a.symmetric


def test_upright_input_is_left_as_it_is() -> None:
    """An object already in the demo's frame is not turned (no ICP jitter, no yaw of a can)."""
    for category in ("mug", "glass"):
        a = align(generate(category, seed=5).mesh(), generate(category).mesh())
        np.testing.assert_array_equal(a.rotation, np.eye(3))
        np.testing.assert_array_equal(a.transform, np.eye(4))
        assert a.angle_deg == 0.0


def test_deterministic_and_point_input() -> None:
    ref = generate("mug").mesh()
    new = _rotated(generate("mug", seed=2).mesh(), _random_rotations(1, 3)[0])
    a, b = align(new, ref), align(new, ref)
    np.testing.assert_array_equal(a.rotation, b.rotation)
    assert a.score == b.score and a.confidence == b.confidence
    # a point array instead of a mesh (vertices: not uniform by area, so a few degrees off)
    c = align(np.asarray(new.vertices), ref)
    assert float(geodesic_deg(c.rotation, a.rotation)) < 10.0
    # to_reference puts the new object where the reference is
    moved = np.asarray(new.area_centroid) @ a.to_reference[:3, :3].T + a.to_reference[:3, 3]
    np.testing.assert_allclose(moved, ref.area_centroid, atol=1e-9)
    assert {"rotation", "confidence", "symmetric"} <= set(a.to_json())


def test_candidates() -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(500, 3)) * [3, 2, 1]
    c = pca_candidates(p, p)
    assert c.shape == (24, 3, 3)
    np.testing.assert_allclose(np.linalg.det(c), 1.0)
    # 24 distinct rotations including the identity
    d = geodesic_deg(c[:, None], c[None])
    assert (d[~np.eye(24, dtype=bool)] > 1).all()
    assert (geodesic_deg(c, np.eye(3)[None]) < 1e-5).sum() == 1
    g = grid_rotations()
    assert g.shape == (120, 3, 3)
    # the grid covers SO(3): every random rotation is within 40 degrees of one of them
    r = _random_rotations(300, 1)
    assert geodesic_deg(r[:, None], g[None]).min(axis=1).max() < 40


def test_bad_input() -> None:
    ref = generate("glass").mesh()
    with pytest.raises(GraspError):
        align(np.zeros((0, 3)), ref)
    with pytest.raises(GraspError):
        align(np.zeros((10, 3)), ref)  # no extent
    with pytest.raises(GraspError):
        align(ref, ref, AlignParams(n_score=0))


def test_refinement_is_coarse_to_fine() -> None:
    """ICP runs its first iterations on the small scoring samples, then on the big ones;
    :data:`THOROUGH` (no coarse iterations, 20 fine ones) is the previous refinement exactly."""
    rng = np.random.default_rng(5)
    mesh = generate("mug").mesh()
    p = sample_surface(mesh, 400, rng) - mesh.area_centroid
    q = sample_surface(mesh, 400, rng) - mesh.area_centroid
    small, big = (p[:100], q[:100], cKDTree(p[:100]), cKDTree(q[:100])), \
        (p, q, cKDTree(p), cKDTree(q))
    r0 = _random_rotations(3, seed=8)
    thorough = refine_rotations(r0, AlignParams(**THOROUGH), small, big)
    np.testing.assert_array_equal(thorough[0], icp_rotations(r0, *big, 20)[0])
    params = AlignParams(icp_coarse_iterations=4, icp_iterations=3)
    coarse, _ = icp_rotations(r0, *small, 4)
    np.testing.assert_array_equal(refine_rotations(r0, params, small, big)[0],
                                  icp_rotations(coarse, *big, 3)[0])
    assert AlignParams().icp_coarse_iterations > 0  # the default is coarse to fine
    with pytest.raises(GraspError):
        AlignParams(icp_coarse_iterations=-1).validate()
    with pytest.raises(GraspError):
        AlignParams(consult_on="yaw").validate()


def test_default_alignment_agrees_with_the_thorough_one_on_the_up_axis() -> None:
    """The cheaper default refinement finds the same up axis as the previous one (a few
    degrees of yaw or tilt apart at most) on rotated instances with and without a handle."""
    for category in ("mug", "bottle"):
        ref, new0 = generate(category).mesh(), generate(category, seed=3).mesh()
        for r0 in _random_rotations(2, seed=21):
            new = _rotated(new0, r0)
            a, b = align(new, ref), align(new, ref, AlignParams(**THOROUGH))
            assert np.degrees(np.arccos(np.clip(a.up @ b.up, -1, 1))) < 5.0, category


def test_up_confidence_ignores_alternatives_that_only_turn_about_the_up_axis() -> None:
    """``up_confidence`` compares the best fit only with alternatives that stand the object
    another way up (more than UP_SEPARATION_DEG apart): at least ``confidence``, and higher
    for a mug on a demo mug, whose runner-up is the handle turned about +z. So ``auto``
    consults other references for that mug only under the previous rule."""
    from graspcore.upright import CONSULT_CONFIDENCE, consensus_upright

    ref, other = generate("mug").mesh(), generate("mug", seed=7).mesh()
    new = generate("mug", seed=3).mesh()
    a = align(new, ref)
    assert a.confidence < CONSULT_CONFIDENCE <= a.up_confidence
    assert a.up_runner_up > a.runner_up and "up_confidence" in a.to_json()
    for r0 in _random_rotations(2, seed=31):
        b = align(_rotated(new, r0), ref)
        assert b.confidence <= b.up_confidence <= 1.0
        # the up runner-up stands the object at least UP_SEPARATION_DEG another way up
        assert b.up_runner_up >= b.runner_up
    assert consensus_upright(new, [ref, other])[2].consulted == 1
    assert consensus_upright(new, [ref, other],
                             AlignParams(consult_on="rotation"))[2].consulted == 2
    assert UP_SEPARATION_DEG > 0
