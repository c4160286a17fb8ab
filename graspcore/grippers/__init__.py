"""Gripper and hand models that turn contacts into poses a robot can execute (issue #15).

Frame convention (DESIGN.md section 3, binding; see :mod:`graspcore.grippers.frames`): origin
midway between the pads (parallel jaw) or at the palm centre (hand); ``x`` the closing axis; ``z``
the approach direction, from the palm into the object; ``y = z x x``; metres. A pose maps
grasp-frame coordinates to object coordinates; the pads lie at ``x = +-width / 2``.

Models: :class:`ParallelJawGripper` (presets :data:`ROBOTIQ_2F85`, :data:`FRANKA_HAND`, the
generic :data:`GENERIC_PARALLEL_JAW`) and :class:`ThreeFingerHand` (:data:`BARRETT_BH8_282`),
looked up by name with :func:`get_gripper`.

Solving: :func:`graspcore.grippers.solve.solve` ``(gripper, mesh, contacts, approach_hint,
params) -> GripperGrasp`` (always a result; ``failure`` says why it is not valid), and, to execute
a given pose, :func:`graspcore.grippers.solve.close_gripper` /
:func:`graspcore.grippers.hand_ik.close_hand`. Import those from their modules (they pull in the
quality and collision code); this package's namespace holds only the models.
"""

from __future__ import annotations

from graspcore.errors import GraspSpecError
from graspcore.grippers.frames import Box, frame_from_axes
from graspcore.grippers.hand import BARRETT_BH8_282, JOINT_NAMES, ThreeFingerHand
from graspcore.grippers.parallel_jaw import (
    FRANKA_HAND,
    GENERIC_PARALLEL_JAW,
    ROBOTIQ_2F85,
    ParallelJawGripper,
)
from graspcore.grippers.result import FAILURE_REASONS, GripperGrasp

Gripper = ParallelJawGripper | ThreeFingerHand

GRIPPERS: dict[str, Gripper] = {
    "robotiq_2f85": ROBOTIQ_2F85,
    "franka_hand": FRANKA_HAND,
    "parallel_jaw": GENERIC_PARALLEL_JAW,
    "three_finger": BARRETT_BH8_282,
}
"""Registry of the built-in models by name."""


def get_gripper(name: str) -> Gripper:
    """The built-in model called ``name`` (one of :data:`GRIPPERS`).

    Raises
    ------
    GraspSpecError
        ``reason="unknown_gripper"`` for any other name.
    """
    try:
        return GRIPPERS[name]
    except KeyError:
        known = ", ".join(sorted(GRIPPERS))
        raise GraspSpecError(
            f"unknown gripper {name!r}; known: {known}", reason="unknown_gripper"
        ) from None


__all__ = [
    "BARRETT_BH8_282",
    "FAILURE_REASONS",
    "FRANKA_HAND",
    "GENERIC_PARALLEL_JAW",
    "GRIPPERS",
    "JOINT_NAMES",
    "ROBOTIQ_2F85",
    "Box",
    "Gripper",
    "GripperGrasp",
    "ParallelJawGripper",
    "ThreeFingerHand",
    "frame_from_axes",
    "get_gripper",
]
