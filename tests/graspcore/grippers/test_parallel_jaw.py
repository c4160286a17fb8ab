"""Parallel-jaw solve: frames, collisions on known cases, failure reasons, round trips."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from graspcore.datasets import families
from graspcore.grasp import Grasp
from graspcore.grippers import FRANKA_HAND, ROBOTIQ_2F85, GripperGrasp
from graspcore.grippers.collision import MeshCollider
from graspcore.grippers.frames import Box, frame_from_axes
from graspcore.grippers.solve import SolveParams, close_gripper, closing_axis, solve
from graspcore.mesh import Mesh


def _cylinder(radius: float = 0.03, height: float = 0.12) -> Mesh:
    tm = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    tm.apply_translation([0, 0, height / 2])
    return Mesh(tm)


def _check_frame(r: GripperGrasp, gripper) -> None:
    """DESIGN section 3: pads at +-width/2 on x touch the contacts; z is the approach."""
    pose = r.pose
    rot, origin = pose[:3, :3], pose[:3, 3]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    np.testing.assert_allclose(rot[:, 1], np.cross(rot[:, 2], rot[:, 0]), atol=1e-12)
    np.testing.assert_allclose(r.approach, rot[:, 2])
    local = (r.contacts - origin) @ rot
    # every contact lies on a pad surface: x = +-width/2, within the pad's footprint
    np.testing.assert_allclose(np.abs(local[:, 0]), r.width / 2, atol=2e-3)
    assert (np.abs(local[:, 1]) <= gripper.pad_width / 2 + 1e-9).all()
    assert (np.abs(local[:, 2]) <= gripper.pad_height / 2 + 1e-9).all()
    assert (local[:, 0] < 0).any() and (local[:, 0] > 0).any()
    # pre-grasp: backed off along -z, opened wider
    np.testing.assert_allclose(r.pre_grasp[:3, :3], rot)
    back = (r.pre_grasp[:3, 3] - origin) @ rot[:, 2]
    assert back < 0
    assert r.pre_grasp_width >= r.width


def test_antipodal_pinch_round_trip_on_a_cylinder() -> None:
    mesh = _cylinder()
    p = np.array([[0.03, 0.0, 0.06], [-0.03, 0.0, 0.06]])
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    r = solve(ROBOTIQ_2F85, mesh, Grasp(p, n), approach_hint=np.array([0, -1.0, 0]))
    assert r.valid, r.detail
    _check_frame(r, ROBOTIQ_2F85)
    assert r.width == pytest.approx(0.06, abs=1e-3)
    # the approach is the hint (perpendicular to the closing axis already)
    np.testing.assert_allclose(r.approach, [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(np.abs(r.pose[:3, 0]), [1, 0, 0], atol=1e-9)
    # contacts -> gripper -> contacts: the pads touch where the targets were
    assert r.residual < 2e-3
    assert r.contact_model == "soft" and r.epsilon > 0.01
    # and solving again from the derived contacts gives the same configuration
    again = solve(ROBOTIQ_2F85, mesh, Grasp(r.contacts, r.normals), approach_hint=r.approach)
    assert again.valid
    np.testing.assert_allclose(again.pose, r.pose, atol=2e-3)
    assert again.width == pytest.approx(r.width, abs=1e-3)


def test_deterministic() -> None:
    mesh = _cylinder()
    g = Grasp(np.array([[0.03, 0.0, 0.06], [-0.03, 0.0, 0.06]]),
              np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    a, b = solve(FRANKA_HAND, mesh, g), solve(FRANKA_HAND, mesh, g)
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.contacts, b.contacts)


def test_width_beyond_stroke_is_reported() -> None:
    mesh = _cylinder(radius=0.05)
    g = Grasp(np.array([[0.05, 0.0, 0.06], [-0.05, 0.0, 0.06]]),
              np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    r = solve(FRANKA_HAND, mesh, g)
    assert not r.valid and r.failure == "width_out_of_stroke"
    assert "100.0 mm" in r.detail


def test_one_sided_contacts_have_no_opposing_pads() -> None:
    mesh = _cylinder()
    p = np.array([[0.03, 0.0, 0.05], [0.03, 0.0, 0.07]])
    r = solve(ROBOTIQ_2F85, mesh, Grasp(p, np.array([[1.0, 0, 0], [1.0, 0, 0]])))
    assert r.failure == "no_opposing_contacts"
    r = solve(ROBOTIQ_2F85, mesh, Grasp(p[:1], np.array([[1.0, 0, 0]])))
    assert r.failure == "too_few_contacts"


def test_closing_axis_maximises_the_least_aligned_contact() -> None:
    # two contacts on the right (normals 0 and 16 deg off x), one on the left
    n = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0.96, 0.28, 0]])
    axis, score = closing_axis(n * 0.05, n)
    assert score == pytest.approx(np.cos(np.arctan2(0.28, 0.96) / 2), abs=1e-9)  # the bisector
    assert abs(axis[0]) > 0.98
    assert n[0] @ axis < 0  # oriented: the first contact on the left pad
    # a contact square to every opposing direction drags the score down to the compromise
    p = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0]])
    _, score = closing_axis(p, p)
    assert score == pytest.approx(np.sqrt(0.5))


def test_box_collision_sat_exact_cases() -> None:
    mesh = Mesh(trimesh.creation.box(extents=[0.1, 0.1, 0.1]))
    col = MeshCollider(mesh)
    # a thin box skimming 1 mm above the top face: no collision; 1 mm into it: collision
    above = Box("b", np.array([0, 0, 0.051 + 0.005]), np.array([0.2, 0.2, 0.005]), np.eye(3))
    into = Box("b", np.array([0, 0, 0.049 + 0.005]), np.array([0.2, 0.2, 0.005]), np.eye(3))
    assert not col.collides(above) and col.collides(into)
    # a box rotated 45 deg about z, near a corner edge: the face axes alone would say overlap,
    # the edge-edge axis separates it
    rot = frame_from_axes([1, 1, 0], [0, 0, 1], [0, 0, 0])[:3, :3]
    near_edge = Box("b", np.array([0.05 + 0.011, 0.05 + 0.011, 0.0]),
                    np.array([0.01, 0.01, 0.02]), rot)
    assert not col.collides(near_edge)
    touching = Box("b", np.array([0.05 + 0.006, 0.05 + 0.006, 0.0]),
                   np.array([0.01, 0.01, 0.02]), rot)
    assert col.collides(touching)


def test_gripper_through_the_mug_wall_is_rejected() -> None:
    mug = families.generate("mug")
    mesh = mug.mesh()
    rim_z = mesh.bounds[1, 2]
    # pinch the wall at the rim: one pad inside the cup, one outside, approach from the top
    wall = mesh.vertices[mug.part_vertices("body")]
    side = wall[(wall[:, 1] > 0) & (np.abs(wall[:, 0]) < 0.004)]
    outer = side[np.argmax(side[:, 1])]
    inner_pts = mesh.vertices[mug.part_vertices("inside")]
    inner_side = inner_pts[(inner_pts[:, 1] > 0) & (np.abs(inner_pts[:, 0]) < 0.004)
                           & (inner_pts[:, 2] > rim_z - 0.03)]
    inner = inner_side[np.argmin(np.abs(inner_side[:, 2] - (rim_z - 0.015)))]
    outer = side[np.argmin(np.abs(side[:, 2] - inner[2]))]
    g = Grasp(np.array([outer, inner]), np.array([[0, 1.0, 0], [0, -1.0, 0]]))
    top = solve(ROBOTIQ_2F85, mesh, g, approach_hint=np.array([0, 0, -1.0]))
    assert top.valid, top.detail
    assert top.approach @ np.array([0, 0, -1.0]) > 0.9
    assert top.width < 0.02  # across the wall, not the whole mug
    # the same pinch, but only side approaches allowed: the outer finger would have to pass
    # through the wall (the pads sit 1.5 cm below the rim) -> no collision-free approach
    side_only = SolveParams(approach_steps=1)
    r = solve(ROBOTIQ_2F85, mesh, g, approach_hint=np.array([1.0, 0, 0]), params=side_only)
    assert not r.valid and r.failure == "no_collision_free_approach"
    # and a gripper posed through the wall directly collides (the boxes, checked exactly)
    col = MeshCollider(mesh)
    pose = frame_from_axes([0, 1.0, 0], [1.0, 0, 0], (outer + inner) / 2)
    assert any(col.collides(b) for b in ROBOTIQ_2F85.boxes(0.02, pose))


def test_close_gripper_executes_a_stored_pose() -> None:
    """A stored gripper grasp (pose) re-derives its contacts by closing on the mesh."""
    mesh = _cylinder()
    g = Grasp(np.array([[0.03, 0.0, 0.06], [-0.03, 0.0, 0.06]]),
              np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    solved = solve(FRANKA_HAND, mesh, g, approach_hint=np.array([0, 1.0, 0]))
    again = close_gripper(FRANKA_HAND, mesh, solved.pose)
    assert again.valid
    np.testing.assert_allclose(again.pose, solved.pose, atol=1e-6)
    assert again.width == pytest.approx(solved.width, abs=1e-6)
    np.testing.assert_allclose(np.sort(again.contacts, axis=0), np.sort(solved.contacts, axis=0),
                               atol=1e-6)
    # the same pose moved below the cylinder's base: the pads close on nothing
    low = solved.pose.copy()
    low[2, 3] = -0.05
    assert close_gripper(FRANKA_HAND, mesh, low).failure == "pad_missed"


def test_pinch_fallback_when_the_object_is_wider_than_the_stroke() -> None:
    """Rim contacts around an 8 cm mug, a 5 cm gripper: it pinches the wall instead."""
    mug = families.generate("mug")
    mesh = mug.mesh()
    rim = [g for g in families.demo_grasps(mug) if g.label == "rim"][0]
    small = replace(ROBOTIQ_2F85, name="small", stroke_max=0.05)
    r = solve(small, mesh, rim, approach_hint=np.array([0, 0, -1.0]))
    assert r.valid, r.detail
    assert r.diagnostics["strategy"] == "pinch"
    assert r.width < 0.02  # across the wall, not the mug
    assert r.approach @ np.array([0, 0, -1.0]) > 0.9  # from the top: one pad inside the cup
    _check_frame(r, small)
    # the enclosing strategy alone reports why it could not: the mug is wider than the stroke
    enclose_only = solve(small, mesh, Grasp(rim.positions[:2], rim.normals[:2]),
                         params=SolveParams(approach_steps=4))
    assert enclose_only.valid or enclose_only.failure in {"width_out_of_stroke",
                                                          "no_collision_free_approach"}


def test_a_pinch_too_deep_in_a_wide_cup_slides_up_the_wall() -> None:
    # an open thin-walled tube, 120 mm across (wider than the Franka hand's 80 mm stroke):
    # contacts 45 mm below the rim, deeper than its fingers (45 mm) reach from the top with the
    # palm above the rim; a side approach would push a finger through the wall
    tm = trimesh.creation.annulus(r_min=0.057, r_max=0.06, height=0.1, sections=64)
    tm.apply_translation([0, 0, 0.05])
    mesh = Mesh(tm)
    a = np.radians([90, 210, 330])
    p = np.stack([0.06 * np.cos(a), 0.06 * np.sin(a), np.full(3, 0.055)], axis=1)
    n = np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)
    down = np.array([0, 0, -1.0])
    stuck = solve(FRANKA_HAND, mesh, Grasp(p, n), approach_hint=down,
                  params=SolveParams(slide=0.0))
    assert not stuck.valid and stuck.failure == "width_out_of_stroke"
    r = solve(FRANKA_HAND, mesh, Grasp(p, n), approach_hint=down)
    assert r.valid, r.detail
    assert r.diagnostics["strategy"] == "slide" and "slid" in r.detail
    slid = r.diagnostics["slid"]
    assert 0 < slid <= SolveParams().slide + 1e-9
    # slid up the wall (towards the palm's side), pinching across it from the top
    i = r.diagnostics["slid_from"]
    local = (r.contacts - r.pose[:3, 3]) @ r.pose[:3, :3]
    # the wall's 3 mm, plus the curved wall's sag under the 20 mm flat pads (2 x ~0.9 mm)
    assert 0.003 <= r.width <= 0.005
    assert np.abs(local[:, 0]).max() == pytest.approx(r.width / 2, abs=2e-3)
    np.testing.assert_allclose(r.approach, down, atol=0.02)
    assert r.contacts[:, 2].min() >= p[i, 2] - 1e-3  # nowhere below the target contact
    _check_frame(r, FRANKA_HAND)


def _brute_force_hits(col: MeshCollider, o: np.ndarray, d: np.ndarray, reach: float
                      ) -> list[np.ndarray]:
    """Every hit distance of each ray, Moeller-Trumbore against every triangle (both faces)."""
    tri = col.triangles
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pvec = np.cross(d, e2)
    det = np.einsum("qi,qi->q", e1, pvec)
    ok = np.abs(det) > 1e-18
    out = []
    for x in o:
        tvec = x - tri[:, 0]
        u = np.einsum("qi,qi->q", tvec, pvec) / np.where(ok, det, 1.0)
        qvec = np.cross(tvec, e1)
        v = (qvec @ d) / np.where(ok, det, 1.0)
        t = np.einsum("qi,qi->q", qvec, e2) / np.where(ok, det, 1.0)
        eps = 1e-9
        hit = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t >= 0) & (t <= reach)
        out.append(np.sort(t[hit]))
    return out


@pytest.mark.parametrize("shape", ["cylinder", "mug"])
def test_raycast_all_finds_every_crossing(shape: str) -> None:
    """The projected ray cast (broad phase on the centres, near triangles projected per cast)
    against brute force over every triangle, along fresh directions (as robustness draws cast)."""
    mesh = _cylinder() if shape == "cylinder" else families.generate("mug").mesh()
    col = MeshCollider(mesh, projections=2)
    rng = np.random.default_rng(3)
    lo, hi = mesh.bounds
    for _ in range(12):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        helper = np.cross(d, [0.3, 0.5, 0.8])
        helper /= np.linalg.norm(helper)
        other = np.cross(d, helper)
        centre = rng.uniform(lo, hi) - d * 0.15
        grid = rng.uniform(-0.01, 0.01, (25, 2))
        o = centre + grid[:, :1] * helper + grid[:, 1:] * other
        dist, face = col.raycast_all(o, d, 0.3)
        ref = _brute_force_hits(col, o, d, 0.3)
        for k in range(len(o)):
            got = dist[k][np.isfinite(dist[k])]
            # brute force counts a ray through a shared edge once per triangle: merge those
            want = ref[k][np.r_[True, np.diff(ref[k]) > 1e-10]] if len(ref[k]) else ref[k]
            np.testing.assert_allclose(got, want, atol=1e-9)
            assert (face[k][np.isfinite(dist[k])] >= 0).all()
        # cached and uncached frames give the same answer
        again = MeshCollider(mesh, projections=0).raycast_all(o, d, 0.3)
        np.testing.assert_array_equal(again[0], dist)
        np.testing.assert_array_equal(again[1], face)


def test_the_palm_core_prefilter_is_sound_and_changes_no_configuration(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A candidate the palm core rejects collides at every re-centring the closing can give;
    and the searches find the same configurations with and without the prefilter."""
    import graspcore.grippers.solve as solve_mod
    from graspcore.grippers.solve import _palm_core_collides, _sweep_boxes

    mug = families.generate("mug")
    mesh = mug.mesh()
    col = MeshCollider(mesh)
    params = SolveParams()
    rng = np.random.default_rng(5)
    rejected = 0
    for _ in range(60):
        x = rng.normal(size=3)
        z = rng.normal(size=3)
        pose = frame_from_axes(x, z - (z @ x) / (x @ x) * x,
                               rng.uniform(mesh.bounds[0], mesh.bounds[1]))
        shift = 0.02
        if not _palm_core_collides(ROBOTIQ_2F85, col, pose, shift, params):
            continue
        rejected += 1
        for s in np.linspace(-shift, shift, 5):
            moved = pose.copy()
            moved[:3, 3] += pose[:3, 0] * s
            palm = _sweep_boxes(ROBOTIQ_2F85, moved, 0.05, params.standoff)[0]
            assert col.collides(palm, -params.clearance)
    assert rejected > 5  # the property was exercised
    grasps = [g for g in families.demo_grasps(mug)]
    robust = SolveParams(select="robust")
    cases = [(g, h, p) for g in grasps for h in (None, np.array([0, 0, -1.0]))
             for p in (params, robust)]
    with_core = [solve(ROBOTIQ_2F85, mesh, g, h, p) for g, h, p in cases]
    monkeypatch.setattr(solve_mod, "_palm_core_collides", lambda *a: False)
    without = [solve(ROBOTIQ_2F85, mesh, g, h, p) for g, h, p in cases]
    assert any(r.valid for r in with_core)
    for a, b in zip(with_core, without, strict=True):
        assert a.valid == b.valid
        if a.valid:
            np.testing.assert_array_equal(a.pose, b.pose)
            assert a.pre_grasp_width == b.pre_grasp_width
            assert a.diagnostics.get("robustness") == b.diagnostics.get("robustness")
        else:
            assert a.failure == b.failure


