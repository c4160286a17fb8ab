"""Parallel-jaw solve with select="robust": the robustness proxy and the choice it makes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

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
