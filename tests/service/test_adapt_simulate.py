"""POST /adapt simulate=N: MuJoCo trials of the chosen gripper grasp, stored in the result."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from service.jobs import compute
from service.jobs.runner import _simulate_adapted
from tests.service.conftest import assert_problem, configure
from tests.service.test_adapt import _adapt, demos  # noqa: F401  (the fixture)

pytest.importorskip("mujoco")
R = 0.03


def _gripper_result(width: float = 2 * R, valid: bool = True, kind: str = "parallel_jaw"):
    """A pipeline result carrying a gripper grasp (object frame = upload frame here)."""
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 2] = [0, 1, 0], [1, 0, 0]
    pose[:3, 1] = np.cross(pose[:3, 2], pose[:3, 0])
    pre = pose.copy()
    pre[:3, 3] -= 0.05 * pose[:3, 2]
    g = {"model": "franka_hand", "kind": kind, "valid": valid, "pose": pose.tolist(),
         "width": width, "pre_grasp": pre.tolist(), "pre_grasp_width": 0.075, "epsilon": 0.1,
         "frame": "object", "upload": {"pose": pose.tolist(), "pre_grasp": pre.tolist()}}
    return {"success": True, "gripper": g}


def test_adapted_gripper_grasp_is_read_in_the_upload_frame():
    g = compute.adapted_gripper_grasp(_gripper_result())
    assert isinstance(g, dict) and g["model"] == "franka_hand" and g["width"] == 2 * R
    assert isinstance(compute.adapted_gripper_grasp({"success": False, "gripper": None}), str)
    assert isinstance(compute.adapted_gripper_grasp(_gripper_result(valid=False)), str)
    assert isinstance(compute.adapted_gripper_grasp(_gripper_result(kind="three_finger")), str)


def test_simulate_step_on_a_constructed_result(client):
    """The runner's step after the gripper judge, on a result that carries a gripper grasp."""
    configure(client, sim_decomposition="convex_hull")
    rt = client.app.state.graspdb
    mesh = trimesh.creation.cylinder(radius=R, height=0.1, sections=48).export(file_type="stl")
    from service.jobs.requests import AdaptRequest

    films = []

    def step(result, seed=0):
        sim, film = _simulate_adapted(job_id="0" * 32, data=mesh, fmt="stl", result=result,
                                      request=AdaptRequest(simulate=3, seed=seed,
                                                           gripper="franka_hand"),
                                      settings=rt.settings, db=rt.db, limits=rt.limits,
                                      call=rt.pool.run_sync)
        films.append(film)
        return sim

    sim = step(_gripper_result())
    # the filmstrip of trial 0 comes back for the row, or the result says why there is none
    assert (films[0] is not None) == sim["filmstrip"]
    assert films[0] is None or films[0].startswith(b"\x89PNG")
    assert films[0] is not None or "filmstrip_status" in sim
    assert sim["n_trials"] == 3 and sim["successes"] == 3 and sim["sim_version"] == "sim-1"
    assert sim["gripper"] == "franka_hand" and sim["solved"] is False
    assert step(_gripper_result(), seed=0)["trials"] == sim["trials"]  # deterministic
    bad = step(_gripper_result(width=0.5))  # beyond the stroke: the adaptation is kept
    assert bad["skipped"] and bad["error"]["type"].endswith("/input-invalid")
    assert step({"success": False, "gripper": None})["skipped"]
    assert films[-2:] == [None, None]


def test_adapt_with_simulate_stores_the_trials(client, demos):  # noqa: F811
    configure(client, sim_decomposition="convex_hull")
    r = _adapt(client, k=2, gripper="parallel_jaw", simulate=2)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["options"]["simulate"] == 2
    sim = out["result"]["simulation"]
    g = out["result"]["gripper"]
    if out["result"]["success"] and g and g["valid"]:
        assert sim["n_trials"] == 2 and len(sim["trials"]) == 2, sim
        assert sim["grasp"]["pose"] == g["upload"]["pose"]
    else:
        assert sim["skipped"]
    assert client.get(f"/adaptations/{out['id']}").json() == out
    # the views show the simulation: its rate in the title, the filmstrip below the plot
    view = client.get(f"/adaptations/{out['id']}/view")
    assert view.status_code == 200, view.text
    assert 'id="graspdb-simulation"' in view.text
    film = client.get(f"/adaptations/{out['id']}/filmstrip.png")
    if sim.get("filmstrip"):
        assert f"simulated {100 * sim['rate']:.0f} % ({sim['successes']}/2)" in view.text
        assert film.status_code == 200 and film.content.startswith(b"\x89PNG")
        assert film.headers["content-type"] == "image/png"
        assert 'id="graspdb-filmstrip"' in view.text and "data:image/png;base64," in view.text
    else:
        assert_problem(film, 404, "not-found")
        assert 'id="graspdb-filmstrip"' not in view.text


def test_an_adaptation_without_simulation_has_no_filmstrip(client, demos):  # noqa: F811
    r = _adapt(client, k=2)
    assert r.status_code == 200, r.text
    aid = r.json()["id"]
    body = assert_problem(client.get(f"/adaptations/{aid}/filmstrip.png"), 404, "not-found")
    assert "simulate=0" in body["detail"]
    view = client.get(f"/adaptations/{aid}/view")
    assert view.status_code == 200 and 'id="graspdb-simulation"' not in view.text
    assert_problem(client.get(f"/adaptations/{'f' * 32}/filmstrip.png"), 404, "not-found")


def test_simulation_title_and_block():
    from graspcore.viz import result_title, simulation_title
    from service.api.figures import simulation_block

    sim = {"rate": 0.75, "successes": 12, "n_trials": 16, "wilson_interval": [0.505, 0.898],
           "sim_version": "sim-1", "decomposition": {"single_hull": True}, "filmstrip": False,
           "filmstrip_status": "rendering unavailable (no EGL)"}
    assert simulation_title(sim) == "simulated 75 % (12/16) [50, 90] sim-1 (single hull)"
    assert simulation_title(None) == "" and simulation_title({"skipped": "no grasp"}) == \
        "simulation skipped"
    assert result_title({"success": True, "simulation": sim}).endswith("(single hull)")
    assert "simulated" not in result_title({"success": True, "simulation": None})
    block = simulation_block(sim, None)
    assert "No filmstrip: rendering unavailable (no EGL)" in block and "<img" not in block
    block = simulation_block(sim, b"\x89PNG\r\n\x1a\n")
    assert '<img id="graspdb-filmstrip"' in block and "data:image/png;base64,iVBORw" in block
    assert simulation_block(None, None) == ""
    assert "no grasp" in simulation_block({"skipped": "no grasp <b>"}, None)
    assert "<b>" not in simulation_block({"skipped": "no grasp <b>"}, None)  # escaped


def test_simulate_needs_a_parallel_jaw_gripper(client):
    assert_problem(_adapt(client, simulate=2), 422, "validation-error")
    assert_problem(_adapt(client, simulate=2, gripper="three_finger"), 422, "validation-error")
    assert_problem(_adapt(client, simulate=65, gripper="parallel_jaw"), 422, "validation-error")