def _sat_all(col: MeshCollider, box: Box, margin: float) -> np.ndarray:
    """Faces intersecting ``box``: the 13-axis separating-axis test on every triangle."""
    h = np.maximum(np.asarray(box.half_extents) + margin, 0.0)
    v = (col.triangles - box.center) @ box.rotation
    e = col.edges @ box.rotation
    axes = [np.broadcast_to(a, (len(v), 3)) for a in np.eye(3)]
    axes.append(np.cross(e[:, 0], e[:, 1]))
    axes += [np.cross(np.broadcast_to(a, (len(v), 3)), e[:, j]) for a in np.eye(3)
             for j in range(3)]
    hit = np.ones(len(v), dtype=bool)
    for ax in axes:
        p = np.einsum("qk,qvk->qv", ax, v)
        r = np.abs(ax) @ h
        hit &= ~((p.min(axis=1) > r) | (p.max(axis=1) < -r))
    return np.flatnonzero(hit)


def test_box_hits_equal_the_exhaustive_separating_axis_test() -> None:
    mesh = families.generate("mug").mesh()
    col = MeshCollider(mesh)
    rng = np.random.default_rng(11)
    lo, hi = mesh.bounds
    some = 0
    for _ in range(80):
        rot = frame_from_axes(rng.normal(size=3), rng.normal(size=3), [0, 0, 0])[:3, :3]
        box = Box("b", rng.uniform(lo - 0.03, hi + 0.03), rng.uniform(0.002, 0.06, 3), rot)
        for margin in (0.0, -0.001):
            got = col.box_hits(box, margin)
            np.testing.assert_array_equal(got, _sat_all(col, box, margin))
            assert col.collides(box, margin) == (len(got) > 0)
            some += len(got) > 0
    assert 10 < some < 150  # both outcomes exercised


