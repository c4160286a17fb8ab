"""Tests of graspcore.pipeline: adapt() with fallback, labels, upright; and graspcore.upright."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from graspcore.errors import GraspError, GraspSpecError
from graspcore.grasp import Grasp
from graspcore.mesh import Mesh
from graspcore.mesh_io import mesh_from_arrays
from graspcore.pipeline import AdaptParams, Candidate, adapt
from graspcore.upright import align_upright

FAST = AdaptParams(demo_samples=30, new_samples=70)


def cup(r: float = 0.04, h: float = 0.1, wall: float = 0.004) -> Mesh:
    """An open cup (a revolved wall profile with a solid base), standing on z = 0."""
    zs = np.linspace(0, h, 20)
    outer = np.stack([np.full(len(zs), r), zs], 1)
    inner = np.stack([np.full(len(zs), r - wall), zs[::-1]], 1)
    inner = inner[inner[:, 1] >= 2 * wall]
    prof = np.concatenate([[[0, 0]], outer, [[r - wall, h]], inner, [[0, 2 * wall]]])
    tm = trimesh.creation.revolve(prof, sections=48)
    return mesh_from_arrays(tm.vertices, tm.faces)


def rim_grasp(m: Mesh, frac: float = 0.85, label: str = "rim") -> Grasp:
    zlo, zhi = m.bounds[:, 2]
    a = np.radians([0, 120, 240])
    r = np.linalg.norm(m.vertices[:, :2] - m.center_of_mass[:2], axis=1).max()
    pts = np.stack([r * np.cos(a), r * np.sin(a), np.full(3, zlo + frac * (zhi - zlo))], 1)
    v = m.nearest_vertices(pts + np.r_[m.center_of_mass[:2], 0])
    return Grasp(m.vertices[v], m.vertex_normals[v], label)


@pytest.fixture(scope="module")
def demo() -> Mesh:
    return cup()


def on_surface(m: Mesh, g) -> None:
    """Contacts at the mesh's vertices (index >= 0) or on its surface (-1: a refined vertex)."""
    at = g.vertices >= 0
    np.testing.assert_allclose(g.positions[at], m.vertices[g.vertices[at]], atol=1e-9)
    np.testing.assert_allclose(g.normals[at], m.vertex_normals[g.vertices[at]], atol=1e-9)
    assert (m.closest_points(g.positions).distance < 1e-9).all()
    np.testing.assert_allclose(np.linalg.norm(g.normals, axis=1), 1.0)


def heights(m: Mesh, p: np.ndarray) -> np.ndarray:
    return (p[:, 2] - m.bounds[0, 2]) / np.ptp(m.bounds[:, 2])


def test_adapt_to_a_wider_cup_keeps_the_rim_grasp(demo: Mesh) -> None:
    new = cup(r=0.05, h=0.09)
    g = rim_grasp(demo)
    res = adapt(new, [Candidate("a", demo, [g])], FAST)
    assert res.success and res.demo_id == "a" and len(res.attempts) == 1
    a = res.attempts[0]
    assert a.outcome == "success" and a.reason == "ok" and a.final_epsilon > 0.01
    assert res.grasp is not None and res.grasp.final_epsilon == a.final_epsilon
    on_surface(new, res.grasp)
    assert np.abs(heights(new, res.grasp.positions) - heights(demo, g.positions)).max() < 0.15
    json.dumps(res.to_json())  # plain JSON types only


def test_fallback_to_the_next_candidate(demo: Mesh) -> None:
    new = cup(r=0.045)
    two = Grasp(demo.vertices[:2], demo.vertex_normals[:2], "pinch")  # two hard contacts
    cands = [Candidate("bad", demo, [two], distance=0.1),
             Candidate("good", demo, [rim_grasp(demo)], distance=0.2)]
    res = adapt(new, cands, FAST)
    assert res.success and res.demo_id == "good"
    assert [a.outcome for a in res.attempts] == ["failed", "success"]
    assert res.attempts[0].reason.startswith("epsilon_not_reached")
    off = adapt(new, cands, AdaptParams(demo_samples=30, new_samples=70, fallback=False))
    assert not off.success and len(off.attempts) == 1
    assert off.demo_id == "bad" and off.grasp is not None  # best attempt, marked unsuccessful


