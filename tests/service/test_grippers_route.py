"""GET /grippers and the collision boxes of POST /grasps/solve: the authoring page's gripper
mode (the solve itself is tested in test_grasps_solve.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspcore.grippers import GRIPPERS, ParallelJawGripper
from tests.service.conftest import post_demo, sphere_ply

R = 0.03
SPHERE = sphere_ply(R, 3)
PINCH = {"label": "pinch", "contacts": [{"position": [R, 0, 0]}, {"position": [-R, 0, 0]}]}


def _solve(client, grasp=PINCH, mesh=SPHERE, **data):
    return client.post("/grasps/solve", files={"mesh": ("s.ply", mesh)},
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
    r = _solve(client, gripper="robotiq_2f85", approach="[0, 0, -1]")
    assert r.status_code == 200, r.text
    answer = r.json()
    g = {**answer["gripper"], "boxes": answer["boxes"]}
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
    g = _solve(client, gripper="franka_hand").json()["gripper"]
    assert g["valid"], g
    spec = {"model": g["model"], "pose": g["pose"], "width": g["width"]}
    r = post_demo(client, mesh=SPHERE, filename="s.ply", name="s", category="ball",
                  grasps=[{"label": "pinch", "gripper": spec}])
    assert r.status_code == 201, r.text
    (stored,) = r.json()["grasps"]
    assert stored["gripper"]["model"] == "franka_hand"
    np.testing.assert_allclose([c["position"] for c in stored["contacts"]], g["contacts"],
                               atol=1e-6)


def test_configurations_that_are_not_valid_draw_what_they_have(client):
    """Beyond the stroke there is no opening to draw the fingers at: no boxes. The hand that
    cannot reach the contacts has joints: its boxes show where it got to."""
    wide = sphere_ply(0.05, 3)  # 100 mm across: beyond the 2F-85's 85 mm stroke
    pinch = {"contacts": [{"position": [0.05, 0, 0]}, {"position": [-0.05, 0, 0]}]}
    answer = _solve(client, grasp=pinch, mesh=wide, gripper="robotiq_2f85").json()
    g = answer["gripper"]
    assert not g["valid"] and g["failure"] == "width_out_of_stroke" and g["width"] is None, g
    assert answer["boxes"] == []
    answer = _solve(client, gripper="three_finger").json()
    g = answer["gripper"]
    assert not g["valid"] and g["failure"] == "ik_residual", g
    closed = [b for b in answer["boxes"] if b["state"] == "closed"]
    assert [b["name"] for b in closed][0] == "palm" and len(closed) == 7  # palm + 3 x 2 links


def test_openapi_declares_the_routes(client):
    spec = client.get("/openapi.json").json()
    models = spec["paths"]["/grippers"]["get"]["responses"]["200"]["content"]
    assert models["application/json"]["schema"]["$ref"].endswith("/GrippersPublic")
    solve = spec["components"]["schemas"]["GripperSolvePublic"]["properties"]["boxes"]
    assert solve["items"]["$ref"].endswith("/GripperBoxPublic")
    box = spec["components"]["schemas"]["GripperBoxPublic"]["properties"]["corners"]
    assert box["minItems"] == 8 and box["maxItems"] == 8
    assert "/grippers/solve" not in spec["paths"]  # one solve route: POST /grasps/solve
