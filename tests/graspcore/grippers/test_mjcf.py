"""A user's own parallel-jaw gripper from MJCF: the reduction, the checks, a solve with it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspcore.errors import GraspSpecError
from graspcore.grasp import Grasp
from graspcore.grippers.mjcf import MAX_MJCF_BYTES, load_mjcf_gripper
from graspcore.grippers.solve import close_gripper, solve
from graspcore.mesh import Mesh

TWO_SLIDES = Path(__file__).parents[3] / "examples" / "two_slides_gripper.xml"
"""Palm box 120 x 50 x 40 mm, two 10 mm fingers on mimic slides 0-40 mm each, 20 x 20 mm pads
at the top 20 mm of 60 mm fingers, a position actuator limited to 60 N."""


def _text() -> str:
    return TWO_SLIDES.read_text()


def test_the_reduction_reads_the_geometry_from_the_file() -> None:
    m = load_mjcf_gripper(TWO_SLIDES)
    g = m.gripper
    assert g.name == "mjcf:two_slides"
    assert (g.stroke_min, g.stroke_max) == pytest.approx((0.0, 0.08))
    assert g.pad_width == pytest.approx(0.02) and g.pad_height == pytest.approx(0.02)
    # palm top at z = 0, pads centred at z = 0.05: 50 mm below the pad centre + 10 mm to the top
    assert g.finger_length == pytest.approx(0.06)
    assert g.palm_face == pytest.approx(-0.05)
    assert g.finger_thickness == pytest.approx(0.01)
    assert g.palm_size == pytest.approx((0.12, 0.05, 0.04))
    assert g.max_force == 60.0 and g.pad_friction == pytest.approx(0.9)
    assert (m.joint, m.actuator) == ("left_slide", "close")
    # the mimic slide closes the right finger with the left: widths 80 -> 0 mm over the range
    np.testing.assert_allclose(m.widths, np.linspace(0.08, 0.0, len(m.widths)), atol=1e-12)
    assert m.notes == ()


def test_without_the_mimic_joint_only_one_finger_moves() -> None:
    text = _text().replace('<equality><joint joint1="right_slide" joint2="left_slide" '
                           'polycoef="0 1 0 0 0"/></equality>', "")
    m = load_mjcf_gripper(text)
    assert (m.gripper.stroke_min, m.gripper.stroke_max) == pytest.approx((0.04, 0.08))


def test_a_solve_with_the_users_gripper() -> None:
    tm = trimesh.creation.box(extents=[0.05, 0.05, 0.1])
    tm.apply_translation([0, 0, 0.05])
    mesh = Mesh(tm)
    g = load_mjcf_gripper(TWO_SLIDES).gripper
    grasp = Grasp(np.array([[0.025, 0.0, 0.08], [-0.025, 0.0, 0.08]]),
                  np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    r = solve(g, mesh, grasp, approach_hint=np.array([0, 0, -1.0]))
    assert r.valid, r.detail
    assert r.model == "mjcf:two_slides" and r.width == pytest.approx(0.05, abs=1e-3)
    # the stroke read from the file binds: a 90 mm box is too wide for 80 mm
    wide = Mesh(trimesh.creation.box(extents=[0.09, 0.05, 0.1]))
    far = Grasp(np.array([[0.045, 0.0, 0.02], [-0.045, 0.0, 0.02]]),
                np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    assert solve(g, wide, far).failure == "width_out_of_stroke"
    # and the palm read from the file collides: the pads cannot reach a point 70 mm deep
    pose = r.pose.copy()
    pose[:3, 3] -= 0.07 * pose[:3, 2]
    assert not close_gripper(g, mesh, pose).valid


@pytest.mark.parametrize(("change", "message"), [
    (lambda t: t.replace('name="pad_left"', 'name="pad_l"'), "no site named 'pad_left'"),
    (lambda t: t.replace("<actuator>", '<actuator><motor joint="right_slide"/>'),
     "2 actuators"),
    (lambda t: t.replace('<position name="close" joint="left_slide" kp="100" ctrlrange="0 0.04" '
                         'forcelimited="true" forcerange="-60 60"/>', ""), "0 actuators"),
    (lambda t: t.replace('range="0 0.04"/>', "/>").replace('ctrlrange="0 0.04"', ""),
     "no range"),
    (lambda t: t.replace('axis="1 0 0" range', 'axis="0 1 0" range'), "not a parallel jaw"),
    (lambda t: t.replace("<worldbody>", '<worldbody><include file="/etc/passwd"/>'),
     "<include> is not accepted"),
    (lambda t: t.replace('<geom name="palm" type="box"',
                         '<geom name="palm" type="mesh" mesh="m"').replace(
        "<worldbody>", '<asset><mesh name="m" file="x.stl"/></asset><worldbody>'),
     "<mesh> is not accepted"),
    (lambda t: '<!DOCTYPE m [<!ENTITY a "b">]>' + t, "DOCTYPE"),
    (lambda t: t.replace("</mujoco>", ""), "not XML"),
    (lambda t: t.replace("mujoco", "robot"), "not <mujoco>"),
    (lambda t: t.replace("<worldbody>", "<worldbody><bogus/>"), "MuJoCo rejects it"),
    (lambda t: t.replace('type="box" size="0.06 0.025 0.02" pos="0 0 -0.02"',
                         'type="box" size="0.06 0.025 0.05" pos="0 0 0"'), "past the pads"),
    (lambda t: t + " " * MAX_MJCF_BYTES, "bytes; at most"),
])
def test_a_file_off_the_convention_is_refused_with_why(change, message: str) -> None:
    with pytest.raises(GraspSpecError, match="gripper MJCF") as info:
        load_mjcf_gripper(change(_text()))
    assert message in str(info.value)
    assert info.value.reason == "unsupported_gripper"


def test_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(GraspSpecError, match="cannot read"):
        load_mjcf_gripper(tmp_path / "none.xml")
