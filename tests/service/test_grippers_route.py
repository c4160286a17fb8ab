"""GET /grippers and POST /grippers/solve: the authoring page's gripper mode."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspcore.grippers import GRIPPERS, ParallelJawGripper
from tests.service.conftest import assert_problem, post_demo, sphere_ply

R = 0.03
SPHERE = sphere_ply(R, 3)
PINCH = {"label": "pinch", "contacts": [{"position": [R, 0, 0]}, {"position": [-R, 0, 0]}]}


def _solve(client, grasp=PINCH, mesh=SPHERE, **data):
    return client.post("/grippers/solve", files={"mesh": ("s.ply", mesh)},
                       data={"grasp": json.dumps(grasp), **data})


def test_the_models_are_the_registry(client):
    r = client.get("/grippers")
    assert r.status_code == 200, r.text
    models = {m["name"]: m for m in r.json()["data"]}
    assert set(models) == set(GRIPPERS)
    for name, g in GRIPPERS.items():
        if isinstance(g, ParallelJawGripper):
            assert models[name]["stroke"] == [g.stroke_min, g.stroke_max]
            assert models[name]["pad_contacts"] == 2
        else:
            assert models[name]["stroke"] is None and models[name]["kind"] == "three_finger"


def _inside(corners: np.ndarray, points: np.ndarray, margin: float) -> np.ndarray:
    """Which points lie inside the box given by its 8 corners (grid order, x slowest)."""
    c = corners[0]
    axes = np.stack([corners[4] - c, corners[2] - c, corners[1] - c])  # x, y, z edges
    local = (points - c) @ axes.T / (axes**2).sum(axis=1)
    pad = margin / np.linalg.norm(axes, axis=1)
    return np.all((local > pad) & (local < 1 - pad), axis=1)


def test_a_pinch_on_a_ball_is_solved_from_the_asked_approach(client):
    r = _solve(client, gripper="robotiq_2f85", approach=["0", "0", "-1"])
    assert r.status_code == 200, r.text
    g = r.json()
    assert g["valid"] and g["failure"] is None and g["kind"] == "parallel_jaw"
    pose = np.array(g["pose"])
    assert np.allclose(pose[3], [0, 0, 0, 1]) and np.allclose(pose[:3, :3].T @ pose[:3, :3],
                                                               np.eye(3), atol=1e-9)
    assert abs(pose[0, 0]) > 0.995  # closing along the picked pair (within 6 degrees)
    assert g["approach"] == pytest.approx([0, 0, -1], abs=0.01)  # the asked approach
    assert np.allclose(pose[:3, 2], g["approach"])
    assert g["width"] == pytest.approx(2 * R, abs=2e-3)
    touched = np.array(g["contacts"])
    assert len(touched) >= 2 and g["residual"] < 2e-3
    assert np.abs(np.abs(touched[:, 0]) - R).max() < 2e-3
    # the boxes: palm and two fingers, closed at the pose and opened at the pre-grasp; none of
    # the closed ones cuts into the ball (the collision check the page shows)
    states = [b["state"] for b in g["boxes"]]
    assert states.count("closed") == 3 and states.count("pre_grasp") == 3
    ball = np.array(client.post("/surface", files={"mesh": ("s.ply", SPHERE)}).json()["vertices"])
    for b in g["boxes"]:
        corners = np.array(b["corners"])
        assert corners.shape == (8, 3)
        assert not _inside(corners, ball, 1e-3).any(), b["name"]
    pre = np.array(g["pre_grasp"])
    assert np.allclose(pre[:3, :3], pose[:3, :3]) and pre[2, 3] > pose[2, 3]  # backed off up


def test_the_page_saves_the_solved_pose_as_a_gripper_grasp(client):
    g = _solve(client, gripper="franka_hand").json()
    assert g["valid"], g
    spec = {"model": g["model"], "pose": g["pose"], "width": g["width"]}
    r = post_demo(client, mesh=SPHERE, filename="s.ply", name="s", category="ball",
                  grasps=[{"label": "pinch", "gripper": spec}])
    assert r.status_code == 201, r.text
    (stored,) = r.json()["grasps"]
    assert stored["gripper"]["model"] == "franka_hand"
    np.testing.assert_allclose([c["position"] for c in stored["contacts"]], g["contacts"],
                               atol=1e-6)


def test_a_configuration_that_is_not_valid_is_an_answer(client):
    wide = sphere_ply(0.05, 3)  # 100 mm across: beyond the 2F-85's 85 mm stroke
    pinch = {"contacts": [{"position": [0.05, 0, 0]}, {"position": [-0.05, 0, 0]}]}
    r = _solve(client, grasp=pinch, mesh=wide, gripper="robotiq_2f85")
    assert r.status_code == 200, r.text
    g = r.json()
    assert not g["valid"] and g["failure"] == "width_out_of_stroke", g
    assert "85" in g["detail"]
    ok = _solve(client, grasp=pinch, mesh=wide, gripper="parallel_jaw").json()
    assert ok["valid"] != g["valid"] or ok["failure"] != g["failure"]  # the model matters


@pytest.mark.parametrize(("data", "kind"), [
    ({"gripper": "robotiq_2f85", "approach": ["0", "1"]}, "validation-error"),
    ({"gripper": "robotiq_2f85", "approach": ["0", "0", "0"]}, "validation-error"),
    ({"gripper": "robotiq_2f85", "approach": ["0", "nan", "1"]}, "validation-error"),
    ({"gripper": "suction_cup"}, "validation-error"),
    ({}, "validation-error"),
])
def test_bad_fields_are_problems(client, data, kind):
    assert_problem(_solve(client, **data), 422, kind)


def test_bad_grasps_are_problems(client):
    off = {"contacts": [{"position": [R, 0, 0]}, {"position": [0, 0, 0]}]}
    assert_problem(_solve(client, grasp=off, gripper="parallel_jaw"), 422, "contact-off-surface")
    given = {"gripper": {"model": "parallel_jaw", "pose": np.eye(4).tolist(), "width": 0.05}}
    assert_problem(_solve(client, grasp=given, gripper="parallel_jaw"), 422, "grasp-invalid")
    assert_problem(_solve(client, grasp={"contacts": []}, gripper="parallel_jaw"), 422,
                   "grasp-invalid")


def test_openapi_declares_the_routes(client):
    spec = client.get("/openapi.json").json()
    post = spec["paths"]["/grippers/solve"]["post"]
    assert post["operationId"] == "solve_gripper"
    ok = post["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok["$ref"].endswith("/GripperSolvePublic")
    for code in ("413", "415", "422", "503", "504"):
        assert "application/problem+json" in post["responses"][code]["content"], code
    form = post["requestBody"]["content"]["multipart/form-data"]["schema"]
    body = spec["components"]["schemas"][form["$ref"].rsplit("/", 1)[1]]
    approach = body["properties"]["approach"]
    arr = next(a for a in approach.get("anyOf", [approach]) if a.get("type") == "array")
    assert arr["minItems"] == 3 and arr["maxItems"] == 3
    assert set(body["required"]) == {"mesh", "grasp", "gripper"}
    models = spec["paths"]["/grippers"]["get"]["responses"]["200"]["content"]
    assert models["application/json"]["schema"]["$ref"].endswith("/GrippersPublic")
