"""AdaptParams.simulate_rank: accepted grasps ranked by simulated success (issue #16 item 5)."""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import pytest

import graspcore.simulation as simulation
from graspcore.errors import GraspSpecError
from graspcore.mesh import Mesh
from graspcore.pipeline import AdaptParams, Candidate, adapt
from tests.graspcore.test_pipeline import FAST, cup, rim_grasp

RANK = replace(FAST, gripper="parallel_jaw", simulate_rank=4, simulate_geometry="convex_hull")


@pytest.fixture(scope="module")
def demo() -> Mesh:
    return cup()


@pytest.fixture(scope="module")
def new() -> Mesh:
    return cup(r=0.045)


def grasps(demo: Mesh) -> list[Any]:
    return [rim_grasp(demo, 0.85, "rim"), rim_grasp(demo, 0.5, "body"),
            rim_grasp(demo, 0.3, "low")]


class FakeTrials:
    """Stands in for MuJoCo: the n-th simulated grasp gets ``rates[n]`` (the ranking logic
    under test is the pipeline's; the simulator has its own tests)."""

    def __init__(self, rates: list[float]) -> None:
        self.rates, self.calls = list(rates), []

    def __call__(self, model: Any, grasp: Any, *, trials: int, seed: int) -> Any:
        self.calls.append(grasp)
        k = int(round(self.rates[len(self.calls) - 1] * trials))
        return SimpleNamespace(successes=k, n_trials=trials, rate=k / trials,
                               interval=(0.0, 1.0), summary=lambda: {"failures": {}})


def model(mesh: Mesh) -> Any:
    return SimpleNamespace(decomposition=SimpleNamespace(method="fake"))


