"""Parallel-jaw solve with select="robust": the robustness proxy and the choice it makes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

import graspcore.grippers.solve as solve_module
from graspcore.errors import GraspSpecError
from graspcore.grasp import Grasp
from graspcore.grippers import GENERIC_PARALLEL_JAW, ROBOTIQ_2F85
from graspcore.grippers.solve import SolveParams, robustness, solve
from graspcore.mesh import Mesh
from tests.graspcore.test_pipeline import cup, rim_grasp

ROBUST = SolveParams(select="robust")


def _cylinder(radius: float, height: float = 0.12) -> Mesh:
    tm = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    tm.apply_translation([0, 0, height / 2])
    return Mesh(tm)


def _pinch(radius: float) -> Grasp:
    p = np.array([[radius, 0.0, 0.06], [-radius, 0.0, 0.06]])
    return Grasp(p, np.array([[1.0, 0, 0], [-1.0, 0, 0]]))


def test_robustness_is_seeded_and_sees_a_tight_opening() -> None:
    mesh = _cylinder(0.03)
    r = solve(ROBOTIQ_2F85, mesh, _pinch(0.03), np.array([0, -1.0, 0]))
    assert r.valid
    a = robustness(ROBOTIQ_2F85, mesh, r.pose, 0.08)
    assert a == robustness(ROBOTIQ_2F85, mesh, r.pose, 0.08)  # same seed, same draws
    assert a.draws == 16 and a.score == pytest.approx(1.0)
    # opened by 1 mm a side, a pose error of up to 5 mm strikes the cylinder on most draws
    tight = robustness(ROBOTIQ_2F85, mesh, r.pose, 0.062)
    assert tight.approach_free < 0.5 and tight.score <= tight.approach_free
    # with no error at all the tight opening is fine
    exact = robustness(ROBOTIQ_2F85, mesh, r.pose, 0.062,
                       replace(ROBUST, robust_translation=0.0, robust_rotation_deg=0.0))
    assert exact.score == 1.0


def test_robust_select_opens_wider_where_it_is_free() -> None:
    mesh = _cylinder(0.025)
    first = solve(ROBOTIQ_2F85, mesh, _pinch(0.025), np.array([0, -1.0, 0]))
    rob = solve(ROBOTIQ_2F85, mesh, _pinch(0.025), np.array([0, -1.0, 0]), ROBUST)
    assert first.valid and rob.valid
    assert first.pre_grasp_width == pytest.approx(first.width + 0.01)
    assert rob.pre_grasp_width == pytest.approx(rob.width + 0.03)  # the widest margin tried
    assert rob.diagnostics["select"] == "robust" and rob.diagnostics["robustness"] >= 0.8
    # robust enough at the hint: the demo's approach is kept
    np.testing.assert_allclose(rob.approach, first.approach, atol=1e-9)
    # the opening is capped by the stroke (a 40 mm radius leaves 5 mm of the 85 mm stroke)
    wide = solve(ROBOTIQ_2F85, _cylinder(0.04), _pinch(0.04), np.array([0, -1.0, 0]), ROBUST)
    assert wide.valid and wide.pre_grasp_width == pytest.approx(ROBOTIQ_2F85.stroke_max)


def test_robust_select_scores_no_worse_than_the_first_configuration() -> None:
    demo = cup()
    side = np.array([1.0, 0.0, 0.0])
    g = rim_grasp(demo)
    for hint in (None, side):
        first = solve(GENERIC_PARALLEL_JAW, demo, g, hint)
        rob = solve(GENERIC_PARALLEL_JAW, demo, g, hint, ROBUST)
        assert first.valid and rob.valid
        base = robustness(GENERIC_PARALLEL_JAW, demo, first.pose, first.pre_grasp_width)
        assert rob.diagnostics["robustness"] >= base.score
        again = robustness(GENERIC_PARALLEL_JAW, demo, rob.pose, rob.pre_grasp_width)
        assert again.score == rob.diagnostics["robustness"]
        assert rob.diagnostics["candidates_scored"] >= 1


def test_never_robust_enough_takes_the_best_scored() -> None:
    demo = cup()
    p = replace(ROBUST, robust_enough=1.0, select_candidates=4)
    rob = solve(GENERIC_PARALLEL_JAW, demo, rim_grasp(demo), np.array([1.0, 0, 0]), p)
    assert rob.valid and 1 <= rob.diagnostics["candidates_scored"] <= 4


@pytest.mark.parametrize("bad", [dict(select="best"), dict(select_candidates=0),
                                 dict(robust_draws=0), dict(robust_friction=(0.9, 0.5)),
                                 dict(wide_openings=(-0.01,)), dict(robust_enough=1.5)])
def test_bad_select_parameters(bad: dict) -> None:
    with pytest.raises(GraspSpecError):
        SolveParams(**bad)


def _cone() -> Mesh:
    tm = trimesh.creation.cone(radius=0.03, height=0.08, sections=32)
    tm.apply_translation([0, 0, 0.04])
    return Mesh(tm)


def _cone_pinch() -> Grasp:
    return Grasp(np.array([[0.015, 0, 0.04], [-0.015, 0, 0.04]]),
                 np.array([[1.0, 0, 0], [-1.0, 0, 0]]))


def test_batched_draw_qualities_equal_the_per_draw_calls(monkeypatch) -> None:
    # a cone: the draws close onto 4, 5 or 6 contacts (several batches) and one draw lacks
    # force closure; a cylinder at a tight opening: most draws strike it
    cone, cyl = _cone(), _cylinder(0.03)
    r_cone = solve(ROBOTIQ_2F85, cone, _cone_pinch(), np.array([0, -1.0, 0]), ROBUST)
    r_cyl = solve(ROBOTIQ_2F85, cyl, _pinch(0.03), np.array([0, -1.0, 0]))
    assert r_cone.valid and r_cyl.valid
    seen: list[tuple[set[int], np.ndarray, np.ndarray]] = []
    batched = solve_module._draw_epsilons

    def both(mesh, closed, params):
        got = batched(mesh, closed, params)
        seen.append(({len(cp) for cp, _, _ in closed}, got,
                     solve_module._draw_epsilons_one_by_one(mesh, closed, params)))
        return got

    monkeypatch.setattr(solve_module, "_draw_epsilons", both)
    for mesh, pose, opening in ((cone, r_cone.pose, r_cone.pre_grasp_width),
                                (cone, r_cone.pose, 0.07), (cyl, r_cyl.pose, 0.08),
                                (cyl, r_cyl.pose, 0.062)):
        a = robustness(ROBOTIQ_2F85, mesh, pose, opening)
        b = robustness(ROBOTIQ_2F85, mesh, pose, opening, batched=False)
        assert (a.score, a.approach_free, a.draws) == (b.score, b.approach_free, b.draws)
        assert a.mean_epsilon == pytest.approx(b.mean_epsilon, rel=0, abs=1e-12)
    for _, got, want in seen:
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        assert np.array_equal(got > 0, want > 0)
    assert any(len(counts) >= 2 for counts, _, _ in seen)  # a cone draw set: several batches
    assert any((want == 0).any() for _, _, want in seen)  # a draw without force closure
    assert any((want > 0).any() for _, _, want in seen)


def test_batched_robustness_selects_the_same_configurations(monkeypatch) -> None:
    demo = cup()
    cases = [(GENERIC_PARALLEL_JAW, demo, rim_grasp(demo), None),
             (GENERIC_PARALLEL_JAW, demo, rim_grasp(demo), np.array([1.0, 0.0, 0.0])),
             (ROBOTIQ_2F85, _cone(), _cone_pinch(), np.array([0, -1.0, 0]))]
    params = replace(ROBUST, robust_enough=1.0, select_candidates=4)  # score several
    batched = [solve(g, m, grasp, hint, params) for g, m, grasp, hint in cases]
    monkeypatch.setattr(solve_module, "_draw_epsilons", solve_module._draw_epsilons_one_by_one)
    for (g, m, grasp, hint), a in zip(cases, batched, strict=True):
        b = solve(g, m, grasp, hint, params)
        assert a.valid and b.valid
        np.testing.assert_array_equal(a.pose, b.pose)
        assert a.pre_grasp_width == b.pre_grasp_width
        assert a.diagnostics["robustness"] == b.diagnostics["robustness"]
        assert a.diagnostics["candidates_scored"] == b.diagnostics["candidates_scored"]


# -- the pre-grasp margin (issue 16): near-stroke grasps lose to firm pinches -------------------
def test_robust_score_discounts_a_margin_below_twice_the_pose_error() -> None:
    p = ROBUST  # robust_translation 5 mm: a 10 mm margin (5 mm a pad) covers it
    assert solve_module.robust_score(0.9, 0.010, p) == pytest.approx(0.9)
    assert solve_module.robust_score(0.9, 0.030, p) == pytest.approx(0.9)
    assert solve_module.robust_score(0.8, 0.004, p) == pytest.approx(0.8 * 0.4)
    assert solve_module.robust_score(0.8, -0.001, p) == 0.0
    exact = replace(ROBUST, robust_translation=0.0)
    assert solve_module.robust_score(0.7, 0.0, exact) == pytest.approx(0.7)
    assert solve_module.pre_grasp_margin(GENERIC_PARALLEL_JAW, 0.095, 0.13) == pytest.approx(0.005)


def _lip_pair(m: Mesh) -> Grasp:
    """Two contacts on the outside of a cup's lip, on opposite sides (a lip grasp)."""
    zhi = m.bounds[1, 2]
    v = m.nearest_vertices(np.array([[0.05, 0.0, zhi - 0.004], [-0.05, 0.0, zhi - 0.004]]))
    return Grasp(m.vertices[v], m.vertex_normals[v], "lip")


