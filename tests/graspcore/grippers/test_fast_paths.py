"""The gripper solver's fast paths give the same answers as their plain references (issue 15).

The broad phases of :class:`~graspcore.grippers.collision.MeshCollider` cull with a grid of cells
(``cells=0``: one cell, every face tested), and its ray casts test only the (ray, triangle) pairs
whose projected bounds overlap (``sparse_rays = False``: every pair): the faces they keep, the ray
hits and every solve must be the same, bit for bit, either way.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspcore.datasets import families
from graspcore.grippers import get_gripper
from graspcore.grippers.collision import MeshCollider, use_collider
from graspcore.grippers.frames import Box, frame_from_axes
from graspcore.grippers.solve import SolveParams, solve_parallel_jaw
from graspcore.mesh import Mesh

DATA = Path(__file__).parent / "data"


def _bowl(i: int) -> Mesh:
    arrays = np.load(DATA / "bowl_solves_meshes.npz")
    return Mesh(trimesh.Trimesh(vertices=arrays[f"v{i}"], faces=arrays[f"f{i}"].astype(np.int64),
                                process=False, validate=False))


def _meshes() -> list[Mesh]:
    return [families.generate("mug").mesh(), _bowl(2)]


def _near_every_face(col: MeshCollider, box: Box, h: np.ndarray) -> np.ndarray:
    local = np.abs((col.centres - box.center) @ box.rotation)
    return np.flatnonzero((local <= h + col.radii[:, None]).all(axis=1))


@pytest.mark.parametrize("cells", [0, 3, 12, 40])
def test_the_box_cull_keeps_the_faces_of_testing_every_face(cells: int) -> None:
    rng = np.random.default_rng(7)
    for mesh in _meshes():
        col = MeshCollider(mesh, cells=cells)
        lo, hi = mesh.bounds
        kept = 0
        for _ in range(150):
            rot = frame_from_axes(rng.normal(size=3), rng.normal(size=3), [0, 0, 0])[:3, :3]
            box = Box("b", rng.uniform(lo - 0.03, hi + 0.03), rng.uniform(0.001, 0.05, 3), rot)
            h = np.asarray(box.half_extents)
            got = col._near_box(box, h)
            np.testing.assert_array_equal(got, _near_every_face(col, box, h))
            kept += len(got) > 0
        assert 10 < kept < 140  # near and far boxes both exercised


def _ray_bundles(mesh: Mesh, rng: np.random.Generator, n: int):
    lo, hi = mesh.bounds
    for _ in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        frame = frame_from_axes(d, rng.normal(size=3), [0, 0, 0])[:3, :3]
        centre = rng.uniform(lo, hi) - d * 0.15
        grid = rng.uniform(-0.012, 0.012, (25, 2))
        yield centre + grid @ frame[:, 1:].T, d


@pytest.mark.parametrize("cells", [3, 12, 40])
def test_ray_casts_are_the_same_whatever_the_grid(cells: int) -> None:
    rng = np.random.default_rng(8)
    for mesh in _meshes():
        every = MeshCollider(mesh, cells=0)
        col = MeshCollider(mesh, cells=cells)
        crossings = 0
        for o, d in _ray_bundles(mesh, rng, 60):
            dist, face = col.raycast_all(o, d, 0.3)
            ref_dist, ref_face = every.raycast_all(o, d, 0.3)
            np.testing.assert_array_equal(dist, ref_dist)
            np.testing.assert_array_equal(face, ref_face)
            crossings += int(np.isfinite(dist).sum())
        assert crossings > 100


def test_sparse_ray_pairs_give_the_hits_of_every_pair() -> None:
    rng = np.random.default_rng(9)
    for mesh in _meshes():
        sparse, dense = MeshCollider(mesh), MeshCollider(mesh)
        dense.sparse_rays = False
        crossings = 0
        for o, d in _ray_bundles(mesh, rng, 80):
            got, want = sparse.raycast_all(o, d, 0.3), dense.raycast_all(o, d, 0.3)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
            crossings += int(np.isfinite(got[0]).sum())
        assert crossings > 100


def test_an_exact_tie_between_two_hits_of_a_ray_falls_back_to_every_pair() -> None:
    """Two coincident triangles (a doubled face): one ray hits both at exactly the same
    distance; the sparse test leaves the order to the all-pairs test."""
    from graspcore.grippers.collision import _hits_sparse

    v = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]])
    tri = np.stack([v, v])  # (2, 3, 3), projected along z: depth first
    tp = tri[:, :, [2, 0, 1]]
    a = tp[:, 0, 1:]
    v0, v1 = tp[:, 1, 1:] - a, tp[:, 2, 1:] - a
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    op = np.array([[-0.05, 0.002, 0.003], [-0.05, 0.02, 0.02]])
    assert _hits_sparse(op, tp, a, v0, v1, den, 0.1) is None
    op = op[1:]  # the second ray misses both: nothing to tie
    dist, order = _hits_sparse(op, tp, a, v0, v1, den, 0.1)
    assert dist.shape == (1, 0) and order.shape == (1, 0)


def _bowl_cases() -> list[dict]:
    return json.loads((DATA / "bowl_solves_expected.json").read_text())["cases"]


def _params(d: dict) -> SolveParams:
    return SolveParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _solve_all(cells: int | None) -> list:
    out = []
    for case in _bowl_cases():
        mesh = _bowl(case["mesh"])
        if cells is not None:  # the plain references: every face, every ray-triangle pair
            col = MeshCollider(mesh, cells=cells)
            col.sparse_rays = False
            use_collider(mesh, col)
        hint = None if case["hint"] is None else np.array(case["hint"])
        out.append(solve_parallel_jaw(get_gripper(case["gripper"]), mesh,
                                      np.array(case["positions"]), np.array(case["normals"]),
                                      hint, _params(case["params"])))
    return out


def _same(a, b) -> None:
    assert (a.valid, a.failure, a.detail) == (b.valid, b.failure, b.detail)
    da = {k: v for k, v in a.diagnostics.items() if k != "seconds"}
    db = {k: v for k, v in b.diagnostics.items() if k != "seconds"}
    assert da == db
    for x, y in ((a.pose, b.pose), (a.contacts, b.contacts), (a.normals, b.normals),
                 (a.pre_grasp, b.pre_grasp)):
        np.testing.assert_array_equal(x, y)
    assert (a.width, a.pre_grasp_width, a.epsilon, a.residual) == \
        (b.width, b.pre_grasp_width, b.epsilon, b.residual)


def test_the_bowl_solves_are_bit_identical_with_and_without_the_fast_paths() -> None:
    """The 8 stored bowl solves (4 reach the slide stage) with the default collider and with
    every face and every ray-triangle pair tested: the same configurations to the last bit, on
    whatever machine runs them."""
    fast, every = _solve_all(None), _solve_all(0)
    assert sum(g.diagnostics.get("strategy") == "slide" for g in fast) == 4
    for a, b in zip(fast, every, strict=True):
        _same(a, b)


def test_the_early_width_exit_only_skips_closings_wider_than_allowed() -> None:
    """``_close_pads(..., max_width)`` answers "too wide" without refining the stops only when
    the refined closing is wider than ``max_width``; otherwise it is the closing, bit for bit."""
    from graspcore.grippers.collision import collider
    from graspcore.grippers.solve import _TOO_WIDE, _close_pads

    g = get_gripper("parallel_jaw")
    rng = np.random.default_rng(12)
    seen = {"too wide": 0, "same": 0}
    for mesh in _meshes():
        col = collider(mesh)
        lo, hi = mesh.bounds
        for _ in range(120):
            x = rng.normal(size=3)
            pose = frame_from_axes(x, np.cross(x, rng.normal(size=3)),
                                   rng.uniform(lo, hi))
            full = _close_pads(g, col, mesh, pose, (0.0, 0.0), 5, 2e-3)
            if full is None:
                continue
            width = full.x_right - full.x_left
            limit = width + rng.uniform(-0.01, 0.01)
            fast = _close_pads(g, col, mesh, pose, (0.0, 0.0), 5, 2e-3, limit)
            if fast is _TOO_WIDE:
                assert width > limit
                seen["too wide"] += 1
                continue
            seen["same"] += 1
            assert (fast.x_left, fast.x_right) == (full.x_left, full.x_right)
            for f in ("contact_left", "contact_right", "normal_left", "normal_right"):
                np.testing.assert_array_equal(getattr(fast, f), getattr(full, f))
    assert seen["too wide"] > 10 and seen["same"] > 10


def test_frame_y_is_np_cross_bit_for_bit() -> None:
    rng = np.random.default_rng(13)
    for _ in range(500):
        x, z = rng.normal(size=3), rng.normal(size=3)
        pose = frame_from_axes(x, z, [0.0, 0.0, 0.0])
        np.testing.assert_array_equal(pose[:3, 1], np.cross(pose[:3, 2], pose[:3, 0]))


def _finite_columns(dist: np.ndarray, face: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A cast's answer cut to its rays' most hits (raycast_all may pad with ``inf`` columns
    where it dropped a duplicate hit at a shared edge)."""
    h = int(np.isfinite(dist).sum(axis=1).max()) if len(dist) else 0
    return dist[:, :h], face[:, :h]