def test_label_selects_grasps_and_several_are_ranked(demo: Mesh) -> None:
    new = cup(r=0.045)
    grasps = [rim_grasp(demo, 0.85, "rim"), rim_grasp(demo, 0.4, "body")]
    res = adapt(new, [Candidate(1, demo, grasps)], FAST)
    # both grasps are built to succeed on a slightly wider cup (as in the tests above)
    assert res.success and len(res.attempts) == 2
    assert [a.outcome for a in res.attempts] == ["success", "success"]
    assert {a.grasp_label for a in res.attempts} == {"rim", "body"}
    assert len(res.grasps) == 2 and {g.label for g in res.grasps} == {"rim", "body"}
    assert min(g.final_epsilon for g in res.grasps) > 0.01
    assert sorted(g.final_epsilon for g in res.grasps) == sorted(
        a.final_epsilon for a in res.attempts)
    # the first success in the demo's order is chosen, not the highest epsilon
    assert [g.label for g in res.grasps] == ["rim", "body"]
    assert res.grasp is not None and res.grasp.label == res.grasps[0].label
    pref = adapt(new, [Candidate(1, demo, grasps)], replace(FAST, labels=("body", "rim")))
    assert [g.label for g in pref.grasps] == ["body", "rim"]
    assert [a.grasp_label for a in pref.attempts] == ["body", "rim"]
    only = adapt(new, [Candidate(1, demo, grasps)],
                 AdaptParams(demo_samples=30, new_samples=70, label="body"))
    assert [g.label for g in only.grasps] == ["body"]
    none = adapt(new, [Candidate(1, demo, grasps)],
                 AdaptParams(demo_samples=30, new_samples=70, label="handle"))
    assert not none.success and none.grasp is None
    assert none.attempts[0].reason == "no_matching_grasp"


def test_pca_upright_adapts_a_mesh_lying_on_its_side(demo: Mesh) -> None:
    rot = np.eye(4)
    rot[:3, :3] = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    lying = cup(r=0.045).transformed(rot)
    g = rim_grasp(demo)
    res = adapt(lying, [Candidate("a", demo, [g])],
                AdaptParams(demo_samples=30, new_samples=70, upright="pca"))
    assert res.success
    # contacts come back in the lying mesh's frame, on its vertices
    on_surface(lying, res.grasp)
    standing = lying.transformed(res.upright_transform)
    p = res.grasp.positions @ res.upright_transform[:3, :3].T + res.upright_transform[:3, 3]
    h = heights(standing, p)
    assert np.abs(h - heights(demo, g.positions)).max() < 0.15


def test_bad_input_raises(demo: Mesh) -> None:
    with pytest.raises(GraspError):
        adapt(demo, [], FAST)
    with pytest.raises(GraspSpecError, match="upright"):
        adapt(demo, [Candidate(1, demo, [rim_grasp(demo)])], AdaptParams(upright="sideways"))
    with pytest.raises(GraspSpecError, match="no grasps"):
        adapt(demo, [Candidate(1, demo, [])], FAST)


@pytest.mark.parametrize("angles", [(90, 0, 0), (0, -90, 30), (180, 0, 0), (33, 71, 12)])
def test_align_upright_stands_a_mug_up(angles) -> None:
    body = cup()
    handle = trimesh.creation.torus(0.025, 0.005)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([0.045, 0, 0.05])
    tm = trimesh.util.concatenate([body.trimesh, handle])
    mug = mesh_from_arrays(tm.vertices, tm.faces)
    rot = np.eye(4)
    rot[:3, :3] = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    _, t = align_upright(mug.transformed(rot))
    up = (t[:3, :3] @ rot[:3, :3]) @ np.array([0, 0, 1.0])
    assert up[2] > np.cos(np.radians(3))
    assert abs(np.linalg.det(t[:3, :3]) - 1) < 1e-9


def test_align_upright_breaks_an_end_to_end_tie_by_the_smaller_rotation() -> None:
    # a box has no heavier end: which end goes up is a tie, and the rule (keep the input's own +z
    # hemisphere) must decide it, not the rounding of the mass test
    tm = trimesh.creation.box((0.05, 0.045, 0.11)).subdivide().subdivide()
    box = mesh_from_arrays(tm.vertices, tm.faces)
    for angles in Rotation.random(24, random_state=3).as_euler("xyz", degrees=True):
        rot = np.eye(4)
        rot[:3, :3] = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
        _, t = align_upright(box.transformed(rot))
        axis = rot[:3, 2] if rot[2, 2] >= 0 else -rot[:3, 2]  # the box's axis, input's +z side
        np.testing.assert_allclose(t[:3, :3] @ axis, [0, 0, 1], atol=1e-9)


def test_align_upright_keeps_an_upright_mesh() -> None:
    aligned, t = align_upright(cup())
    np.testing.assert_allclose(t, np.eye(4), atol=1e-6)


def test_a_low_poly_cylinder_gets_a_body_grasp_halfway_up() -> None:
    # vertices only at z = 0 and z = h: no vertex halfway up without refinement
    coarse = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24)
    coarse.apply_translation([0, 0, 0.04])
    new = mesh_from_arrays(coarse.vertices, coarse.faces)
    demo = cup(r=0.035, h=0.09)
    body = rim_grasp(demo, 0.5, "body")
    res = adapt(new, [Candidate("d", demo, [body])], FAST)
    assert res.success and res.refined_vertices > new.n_vertices
    on_surface(new, res.grasp)
    assert (res.grasp.vertices == -1).any()
    assert np.abs(heights(new, res.grasp.positions) - 0.5).max() < 0.15
    off = adapt(new, [Candidate("d", demo, [body])], replace(FAST, refine_coarse=False))
    assert off.refined_vertices == new.n_vertices
    assert not off.success  # every vertex is on a rim: heights 0 or 1