def _tapered_cup(r_bottom: float = 0.066, r_top: float = 0.044, height: float = 0.09,
                 wall: float = 0.003) -> Mesh:
    """An open cup whose 3 mm wall narrows upwards by 13.7 degrees (a glass's bowl)."""
    inner_bottom = r_bottom - wall - (r_bottom - r_top) * wall / height
    profile = np.array([[0, 0], [r_bottom, 0], [r_top, height], [r_top - wall, height],
                        [inner_bottom, wall], [0, wall]])
    return Mesh(trimesh.creation.revolve(profile, sections=64))


def test_a_tapered_wall_is_pinched_along_its_normal() -> None:
    # three contacts round the wall 20 mm below the rim, 85 mm apart: no 80 mm enclose; pads
    # closing square to the top-down approach touch the tapered wall at opposite edges (no
    # force closure, at the contacts or slid up to the rim), so the pinch closes along the
    # wall's normal, its approach tilted with it (failed as width_out_of_stroke before)
    mesh = _tapered_cup()
    z, slope = 0.07, (0.066 - 0.044) / 0.09
    a = np.radians([90, 210, 330])
    d = np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)
    p = d * (0.066 - slope * z)
    p[:, 2] = z
    n = d + np.array([0.0, 0.0, slope])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    hint = np.array([0.0, 0.0, -1.0])
    for gripper in (FRANKA_HAND, ROBOTIQ_2F85):
        r = solve(gripper, mesh, Grasp(p, n), approach_hint=hint)
        assert r.valid, (gripper.name, r.failure, r.detail)
        _check_frame(r, gripper)
        assert r.diagnostics["strategy"] == "pinch"
        assert r.width < 0.006 and r.epsilon > 0.01
        # the closing axis is a contact's normal (tilted 13.7 degrees), not horizontal
        assert np.abs(n @ r.pose[:3, 0]).max() > 0.999
        assert abs(r.pose[2, 0]) > 0.2
        assert r.approach @ hint > np.cos(np.radians(20))