def _candidate_groups(mesh: Mesh, rng: np.random.Generator, n: int):
    """Pad-ray bundles of ``n`` candidate poses about one random closing axis (as an approach
    search casts them): every group runs along the same direction."""
    from graspcore.grippers.approach import approach_candidates
    from graspcore.grippers.solve import _pad_ray_starts

    g = get_gripper("parallel_jaw")
    lo, hi = mesh.bounds
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    origin = rng.uniform(lo, hi)
    poses = [frame_from_axes(axis, z, origin - z * back)
             for z in approach_candidates(axis, np.cross(axis, rng.normal(size=3)), 36)[:n]
             for back in (0.0, 0.007)]
    return [_pad_ray_starts(g, q, 5) for q in poses], poses[0][:3, 0], \
        2.0 * (g.stroke_max + g.finger_thickness)


def test_rays_cast_in_groups_hit_as_each_group_cast_alone() -> None:
    """MeshCollider.raycast_groups (the approach search's candidates cast together) gives each
    group the distances and faces of its own raycast_all, bit for bit."""
    rng = np.random.default_rng(14)
    crossings = 0
    for mesh in _meshes():
        col = MeshCollider(mesh)
        for _ in range(25):
            groups, d, reach = _candidate_groups(mesh, rng, int(rng.integers(1, 9)))
            got = col.raycast_groups(groups, d, reach)
            assert len(got) == len(groups)
            for o, (dist, face) in zip(groups, got, strict=True):
                want = _finite_columns(*col.raycast_all(o, d, reach))
                np.testing.assert_array_equal(dist, want[0])
                np.testing.assert_array_equal(face, want[1])
                crossings += int(np.isfinite(dist).sum())
    assert crossings > 1000


