"""Demo grasps given as gripper grasps (issue #15 item 4): POST /demos, storage, adaptation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspcore.mesh_io import export_mesh, mesh_from_arrays
from tests.service.conftest import assert_problem, post_demo


def box_ply(x: float, y: float, z: float) -> bytes:
    tm = trimesh.creation.box((x, y, z)).subdivide().subdivide()
    tm.apply_translation([0, 0, z / 2])  # standing on z = 0
    return export_mesh(mesh_from_arrays(tm.vertices, tm.faces), "ply")


def top_pose(height: float) -> list[list[float]]:
    """Closing along x, approaching straight down (-z), pads 15 mm below the top."""
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 2] = [1, 0, 0], [0, 0, -1]
    pose[:3, 1] = np.cross(pose[:3, 2], pose[:3, 0])
    pose[:3, 3] = [0, 0, height - 0.015]
    return pose.tolist()


TOP = {"label": "top", "gripper": {"model": "robotiq_2f85", "pose": top_pose(0.1),
                                   "width": 0.05}}


def test_a_gripper_grasp_demo_stores_its_gripper_and_derived_contacts(client) -> None:
    r = post_demo(client, mesh=box_ply(0.04, 0.04, 0.1), filename="box.ply", grasps=[TOP],
                  name="box-a", category="box")
    assert r.status_code == 201, r.text
    g = r.json()["grasps"][0]
    assert g["label"] == "top" and g["gripper"]["model"] == "robotiq_2f85"
    assert g["gripper"]["approach"] == [0.0, 0.0, -1.0]
    assert g["gripper"]["closed_width"] == pytest.approx(0.04, abs=1e-3)
    xs = np.array([c["position"] for c in g["contacts"]])
    assert len(xs) >= 2 and np.allclose(np.abs(xs[:, 0]), 0.02, atol=1e-6)  # on both faces
    assert g["force_closure"] in (True, False)  # contact quality still computed
    assert client.get(f"/demos/{r.json()['id']}").json()["grasps"][0]["gripper"] == g["gripper"]
    # adapting with the gripper re-solves it on the new box, from the demo's approach (above)
    out = client.post("/adapt", files={"mesh": ("new.ply", box_ply(0.05, 0.045, 0.11))},
                      data={"demo_id": str(r.json()["id"]), "gripper": "robotiq_2f85"}).json()
    grip = out["result"]["gripper"]
    assert grip is not None and grip["valid"], out["result"]["attempts"]
    assert grip["approach"][2] < -0.9
    assert min(abs(grip["width"] - w) for w in (0.05, 0.045)) < 2e-3  # across the box


@pytest.mark.parametrize("gripper, message", [
    ({"model": "vacuum", "pose": top_pose(0.1)}, "model"),
    ({"model": "robotiq_2f85", "pose": [[1, 0, 0]]}, "pose"),
    ({"model": "robotiq_2f85", "pose": top_pose(0.1), "width": 0.5}, "stroke"),
    ({"model": "three_finger", "pose": top_pose(0.1)}, "joints"),
    ({"model": "robotiq_2f85", "pose": (np.eye(4) * 2).tolist()}, "orthonormal"),
])
def test_bad_gripper_grasps_are_422(client, gripper, message) -> None:
    r = post_demo(client, mesh=box_ply(0.04, 0.04, 0.1), filename="box.ply",
                  grasps=[{"gripper": gripper}], name="box-b", category="box")
    # an unknown model is the gripper vocabulary's problem; a bad pose, width or joints the grasp's
    body = assert_problem(r, 422, "gripper-invalid" if message == "model" else "grasp-invalid")
    assert message in body["detail"] and "grasps[0].gripper" in body["detail"]


def test_a_gripper_that_cannot_close_there_is_422(client) -> None:
    inside = {"gripper": {"model": "robotiq_2f85", "pose": top_pose(0.06)}}  # palm in the box
    r = post_demo(client, mesh=box_ply(0.04, 0.04, 0.1), filename="box.ply", grasps=[inside],
                  name="box-c", category="box")
    body = assert_problem(r, 422, "grasp-invalid")
    assert "cannot be executed" in body["detail"]
    both = {**TOP, "contacts": [{"position": [0.02, 0, 0.05]}, {"position": [-0.02, 0, 0.05]}]}
    r = post_demo(client, mesh=box_ply(0.04, 0.04, 0.1), filename="box.ply", grasps=[both],
                  name="box-d", category="box")
    assert "not both" in assert_problem(r, 422, "grasp-invalid")["detail"]


def test_add_a_gripper_grasp_to_a_stored_demo(client) -> None:
    r = post_demo(client, mesh=box_ply(0.04, 0.04, 0.1), filename="box.ply",
                  grasps=[{"label": "side", "contacts": [{"position": [0.02, 0, 0.05]},
                                                         {"position": [-0.02, 0, 0.05]}]}],
                  name="box-e", category="box")
    assert r.status_code == 201, r.text
    added = client.post(f"/demos/{r.json()['id']}/grasps", json=TOP)
    assert added.status_code == 201, added.text
    assert added.json()["gripper"]["model"] == "robotiq_2f85"
    assert_problem(client.post(f"/demos/{r.json()['id']}/grasps", json={"label": "x"}), 422,
                   "validation-error")