def test_off_region_flags_height_changes_and_wall_crossings() -> None:
    from graspcore.pipeline import _off_region

    demo = np.array([[0.8, 0.0, 1.0], [0.8, 0.0, 1.0], [0.8, 0.1, 0.9]])
    assert not _off_region(demo, demo + [0.1, 0.2, -0.2], 0.15)
    assert _off_region(demo, demo + [[0.2, 0, 0], [0, 0, 0], [0, 0, 0]], 0.15)  # too low/high
    inside = demo.copy()
    inside[1, 2] = -0.95  # the inner wall: radial normal reversed
    assert _off_region(demo, inside, 0.15)
    flat = demo.copy()
    flat[:, 2] = [0.1, -0.1, 0.0]  # near-vertical normals: no side to cross
    flipped = flat.copy()
    flipped[:, 2] *= -1
    assert not _off_region(flat, flipped, 0.15)


def test_search_and_expansions_are_validated() -> None:
    assert AdaptParams().search == "greedy" and AdaptParams(search="best_first").expansions > 0
    for bad in ({"search": "widest"}, {"expansions": -1}, {"expansions": 1.5},
                {"expansions": True}):
        with pytest.raises(GraspError):
            AdaptParams(**bad)


def test_erode_regions_keeps_the_core_of_each_region() -> None:
    import trimesh as _tm

    from graspcore.mesh_io import mesh_from_arrays
    from graspcore.pipeline import erode_regions

    zs = np.linspace(-0.05, 0.05, 101)  # 1 mm rings
    prof = np.concatenate([[[0, -0.05]], np.stack([np.full(101, 0.03), zs], 1), [[0, 0.05]]])
    tm = _tm.creation.revolve(prof, sections=96)
    m = mesh_from_arrays(np.asarray(tm.vertices), np.asarray(tm.faces))
    z = m.vertices[:, 2]
    upper = z > 0.0
    tiny = np.abs(m.vertices[:, 2] - 0.0) < 0.003
    allowed = np.stack([upper, np.ones_like(upper), tiny & (m.vertices[:, 0] > 0)])
    out = erode_regions(allowed, m, 0.01)
    side = np.abs(np.linalg.norm(m.vertices[:, :2], axis=1) - 0.03) < 1e-9
    # on the side wall, the upper region loses the band within 1 cm of z = 0
    assert not out[0][side & (z < 0.009)].any()
    assert out[0][side & (z > 0.011)].all()
    assert not (out[0] & ~upper).any()
    assert out[1].all()  # nothing outside: unchanged
    assert (out[2] == allowed[2]).all()  # eroded to nothing: kept whole
    # capped at a third of each region's depth: the upper half (5 cm deep along the wall and
    # the top disc) loses 1 cm, the 6 mm band (3 mm deep) only 1 mm on either side
    capped = erode_regions(allowed, m, 0.01, max_fraction=1 / 3)
    assert (capped[0] == out[0]).all()
    band = tiny & (m.vertices[:, 0] > 0) & side
    assert capped[2][band & (np.abs(z) < 0.0015)].any()
    assert not capped[2][band & (np.abs(z) > 0.0025)].any()
    assert not (capped[2] & ~allowed[2]).any()


def test_core_margin_adapts_in_the_cores_first_then_in_the_whole_regions(
        demo: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    import graspcore.pipeline as pl

    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(GraspError):
            AdaptParams(core_margin=bad)
    real = pl._adapt_one
    calls: list[tuple[float, float]] = []
    core_fails = {"on": True}

    def spy(cand, demo_grasp, corr, target, params, demo_features, **kw):
        adapted, full, allowed = real(cand, demo_grasp, corr, target, params, demo_features,
                                      **kw)
        calls.append((params.region_margin, kw.get("core_fraction")))
        if params.region_margin > 0 and core_fails["on"]:  # the core pass ends below epsilon
            adapted = replace(adapted, final_epsilon=0.0, stop_reason="local_maximum")
        return adapted, full, allowed

    monkeypatch.setattr(pl, "_adapt_one", spy)
    new = cup(r=0.05, h=0.09)
    g = rim_grasp(demo)
    p = replace(FAST, core_margin=0.5)
    res = adapt(new, [Candidate("a", demo, [g])], p)
    # the core's grasp was not accepted: the same candidate adapted again in the whole regions
    assert calls == [(0.5, pl.CORE_FRACTION), (0.0, None)]
    assert res.success and len(res.attempts) == 1 and res.grasp is not None
    whole = adapt(new, [Candidate("a", demo, [g])], FAST)  # (spied: one pass, margin 0)
    assert whole.grasp is not None
    np.testing.assert_array_equal(res.grasp.vertices, whole.grasp.vertices)
    assert res.grasp.evaluations > whole.grasp.evaluations  # both passes' work is reported
    calls.clear()
    core_fails["on"] = False
    res = adapt(new, [Candidate("a", demo, [g])], p)
    assert calls == [(0.5, pl.CORE_FRACTION)] and res.success  # accepted in the cores
    calls.clear()
    adapt(new, [Candidate("a", demo, [g])], replace(p, regions=False))
    assert calls == [(0.0, None)]  # no regions, no cores