def test_rays_cast_in_groups_fall_back_to_one_cast_a_group_on_an_exact_tie() -> None:
    """A doubled face: one group's ray hits both copies at exactly the same distance, so every
    group is cast alone (raycast_all orders tied hits by the all-pairs test)."""
    v = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0],
                  [0.0, 0.0, 0.02], [0.01, 0.0, 0.02], [0.0, 0.01, 0.02]])
    faces = np.array([[0, 1, 2], [0, 1, 2], [3, 4, 5]])
    mesh = Mesh(trimesh.Trimesh(vertices=v, faces=faces, process=False, validate=False))
    col = MeshCollider(mesh)
    d = np.array([0.0, 0.0, 1.0])
    groups = [np.array([[0.002, 0.003, -0.05], [0.004, 0.001, -0.05]]),
              np.array([[0.001, 0.001, -0.05], [0.02, 0.02, -0.05]])]
    assert col._cast(np.concatenate(groups), d, 0.1, dense_on_tie=False) is None
    got = col.raycast_groups(groups, d, 0.1)
    for o, (dist, face) in zip(groups, got, strict=True):
        want = col.raycast_all(o, d, 0.1)
        np.testing.assert_array_equal(dist, want[0])
        np.testing.assert_array_equal(face, want[1])
    np.testing.assert_allclose(got[0][0][0, :2], [0.05, 0.07])  # one copy of the doubled face


@pytest.mark.parametrize("family", ["mug", "bottle", "cup"])
def test_the_search_casting_ahead_gives_the_solves_of_one_cast_a_candidate(
        family: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The approach search casts several candidates' pad rays together; with each candidate's
    pad closing casting its own rays (the plain loop) every solve is the same to the last bit,
    enclosing, pinching and sliding, with either selection."""
    import graspcore.grippers.solve as solve_mod

    mesh = families.generate(family).mesh()
    rng = np.random.default_rng(15)
    cases = []
    for _ in range(6):
        idx = rng.choice(len(mesh.vertices), 2, replace=False)
        hint = rng.normal(size=3)
        cases.append((np.asarray(mesh.vertices)[idx], hint / np.linalg.norm(hint)))
    runs = []
    for ahead in ((2, 16), (0, 0)):  # (0, 0): every candidate's closing casts its own rays
        monkeypatch.setattr(solve_mod, "_CAST_AHEAD_FIRST", ahead[0])
        monkeypatch.setattr(solve_mod, "_CAST_AHEAD_MOST", ahead[1])
        out = []
        for select in ("robust", "first"):
            for name in ("parallel_jaw", "franka_hand"):
                for p, hint in cases:
                    n = np.asarray(mesh.closest_points(p).normal)
                    out.append(solve_parallel_jaw(get_gripper(name), mesh, p, n, hint,
                                                  SolveParams(select=select)))
        runs.append(out)
    assert sum(g.valid for g in runs[0]) >= 4
    for a, b in zip(*runs, strict=True):
        _same(a, b)


def test_triangles_transformed_as_one_2d_product_are_the_stacked_product_bit_for_bit() -> None:
    """_rows_at (the box and ray casts' triangle transform) against numpy's stacked product."""
    from graspcore.grippers.collision import _rows_at

    rng = np.random.default_rng(16)
    for q in (1, 2, 3, 7, 40, 333):
        a = rng.normal(size=(q, 3, 3)) * 0.05
        m = frame_from_axes(rng.normal(size=3), rng.normal(size=3), [0, 0, 0])[:3, :3]
        np.testing.assert_array_equal(_rows_at(a, m), a @ m)
