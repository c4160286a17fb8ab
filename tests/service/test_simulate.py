"""POST /simulate: the REST contract, jobs with progress, determinism, the decomposition stored in
the database, filmstrips. Objects collide as their convex hull here (the decomposition itself is
tested in tests/graspcore/test_simulation.py); a cylinder is convex, so the hull is exact."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import trimesh

from service.catalog import simulation as sim_catalog
from service.jobs import compute, progress
from service.jobs.requests import SimulateRequest
from tests.service.conftest import assert_problem, configure, post_demo, sphere_grasp, sphere_ply

pytest.importorskip("mujoco")
R = 0.03
CYLINDER = trimesh.creation.cylinder(radius=R, height=0.10, sections=48).export(file_type="stl")


def side_pose() -> list[list[float]]:
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 2] = [0, 1, 0], [1, 0, 0]
    pose[:3, 1] = np.cross(pose[:3, 2], pose[:3, 0])
    return pose.tolist()


GRASP = {"model": "franka_hand", "pose": side_pose(), "width": 2 * R}


@pytest.fixture
def sim(client):
    configure(client, sim_decomposition="convex_hull")
    return client


def post(client, *, grasp=GRASP, gripper="franka_hand", mesh=CYLINDER, **form):
    data = {"grasp": json.dumps(grasp) if not isinstance(grasp, str) else grasp,
            "gripper": gripper, "trials": "3", "filmstrip": "false",
            **{k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in form.items()}}
    files = {"mesh": ("cylinder.stl", mesh)} if mesh is not None else None
    return client.post("/simulate", data=data, files=files)


def test_simulate_a_gripper_grasp_and_read_it_back(sim):
    r = post(sim, seed=1)
    assert r.status_code == 200, r.text
    body = r.json()
    assert r.headers["location"] == f"/simulations/{body['id']}"
    assert body["status"] == "succeeded" and body["success"] is True
    res = body["result"]
    assert res["sim_version"] == "sim-1" and res["n_trials"] == 3 and len(res["trials"]) == 3
    assert res["successes"] == 3 and res["rate"] == 1.0
    assert res["wilson_interval"][0] > 0.3 and res["wilson_interval"][1] == 1.0
    assert res["robust_quality"]["p_force_closure"] == 1.0
    assert res["gripper"] == "franka_hand" and res["solved"] is False
    assert body["options"]["trials"] == 3 and body["options"]["gripper"] == "franka_hand"
    again = sim.get(f"/simulations/{body['id']}").json()
    assert again["result"] == res
    job = sim.get(f"/jobs/{body['id']}").json()
    assert job["status"] == "succeeded" and job["kind"] == "simulate"
    assert job["result"] == f"/simulations/{body['id']}"
    assert_problem(sim.get(f"/adaptations/{body['id']}"), 404, "not-found")


def test_same_seed_same_rate_and_trials(sim):
    pose = np.array(side_pose())
    pose[:3, 3] = 0.025 * pose[:3, 0]  # off-centre: a marginal grasp, trials differ
    g = {"pose": pose.tolist(), "width": 2 * R}
    a, b = (post(sim, grasp=g, seed=7, trials=4).json()["result"] for _ in range(2))
    assert a["rate"] == b["rate"] and a["trials"] == b["trials"]


def test_decomposition_is_stored_once_and_then_read_from_the_database(sim):
    db = sim.app.state.graspdb.db
    first = post(sim, seed=0).json()["result"]["decomposition"]
    h = first["mesh_hash"]
    assert first["from_cache"] is False and first["method"] == "convex_hull"
    assert sim_catalog.count_decompositions(db, h) == 1
    assert sim_catalog.load_decomposition(db, h, "hull") is not None
    second = post(sim, seed=1).json()["result"]["decomposition"]
    assert second["from_cache"] is True and second["parts"] == first["parts"]
    assert sim_catalog.count_decompositions(db, h) == 1


def test_contact_grasp_is_solved_first(sim):
    contacts = {"contacts": [{"position": [0.0, R, 0.0], "normal": [0.0, 1.0, 0.0]},
                             {"position": [0.0, -R, 0.0], "normal": [0.0, -1.0, 0.0]}]}
    r = post(sim, grasp=contacts, gripper="robotiq_2f85", trials=2)
    assert r.status_code == 200, r.text
    res = r.json()["result"]
    assert res["solved"] is True and res["grasp"]["valid"] and res["gripper"] == "robotiq_2f85"


def test_on_a_stored_demo_mesh(sim):
    demo = post_demo(sim, mesh=sphere_ply(0.03), filename="s.ply",
                     grasps=[sphere_grasp(0.03)]).json()
    r = post(sim, mesh=None, demo_id=demo["id"], grasp={"pose": side_pose(), "width": 0.06},
             trials=2)
    assert r.status_code == 200, r.text
    assert r.json()["options"]["demo_id"] == demo["id"]
    assert_problem(post(sim, mesh=None, demo_id=99999), 404, "not-found")


def test_job_with_progress(sim):
    r = post(sim, wait=False, trials=4)
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/jobs/{job['id']}" and job["kind"] == "simulate"
    stages = set()
    deadline = time.monotonic() + 120
    while job["status"] in ("queued", "running") and time.monotonic() < deadline:
        stages.add(job["stage"])
        time.sleep(0.05)
        job = sim.get(f"/jobs/{job['id']}").json()
    assert job["status"] == "succeeded" and job["progress"] == 1.0
    trial_stages = {s for s in stages if s.startswith("trial ")}
    assert all(s.endswith(" of 4") for s in trial_stages), stages
    assert sim.get(job["result"]).json()["result"]["n_trials"] == 4


def test_progress_reports_trial_i_of_n():
    """The job's CPU function reports ``trial i of N`` with fraction i/N (the pool's sink)."""
    seen: list[tuple[str, str, float]] = []

    class Sink:
        def put_nowait(self, item):
            seen.append(item)

    progress.install(Sink())
    try:
        with progress.running("job1"):
            out = compute.simulate(
                data=CYLINDER, fmt="stl", request=SimulateRequest(
                    grasp=GRASP, gripper="franka_hand", trials=3, filmstrip=False),
                limits=compute.LIMITS, method="convex_hull", decomposition_timeout=10.0)
    finally:
        progress.install(None)
    trials = [(stage, f) for job, stage, f in seen if stage.startswith("trial")]
    assert trials == [("trial 1 of 3", 1 / 3), ("trial 2 of 3", 2 / 3), ("trial 3 of 3", 1.0)]
    assert out.decomposition is not None and out.decomposition.params_key == "hull"


@pytest.mark.parametrize(("form", "status", "kind"), [
    ({"grasp": "{not json"}, 422, "grasp-invalid"),
    ({"grasp": {"pose": [[1, 0], [0, 1]], "width": 0.06}}, 422, "grasp-invalid"),
    ({"grasp": {"pose": side_pose(), "width": -0.01}}, 422, "grasp-invalid"),
    ({"grasp": {"contacts": []}}, 422, "grasp-invalid"),
    ({"gripper": "no_such_gripper"}, 422, "gripper-invalid"),
    ({"gripper": "three_finger"}, 422, "gripper-invalid"),
    ({"grasp": {"pose": side_pose(), "width": 0.06, "model": "robotiq_2f85"}}, 422,
     "grasp-invalid"),
    ({"trials": 0}, 422, "validation-error"),
    ({"trials": 65}, 422, "validation-error"),
    ({"density": -1}, 422, "validation-error"),
    ({"mesh": None}, 422, "validation-error"),
    ({"demo_id": 1}, 422, "validation-error"),  # an upload and a demo
    ({"mesh": b"solid nothing\nendsolid\n"}, 422, None),
    ({"grasp": {"pose": side_pose(), "width": 0.5}}, 422, "input-invalid"),  # beyond the stroke
    ({"grasp": {"contacts": [{"position": [1.0, 1.0, 1.0]}, {"position": [1.0, 0.0, 1.0]}]}},
     422, "contact-off-surface"),
])
def test_bad_requests_are_problems(sim, form, status, kind):
    r = post(sim, **form)
    if kind is None:
        assert r.status_code == status and r.headers["content-type"].startswith(
            "application/problem+json"), r.text
    else:
        assert_problem(r, status, kind)


def test_filmstrip_endpoint_or_the_reason(sim):
    body = post(sim, trials=1, filmstrip=True).json()
    r = sim.get(f"/simulations/{body['id']}/filmstrip.png")
    if body["result"]["filmstrip"]:
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert r.content[:8] == b"\x89PNG\r\n\x1a\n"
        assert body["filmstrip"] == f"/simulations/{body['id']}/filmstrip.png"
    else:
        assert body["result"]["filmstrip_status"].startswith("rendering unavailable")
        assert_problem(r, 404, "not-found")
    no = post(sim, trials=1).json()
    assert_problem(sim.get(f"/simulations/{no['id']}/filmstrip.png"), 404, "not-found")
    assert no["filmstrip"] is None


def test_openapi_declares_statuses_and_content_types(sim):
    spec = sim.get("/openapi.json").json()
    post_ = spec["paths"]["/simulate"]["post"]["responses"]
    assert {"200", "202", "404", "413", "415", "422", "503", "504"} <= set(post_)
    assert "application/problem+json" in post_["422"]["content"]
    png = spec["paths"]["/simulations/{simulation_id}/filmstrip.png"]["get"]["responses"]
    assert "image/png" in png["200"]["content"] and "404" in png
    assert "404" in spec["paths"]["/simulations/{simulation_id}"]["get"]["responses"]
