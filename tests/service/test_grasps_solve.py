"""POST /grasps/solve: a contact grasp turned into a gripper configuration, built-in or MJCF."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspcore.grippers.mjcf import MAX_MJCF_BYTES
from tests.service.conftest import assert_problem

TWO_SLIDES = (Path(__file__).parents[2] / "examples" / "two_slides_gripper.xml").read_bytes()


def _box_ply(extents=(0.05, 0.05, 0.1)) -> bytes:
    tm = trimesh.creation.box(extents=extents)
    tm.apply_translation([0, 0, extents[2] / 2])
    return tm.export(file_type="ply")


PINCH = {"label": "side", "contacts": [{"position": [0.025, 0.0, 0.08], "normal": [1, 0, 0]},
                                       {"position": [-0.025, 0.0, 0.08], "normal": [-1, 0, 0]}]}


def _post(client, grasp=PINCH, mesh=None, mjcf=None, **data):
    files = {"mesh": ("box.ply", mesh if mesh is not None else _box_ply())}
    if mjcf is not None:
        files["gripper_mjcf"] = ("g.xml", mjcf)
    return client.post("/grasps/solve", files=files, data={"grasp": json.dumps(grasp), **data})


def test_a_built_in_gripper_gets_a_pose_across_the_pinch(client):
    r = _post(client, gripper="robotiq_2f85", approach="[0, 0, -1]")
    assert r.status_code == 200, r.text
    out = r.json()
    g = out["gripper"]
    assert g["valid"] and g["failure"] is None and g["model"] == "robotiq_2f85"
    assert g["width"] == pytest.approx(0.05, abs=1e-3)
    pose = np.array(g["pose"])
    # x closes across the box (+-x), z is the hint (top-down), origin between the contacts
    assert abs(pose[0, 0]) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(pose[:3, 2], [0, 0, -1], atol=1e-6)
    assert pose[0, 3] == pytest.approx(0.0, abs=1e-3)
    assert g["upload"]["pose"] == g["pose"]  # the mesh is taken as uploaded
    assert out["model"] is None and out["seconds"] > 0


def test_a_grasp_no_configuration_realises_is_a_result_saying_why(client):
    wide = {"contacts": [{"position": [0.06, 0.0, 0.05], "normal": [1, 0, 0]},
                         {"position": [-0.06, 0.0, 0.05], "normal": [-1, 0, 0]}]}
    r = _post(client, grasp=wide, mesh=_box_ply((0.12, 0.05, 0.1)), gripper="franka_hand")
    assert r.status_code == 200, r.text
    g = r.json()["gripper"]
    assert not g["valid"] and g["failure"] == "width_out_of_stroke"


def test_the_users_mjcf_gripper(client):
    r = _post(client, mjcf=TWO_SLIDES, approach="[0, 0, -1]")
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["model"]["name"] == "mjcf:two_slides"
    assert out["model"]["stroke"] == pytest.approx([0.0, 0.08])
    assert out["model"]["joint"] == "left_slide" and out["model"]["notes"] == []
    assert out["gripper"]["valid"] and out["gripper"]["model"] == "mjcf:two_slides"


@pytest.mark.parametrize(("mjcf", "needle"), [
    (b"<mujoco><worldbody><bogus/></worldbody></mujoco>", "MuJoCo rejects it"),
    (b"not xml at all", "not XML"),
    (TWO_SLIDES.replace(b"<worldbody>", b'<worldbody><include file="/etc/passwd"/>'),
     "<include>"),
    (TWO_SLIDES.replace(b'name="pad_right"', b'name="pad_r"'), "pad_right"),
    (TWO_SLIDES + b" " * MAX_MJCF_BYTES, "larger than"),
])
def test_a_bad_mjcf_file_is_a_422_problem(client, mjcf, needle):
    body = assert_problem(_post(client, mjcf=mjcf), 422, "gripper-invalid")
    assert needle in body["detail"]


def test_bad_requests_are_problems(client):
    assert_problem(_post(client), 422, "validation-error")  # no gripper
    assert_problem(_post(client, gripper="robotiq_2f85", mjcf=TWO_SLIDES), 422,
                   "validation-error")
    assert_problem(_post(client, gripper="robotiq_3f"), 422, "validation-error")
    for bad in ("[0, 0]", "up", "[0, 0, 0]", "[true, 0, 1]", "[1e999, 0, 0]"):
        assert_problem(_post(client, gripper="robotiq_2f85", approach=bad), 422,
                       "validation-error")
    off = {"contacts": [{"position": [0.2, 0.0, 0.08]}, {"position": [-0.025, 0.0, 0.08]}]}
    assert_problem(_post(client, grasp=off, gripper="robotiq_2f85"), 422, "contact-off-surface")
    assert_problem(_post(client, grasp=[PINCH, PINCH], gripper="robotiq_2f85"), 422,
                   "grasp-invalid")
    assert_problem(_post(client, mesh=b"ply\ngarbage", gripper="robotiq_2f85"), 422,
                   "mesh-unparsable")


def test_openapi_declares_the_route(client):
    op = client.get("/openapi.json").json()["paths"]["/grasps/solve"]["post"]
    assert op["operationId"] == "solve_grasp"
    assert {"200", "413", "415", "422"} <= set(op["responses"])
    body = op["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert body["$ref"].endswith("Body_solve_grasp")