def test_a_near_stroke_enclosing_grasp_loses_to_a_firm_pinch_of_the_lip() -> None:
    wide = cup(r=0.047, h=0.1)  # 94 mm across: enclosed, the 100 mm jaw opens 3 mm a pad
    g = _lip_pair(wide)
    down = np.array([0.0, 0.0, -1.0])
    first = solve(GENERIC_PARALLEL_JAW, wide, g, down)  # select="first": unchanged
    assert first.valid and first.diagnostics["strategy"] == "enclose"
    assert first.width > 0.09
    rob = solve(GENERIC_PARALLEL_JAW, wide, g, down, ROBUST)
    assert rob.valid and rob.diagnostics["strategy"] == "pinch"
    assert rob.width < 0.02  # across the wall
    assert rob.diagnostics["margin"] >= 2 * ROBUST.robust_translation
    assert rob.diagnostics["score"] >= ROBUST.robust_enough
    # the enclosing configuration the robust search found first was not firm
    enclose_only = solve(GENERIC_PARALLEL_JAW, wide, g, down, replace(ROBUST, robust_enough=0.0))
    assert enclose_only.diagnostics["strategy"] == "enclose"
    assert enclose_only.diagnostics["margin"] < 2 * ROBUST.robust_translation
    assert enclose_only.diagnostics["score"] < enclose_only.diagnostics["robustness"]


def test_a_narrow_cup_keeps_its_enclosing_grasp() -> None:
    narrow = cup(r=0.03, h=0.1)  # 60 mm: the jaw opens 30 mm wider, nothing changes
    zhi = narrow.bounds[1, 2]
    v = narrow.nearest_vertices(np.array([[0.03, 0.0, zhi - 0.004], [-0.03, 0.0, zhi - 0.004]]))
    g = Grasp(narrow.vertices[v], narrow.vertex_normals[v], "lip")
    rob = solve(GENERIC_PARALLEL_JAW, narrow, g, np.array([0.0, 0.0, -1.0]), ROBUST)
    assert rob.valid and rob.diagnostics["strategy"] == "enclose"
    assert rob.diagnostics["score"] == rob.diagnostics["robustness"]