def test_pinch_axes() -> None:
    from graspcore.grippers.solve import pinch_axes

    down = np.array([0.0, 0.0, -1.0])
    square = np.array([1.0, 0.0, 0.0])
    axes = pinch_axes(square, down)
    assert len(axes) == 1
    np.testing.assert_allclose(axes[0], -square)
    tilted = np.array([np.cos(0.2), 0.0, np.sin(0.2)])
    axes = pinch_axes(tilted, down)
    assert len(axes) == 2
    np.testing.assert_allclose(axes[0], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(axes[1], -tilted)
    up = np.array([0.1, 0.0, 1.0]) / np.linalg.norm([0.1, 0.0, 1.0])  # a rim's top face
    axes = pinch_axes(up, down)
    assert len(axes) == 1
    np.testing.assert_allclose(axes[0], -up)


def test_the_skipped_directions_are_those_the_coarse_grid_left_out() -> None:
    from graspcore.grippers.approach import approach_candidates, approach_steps_order

    axis, z0 = np.array([1.0, 0.0, 0.0]), np.array([0.2, 0.1, -1.0])
    full = approach_candidates(axis, z0, 36)
    coarse = approach_candidates(axis, z0, 12)
    keep = approach_steps_order(36) % 3 != 0
    assert keep.sum() == 24
    # the coarse grid is the full one's every third step, in the same order
    np.testing.assert_allclose(full[~keep], coarse, atol=1e-12)
    # the skipped set is the rest: together they are every direction once
    both = np.concatenate([coarse, full[keep]])
    gaps = np.sort(np.arctan2(both @ np.cross(axis, full[0]), both @ full[0]))
    np.testing.assert_allclose(np.diff(gaps), 2 * np.pi / 36, atol=1e-9)
