"""The slide stage's cheaper candidates choose the same configurations (issue 15).

``data/bowl_solves_expected.json`` holds the parallel-jaw solves the pipeline's gripper step
makes for the two bowl queries of ``bench/grippers_adapt.py`` (seed library ``bowl_2007_00`` and
``bowl_2007_02``; robust selection; two pinches and two slid pinches each) with the results of
the code before the change (commit in the file's note); the meshes, as the solver got them
(the demo bowls and the queries in the pipeline's frames), in ``bowl_solves_meshes.npz``.
Every solve must give the same pose, width, opening, robustness, failure and detail: the
discrete outcomes (validity, failure, detail, strategy, approaches tried, candidates scored,
robustness) exactly, the floats to 1e-12 relative. (The references were computed on an Intel
machine; on another CPU the same code differs in the last bit or two of some floats, up to
4e-16 relative, from its BLAS kernels. ``test_fast_paths.py`` checks the fast paths bit for
bit against their references in the same process.)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspcore.grippers import get_gripper
from graspcore.grippers.solve import SolveParams, solve_parallel_jaw
from graspcore.mesh import Mesh

DATA = Path(__file__).parent / "data"
CASES = json.loads((DATA / "bowl_solves_expected.json").read_text())["cases"]
_ARRAYS = np.load(DATA / "bowl_solves_meshes.npz")


def _mesh(i: int) -> Mesh:
    return Mesh(trimesh.Trimesh(vertices=_ARRAYS[f"v{i}"], faces=_ARRAYS[f"f{i}"].astype(np.int64),
                                process=False, validate=False))


def _params(d: dict) -> SolveParams:
    return SolveParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def test_the_stored_cases_cover_the_slide_stage() -> None:
    strategies = [c["expected"]["strategy"] for c in CASES]
    assert strategies.count("slide") == 4 and all(c["expected"]["valid"] for c in CASES)


@pytest.mark.parametrize("case", CASES, ids=[f"{c['query']}-{i}" for i, c in enumerate(CASES)])
def test_bowl_solve_matches_the_reference(case: dict) -> None:
    mesh = _mesh(case["mesh"])
    hint = None if case["hint"] is None else np.array(case["hint"])
    g = solve_parallel_jaw(get_gripper(case["gripper"]), mesh, np.array(case["positions"]),
                           np.array(case["normals"]), hint, _params(case["params"]))
    exp = case["expected"]
    d = g.diagnostics
    assert g.valid == exp["valid"] and g.failure == exp["failure"] and g.detail == exp["detail"]
    assert d.get("strategy") == exp["strategy"] and d.get("slid") == exp["slid"]
    assert d.get("approaches_tried") == exp["approaches_tried"]
    assert d.get("candidates_scored") == exp["candidates_scored"]
    assert d.get("robustness") == exp["robustness"]
    assert d.get("approach_free") == exp["approach_free"]
    close = {"rtol": 1e-12, "atol": 1e-15}
    np.testing.assert_allclose(np.asarray(g.pose), np.array(exp["pose"]), **close)
    for got, want in ((g.width, exp["width"]), (g.pre_grasp_width, exp["opening"]),
                      (g.epsilon, exp["epsilon"]), (g.residual, exp["residual"])):
        assert got == pytest.approx(want, rel=1e-12, abs=1e-15)
    np.testing.assert_allclose(np.asarray(g.contacts), np.array(exp["contacts"]), **close)
