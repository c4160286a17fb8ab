"""Gripper models: the grasp-frame convention (DESIGN.md section 3), limits and kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from graspcore.errors import GraspSpecError
from graspcore.grippers import (
    BARRETT_BH8_282,
    FRANKA_HAND,
    GRIPPERS,
    ROBOTIQ_2F85,
    ParallelJawGripper,
    frame_from_axes,
    get_gripper,
)
from graspcore.grippers.frames import check_pose, translate_along_approach


def test_registry_names() -> None:
    assert set(GRIPPERS) == {"robotiq_2f85", "franka_hand", "parallel_jaw", "three_finger"}
    assert get_gripper("robotiq_2f85") is ROBOTIQ_2F85
    with pytest.raises(GraspSpecError) as err:
        get_gripper("nope")
    assert err.value.reason == "unknown_gripper"


def test_published_limits() -> None:
    assert (ROBOTIQ_2F85.stroke_min, ROBOTIQ_2F85.stroke_max) == (0.0, 0.085)
    assert (ROBOTIQ_2F85.min_force, ROBOTIQ_2F85.max_force) == (20.0, 235.0)
    assert FRANKA_HAND.stroke_max == 0.080 and FRANKA_HAND.max_force == 70.0


@pytest.mark.parametrize("gripper", [ROBOTIQ_2F85, FRANKA_HAND, GRIPPERS["parallel_jaw"]])
@pytest.mark.parametrize("width", [0.0, 0.03, 0.08])
def test_pads_at_half_width_on_x(gripper: ParallelJawGripper, width: float) -> None:
    pads = gripper.pad_centers(width)
    np.testing.assert_allclose(pads, [[-width / 2, 0, 0], [width / 2, 0, 0]])
    palm, left, right = gripper.boxes(width)
    # the fingers' inner faces are the pad surfaces, at x = -w/2 and +w/2
    assert left.center[0] + left.half_extents[0] == pytest.approx(-width / 2)
    assert right.center[0] - right.half_extents[0] == pytest.approx(width / 2)
    # the pads span z = 0; the fingertips are at +pad_height / 2 (towards the object)
    for f in (left, right):
        assert f.center[2] + f.half_extents[2] == pytest.approx(gripper.pad_height / 2)
        assert f.center[2] - f.half_extents[2] == pytest.approx(gripper.palm_face)
    # the palm lies behind (-z) the fingers, its face at the fingers' root
    assert palm.center[2] + palm.half_extents[2] == pytest.approx(gripper.palm_face)
    assert gripper.palm_face < 0


def test_boxes_follow_the_pose() -> None:
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = q, [0.1, -0.2, 0.3]
    local = ROBOTIQ_2F85.boxes(0.04)
    world = ROBOTIQ_2F85.boxes(0.04, pose)
    for a, b in zip(local, world, strict=True):
        np.testing.assert_allclose(b.center, q @ a.center + pose[:3, 3])
        np.testing.assert_allclose(b.corners(), a.corners() @ q.T + pose[:3, 3], atol=1e-12)
        mesh = b.to_trimesh()
        np.testing.assert_allclose(mesh.bounds, [b.corners().min(0), b.corners().max(0)],
                                   atol=1e-12)


def test_frame_from_axes_is_right_handed() -> None:
    pose = frame_from_axes([0, 1, 0], [0, 0.2, -1.0], [1, 2, 3])
    check_pose(pose)
    x, y, z = pose[:3, 0], pose[:3, 1], pose[:3, 2]
    np.testing.assert_allclose(x, [0, 1, 0])
    np.testing.assert_allclose(z, [0, 0, -1])  # approach made orthogonal to x
    np.testing.assert_allclose(y, np.cross(z, x))
    pre = translate_along_approach(pose, -0.05)
    np.testing.assert_allclose(pre[:3, 3], [1, 2, 3.05])  # backed off along -z (upwards here)
    with pytest.raises(GraspSpecError):
        frame_from_axes([1, 0, 0], [2, 0, 0], [0, 0, 0])


def test_invalid_models_are_rejected() -> None:
    with pytest.raises(GraspSpecError):
        ParallelJawGripper("x", 0.05, 0.01, 0.05, 0.01, 0.02, 0.02, (0.1, 0.1, 0.1), 10.0)
    with pytest.raises(GraspSpecError) as err:
        ROBOTIQ_2F85.check_width(0.09)
    assert err.value.reason == "width_out_of_stroke"


def test_hand_forward_kinematics_analytic() -> None:
    hand = BARRETT_BH8_282
    a1, a2, a3 = hand.knuckle_offset, hand.proximal_length, hand.distal_length
    bend = hand.distal_bend
    # all joints zero: flat, open fingers; the distal links bent up by phi3
    tips = hand.fingertips(np.zeros(7))
    half = hand.link_thickness / 2  # the contact is on the pad surface, off the link axis
    reach = a1 + a2 + a3 * np.cos(bend) - half * np.sin(bend)
    height = a3 * np.sin(bend) + half * np.cos(bend)
    np.testing.assert_allclose(tips[0], [reach, -hand.spread_offset, height])
    np.testing.assert_allclose(tips[1], [reach, hand.spread_offset, height])
    np.testing.assert_allclose(tips[2], [-reach, 0.0, height], atol=1e-15)
    # spread 90 degrees: fingers 1 and 2 point along -y and +y, opposing each other
    q = np.zeros(7)
    q[0] = np.pi / 2
    tips = hand.fingertips(q)
    np.testing.assert_allclose(tips[0, :2], [0.0, -(hand.spread_offset + reach)], atol=1e-15)
    np.testing.assert_allclose(tips[1, :2], [0.0, hand.spread_offset + reach], atol=1e-15)
    # the pad normal is perpendicular to the distal link and faces inwards/up when open
    k = hand.forward(q)
    np.testing.assert_allclose(np.einsum("fi,fi->f", k["pad_normal"], k["distal_dir"]), 0,
                               atol=1e-15)
    assert (k["pad_normal"][:, 2] > 0).all()


def test_hand_forward_is_vectorised() -> None:
    hand = BARRETT_BH8_282
    rng = np.random.default_rng(1)
    q = rng.uniform(hand.lower, hand.upper, size=(4, 5, 7))
    tips = hand.fingertips(q)
    assert tips.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(tips[2, 3], hand.fingertips(q[2, 3]))
    # fingertips stay within the finger's reach of its proximal joint
    base = hand.forward(q)["base"]
    d = np.linalg.norm(tips - base, axis=-1)
    assert (d <= hand.proximal_length + hand.distal_length + hand.link_thickness / 2).all()
    names = [b.name for b in hand.boxes(q[0, 0])]
    assert names[0] == "palm" and len(names) == 7
