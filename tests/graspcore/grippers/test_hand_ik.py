"""Three-finger hand IK: reachable and unreachable contacts, assignment, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspcore.grasp import Grasp
from graspcore.grippers import BARRETT_BH8_282, get_gripper
from graspcore.grippers.collision import MeshCollider
from graspcore.grippers.hand_ik import TIP_CLEARANCE, _assignments, close_hand
from graspcore.grippers.solve import solve
from graspcore.mesh import Mesh

HAND = BARRETT_BH8_282


def _sphere(radius: float) -> Mesh:
    return Mesh(trimesh.creation.icosphere(subdivisions=3, radius=radius))


def _equator(radius: float) -> Grasp:
    a = 2 * np.pi * np.arange(3) / 3
    n = np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)
    return Grasp(radius * n, n)


def test_reachable_equator_grasp_on_a_ball() -> None:
    mesh = _sphere(0.04)
    g = _equator(0.04)
    r = solve(HAND, mesh, g, approach_hint=np.array([0, 0, -1.0]))
    assert r.valid, r.detail
    assert r.kind == "three_finger" and r.joints is not None and r.width is None
    # fingertips on the contacts (within the IK tolerance)
    tips = HAND.fingertips(r.joints, r.pose)
    d = np.linalg.norm(tips[:, None, :] - g.positions[None], axis=2)
    assert d.min(axis=1).max() <= 0.005
    assert r.residual <= 0.005
    # joints within the limits, pose a rigid transform, approach from above as hinted
    assert (r.joints >= HAND.lower - 1e-12).all() and (r.joints <= HAND.upper + 1e-12).all()
    rot = r.pose[:3, :3]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
    assert r.approach @ np.array([0, 0, -1.0]) > 0.7
    # the palm stays off the ball, and no link box passes through it
    col = MeshCollider(mesh)
    assert not any(col.collides(b, -1e-3)
                   for b in HAND.boxes(r.joints, r.pose, tip_clearance=TIP_CLEARANCE))
    # derived contacts are the surface points under the fingertips, force closure (soft)
    assert len(r.contacts) == 3 and r.epsilon > 0.01 and r.contact_model == "soft"


def test_thumb_opposes_the_fingers() -> None:
    # contact 2 faces -x, contacts 0 and 1 face +x: contact 2 is the thumb
    n = np.array([[1.0, 0.2, 0], [1.0, -0.2, 0], [-1.0, 0, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert _assignments(n * 0.03, n)[0][0] == 2


def test_unreachable_contacts_report_the_residual() -> None:
    # contacts 40 cm apart: beyond the hand's span (about 2 x 17 cm)
    mesh = Mesh(trimesh.creation.box(extents=[0.4, 0.1, 0.1]))
    p = np.array([[0.2, 0.02, 0.0], [0.2, -0.02, 0.0], [-0.2, 0.0, 0.0]])
    n = np.array([[1.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0]])
    r = solve(HAND, mesh, Grasp(p, n))
    assert not r.valid and r.failure == "ik_residual"
    assert r.residual > 0.05
    assert "mm from the contacts" in r.detail


def test_deterministic_and_seeded() -> None:
    mesh = _sphere(0.04)
    g = _equator(0.04)
    a, b = solve(HAND, mesh, g), solve(HAND, mesh, g)
    np.testing.assert_array_equal(a.joints, b.joints)
    np.testing.assert_array_equal(a.pose, b.pose)


def test_registry_hand_and_too_few_contacts() -> None:
    hand = get_gripper("three_finger")
    mesh = _sphere(0.04)
    r = solve(hand, mesh, Grasp(np.array([[0.04, 0, 0]]), np.array([[1.0, 0, 0]])))
    assert r.failure == "too_few_contacts"
    with pytest.raises(Exception):  # noqa: B017 - GraspSpecError for a zero hint
        solve(hand, mesh, _equator(0.04), approach_hint=np.zeros(3))


def test_close_hand_reaches_the_surface_from_a_solved_pose() -> None:
    mesh = _sphere(0.04)
    r = solve(HAND, mesh, _equator(0.04))
    closed = close_hand(HAND, mesh, r.pose, r.joints)
    assert closed.valid, closed.detail
    assert closed.residual <= 0.004  # every fingertip within the touch distance (+ a step)
    # moved 30 cm away, the fingers close on nothing
    far = r.pose.copy()
    far[:3, 3] += [0.3, 0.0, 0.0]
    assert close_hand(HAND, mesh, far, r.joints).failure == "ik_residual"