def test_the_best_simulated_grasp_is_reported(demo: Mesh, new: Mesh,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    plain = adapt(new, [Candidate("a", demo, grasps(demo))], replace(RANK, simulate_rank=0))
    assert plain.simulation_ranking is None and "simulation_ranking" not in plain.to_json()
    accepted = [a.grasp_label for a in plain.attempts if a.outcome == "success"]
    assert len(accepted) >= 2, plain.attempts  # more than one grasp to choose among
    assert plain.grasp is not None and plain.grasp.label == accepted[0]  # the first accepted
    fake = FakeTrials([0.25, 0.75, 0.5])
    monkeypatch.setattr(simulation, "simulate_grasp", fake)
    res = adapt(new, [Candidate("a", demo, grasps(demo))], RANK, simulation_model=model)
    rk = res.simulation_ranking
    assert rk is not None and rk["reached_threshold"] and rk["geometry"] == "fake"
    assert [r["label"] for r in rk["grasps"]] == accepted  # every accepted grasp, in order
    best = accepted[1]  # the second simulated scores 0.75
    assert rk["chosen"] == 1 and rk["grasps"][1]["rate"] == 0.75
    assert res.success and res.grasp is not None and res.grasp.label == best
    assert res.grasps[0].label == best
    chosen_attempt = next(a for a in res.attempts if a.grasp_label == best)
    assert res.gripper is chosen_attempt.gripper
    assert not res.warnings
    out = json.loads(json.dumps(res.to_json()))
    assert out["simulation_ranking"]["chosen"] == 1 and out["grasp"]["label"] == best


def test_falls_back_down_the_ranking_below_the_threshold(
        demo: Mesh, new: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    one = [rim_grasp(demo, 0.85, "rim")]
    cands = [Candidate("a", demo, one), Candidate("b", demo, one), Candidate("c", demo, one)]
    fake = FakeTrials([0.25, 1.0, 0.5])
    monkeypatch.setattr(simulation, "simulate_grasp", fake)
    res = adapt(new, cands, replace(RANK, simulate_threshold=0.9), simulation_model=model)
    assert res.demo_id == "b" and res.simulation_ranking["reached_threshold"]
    assert [r["demo_id"] for r in res.simulation_ranking["grasps"]] == ["a", "b"]  # c not tried
    assert [a.demo_id for a in res.attempts] == ["a", "b"]
    # without the option the first candidate's accepted grasp ends the search
    assert adapt(new, cands, replace(RANK, simulate_rank=0)).demo_id == "a"


def test_none_reaches_the_threshold_best_reported_with_a_warning(
        demo: Mesh, new: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    one = [rim_grasp(demo, 0.85, "rim")]
    cands = [Candidate("a", demo, one), Candidate("b", demo, one)]
    monkeypatch.setattr(simulation, "simulate_grasp", FakeTrials([0.25, 0.5]))
    res = adapt(new, cands, replace(RANK, simulate_threshold=0.9, k=2), simulation_model=model)
    assert res.success and res.demo_id == "b"
    assert not res.simulation_ranking["reached_threshold"]
    assert any("below the threshold 90 %" in w for w in res.warnings)


def test_with_mujoco_deterministic(demo: Mesh, new: Mesh) -> None:
    pytest.importorskip("mujoco")
    cands = [Candidate("a", demo, [rim_grasp(demo, 0.5, "body")])]
    a = adapt(new, cands, RANK)
    b = adapt(new, cands, RANK)
    rk = a.simulation_ranking
    assert rk is not None and rk["geometry"] == "convex_hull" and rk["trials"] == 4
    row = rk["grasps"][rk["chosen"]]
    assert row["n_trials"] == 4 and row["rate"] == row["successes"] / 4
    assert rk == b.simulation_ranking  # same seed, same trials
    assert a.seconds["simulate"] > 0


@pytest.mark.parametrize("bad", [dict(simulate_rank=-1), dict(simulate_rank=1.5),
                                 dict(simulate_rank=10_000), dict(simulate_threshold=1.5),
                                 dict(simulate_geometry="vhacd"), dict(gripper=None),
                                 dict(gripper="three_finger")])
def test_bad_parameters(demo: Mesh, new: Mesh, bad: dict) -> None:
    with pytest.raises(GraspSpecError, match="simulate_|gripper"):
        adapt(new, [Candidate("a", demo, [rim_grasp(demo)])], replace(RANK, **bad))


def test_params_validate_directly() -> None:
    AdaptParams(gripper="parallel_jaw", simulate_rank=8).validate()
    with pytest.raises(GraspSpecError):
        AdaptParams(simulate_rank=8).validate()


def test_a_given_decomposition_is_carried_into_the_searched_frame(
        demo: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np
    from scipy.spatial.transform import Rotation

    from graspcore.errors import GraspError
    from graspcore.simulation import decompose

    lying = np.eye(4)  # the new cup lying on its side, off the origin: upright="pca" turns it
    lying[:3, :3] = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    lying[:3, 3] = [0.2, -0.1, 0.05]
    new = cup(r=0.045).transformed(lying)
    given = decompose(new, method="convex_hull")
    calls: list[int] = []

    def stored() -> Any:
        calls.append(1)
        return given

    seen: list[Any] = []

    def trials(model: Any, grasp: Any, *, trials: int, seed: int) -> Any:
        seen.append(model)
        return SimpleNamespace(successes=trials, n_trials=trials, rate=1.0, interval=(0.5, 1.0),
                               summary=lambda: {"failures": {}})

    monkeypatch.setattr(simulation, "simulate_grasp", trials)
    monkeypatch.setattr(simulation.objects, "decompose", None)  # never decomposed again
    params = replace(RANK, upright="pca")
    res = adapt(new, [Candidate("a", demo, grasps(demo))], params,
                simulation_decomposition=stored)
    assert res.success and seen and calls == [1]  # read once, for every simulated grasp
    t = np.asarray(res.upright_transform)
    assert not np.allclose(t, np.eye(4))
    d = seen[0].decomposition
    assert d.mesh_hash != given.mesh_hash and d.method == "convex_hull"
    np.testing.assert_allclose(d.parts[0].vertices,
                               given.parts[0].vertices @ t[:3, :3].T + t[:3, 3], atol=1e-12)
    # the parts are where the searched (upright) mesh is: its bounds are theirs
    up = new.transformed(t)
    np.testing.assert_allclose(d.parts[0].vertices.min(axis=0), up.bounds[0], atol=1e-9)
    # a decomposition of another mesh is refused
    with pytest.raises(GraspError, match="another mesh"):
        adapt(new, [Candidate("a", demo, grasps(demo))], params,
              simulation_decomposition=lambda: decompose(cup(), method="convex_hull"))
