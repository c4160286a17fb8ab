"""Gripper-grasp demos (graspcore.grippers.demo) and the export formats (.export)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspcore.errors import GraspSpecError
from graspcore.grippers import FRANKA_HAND, ROBOTIQ_2F85
from graspcore.grippers.demo import grasp_from_gripper, parse_gripper_spec
from graspcore.grippers.export import grasp_document, graspnet_row, stacked_poses
from graspcore.grippers.solve import solve
from graspcore.mesh import Mesh
from graspcore.mesh_io import mesh_from_arrays
from graspcore.pipeline import gripper_json


@pytest.fixture(scope="module")
def box() -> Mesh:
    tm = trimesh.creation.box((0.04, 0.03, 0.1)).subdivide().subdivide()
    return mesh_from_arrays(tm.vertices, tm.faces)


def top_pose(z: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 2] = [1, 0, 0], [0, 0, -1]
    pose[:3, 1] = np.cross(pose[:3, 2], pose[:3, 0])
    pose[:3, 3] = [0, 0, z]
    return pose


def test_a_gripper_grasp_closes_onto_both_faces(box: Mesh) -> None:
    spec = parse_gripper_spec({"model": "robotiq_2f85", "pose": top_pose(0.035).tolist(),
                               "width": 0.06})
    g, closed = grasp_from_gripper(box, spec, "top")
    assert closed.valid and closed.width == pytest.approx(0.04, abs=1e-6)
    assert g.label == "top" and np.array_equal(g.approach, [0, 0, -1])
    assert set(np.round(g.positions[:, 0], 6)) == {-0.02, 0.02}
    # round trip: the derived contacts solve back to a grasp of the same two faces
    back = solve(ROBOTIQ_2F85, box, g, approach_hint=g.approach)
    assert back.valid and back.approach[2] < -0.9
    assert set(np.round(back.contacts[:, 0], 4)) == {-0.02, 0.02}


def test_a_pose_inside_the_object_is_refused(box: Mesh) -> None:
    spec = parse_gripper_spec({"model": "robotiq_2f85", "pose": top_pose(0.0).tolist()})
    with pytest.raises(GraspSpecError, match="cannot be executed") as err:
        grasp_from_gripper(box, spec)
    assert err.value.reason == "gripper_grasp_invalid"


@pytest.mark.parametrize("obj, match", [
    ({"model": "x", "pose": np.eye(4).tolist()}, "model"),
    ({"model": "franka_hand", "pose": np.eye(3).tolist()}, "pose"),
    ({"model": "franka_hand", "pose": np.eye(4).tolist(), "width": 0.2}, "stroke"),
    ({"model": "franka_hand", "pose": np.eye(4).tolist(), "joints": [0] * 7}, "parallel jaw"),
    ({"model": "three_finger", "pose": np.eye(4).tolist(), "joints": [0] * 6}, "7 numbers"),
    ({"model": "three_finger", "pose": np.diag([1, 1, -1, 1]).tolist(), "joints": [0] * 7},
     "right-handed"),
])
def test_bad_specs_name_the_field(obj, match) -> None:
    with pytest.raises(GraspSpecError, match=match):
        parse_gripper_spec(obj, where="g")


def test_graspnet_row_reorders_our_frame(box: Mesh) -> None:
    pose = top_pose(0.035)
    pose[:3, 3] = [0.1, 0.2, 0.3]
    row = graspnet_row(pose, 0.04, 0.5, FRANKA_HAND)
    rot = np.array(row["rotation"])
    np.testing.assert_array_equal(rot[:, 0], pose[:3, 2])  # graspnet x: our approach
    np.testing.assert_array_equal(rot[:, 1], pose[:3, 0])  # graspnet y: our closing axis
    assert np.linalg.det(rot) == pytest.approx(1.0)
    assert row["depth"] == FRANKA_HAND.pad_height / 2 and row["height"] == FRANKA_HAND.pad_width
    assert row["array"][:4] == [0.5, 0.04, FRANKA_HAND.pad_width, FRANKA_HAND.pad_height / 2]
    assert row["array"][4:13] == rot.ravel().tolist() and row["array"][13:] == [0.1, 0.2, 0.3]


def test_exports_use_the_upload_frame(box: Mesh) -> None:
    spec = parse_gripper_spec({"model": "robotiq_2f85", "pose": top_pose(0.035).tolist()})
    _, closed = grasp_from_gripper(box, spec)
    upright = np.eye(4)
    upright[:3, 3] = [0, 0, 0.05]  # the pipeline lifted the upload by 5 cm
    doc = grasp_document({"gripper": gripper_json(closed, upright),
                          "upright_transform": upright.tolist()})
    assert doc is not None and doc["frame"] == "upload"
    np.testing.assert_allclose(np.array(doc["pose"])[:3, 3], closed.pose[:3, 3] - [0, 0, 0.05])
    np.testing.assert_allclose(doc["object_frame"]["pose"], closed.pose)
    poses = stacked_poses(doc["pose"], doc["pre_grasp"])
    assert poses.shape == (2, 4, 4)
    assert doc["graspnet"]["translation"] == doc["pose"][0][3:] + doc["pose"][1][3:] \
        + doc["pose"][2][3:]
    assert grasp_document({"gripper": None}) is None
    with pytest.raises(GraspSpecError):
        stacked_poses(np.full((4, 4), np.nan), np.eye(4))
