"""Parallel-jaw gripper model: two flat pads closing along x (DESIGN.md section 3).

Geometry in the grasp frame (see :mod:`graspcore.grippers.frames`), for an opening ``width``::

            z (approach, into the object)
            ^
     tip    |                 +pad_height/2   fingertips
    [L]  o  |  o [R]          0               pad centres (the origin is midway between them)
    [L]     |    [R]
    +-------+-------+         palm_face = pad_height/2 - finger_length
    |     palm      |
    +---------------+ --> x (closing axis)

* the pads' inner surfaces lie at ``x = -width/2`` (left) and ``x = +width/2`` (right); each finger
  is a box ``finger_thickness`` thick (x), ``pad_width`` wide (y), running from the palm face to the
  fingertip (z); the pad is the last ``pad_height`` of the finger's inner face, centred on z = 0;
* the palm is a box ``palm_size = (x, y, z)`` whose top face is the palm face, centred on x = y = 0.

The collision boxes are simple bounding boxes (a gripper is modelled the way GraspIt! and Dex-Net's
``ParallelJawPtGrasp3D`` collision checks model it: palm + two finger boxes). The presets give the
published stroke, force and pad size; finger and palm boxes bound the published outline drawings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspcore.errors import GraspSpecError
from graspcore.grippers.frames import Box, make_box
from graspcore.typed import FloatArray


@dataclass(frozen=True)
class ParallelJawGripper:
    """A two-finger parallel gripper (all lengths in metres).

    Attributes
    ----------
    name : str
        Registry name (``"robotiq_2f85"`` ...).
    stroke_min, stroke_max : float
        Smallest and largest distance between the pad surfaces.
    finger_length : float
        From the palm face to the fingertip, along z.
    finger_thickness : float
        Finger (and pad) extent along x, behind the pad surface.
    pad_width, pad_height : float
        Pad extent along y (across the finger) and along z (along the finger).
    palm_size : (float, float, float)
        Palm box extents along x, y, z.
    max_force : float
        Largest closing force (N).
    min_force : float
        Smallest closing force the controller can hold (N).
    pad_friction : float
        Coulomb coefficient of the pads (used for the soft-finger quality).
    """

    name: str
    stroke_min: float
    stroke_max: float
    finger_length: float
    finger_thickness: float
    pad_width: float
    pad_height: float
    palm_size: tuple[float, float, float]
    max_force: float
    min_force: float = 0.0
    pad_friction: float = 0.8

    kind = "parallel_jaw"

    def __post_init__(self) -> None:
        lengths = {
            "finger_length": self.finger_length,
            "finger_thickness": self.finger_thickness,
            "pad_width": self.pad_width,
            "pad_height": self.pad_height,
        }
        for key, value in lengths.items():
            if not (np.isfinite(value) and value > 0):
                raise GraspSpecError(f"{key} must be > 0, got {value!r}")
        if not (0 <= self.stroke_min < self.stroke_max):
            raise GraspSpecError("stroke must satisfy 0 <= stroke_min < stroke_max")
        if self.pad_height > self.finger_length:
            raise GraspSpecError("pad_height must not exceed finger_length")
        if len(self.palm_size) != 3 or min(self.palm_size) <= 0:
            raise GraspSpecError("palm_size must be three positive extents")
        if not (0 <= self.min_force <= self.max_force):
            raise GraspSpecError("forces must satisfy 0 <= min_force <= max_force")
        if not self.pad_friction >= 0:
            raise GraspSpecError("pad_friction must be >= 0")

    @property
    def palm_face(self) -> float:
        """z of the palm face in the grasp frame (negative)."""
        return self.pad_height / 2.0 - self.finger_length

    @property
    def tip(self) -> float:
        """z of the fingertips in the grasp frame."""
        return self.pad_height / 2.0

    def check_width(self, width: float) -> float:
        """``width`` as float, or :class:`GraspSpecError` when it is outside the stroke."""
        w = float(width)
        if not (self.stroke_min - 1e-12 <= w <= self.stroke_max + 1e-12):
            raise GraspSpecError(
                f"width {w:.4f} m is outside the stroke "
                f"[{self.stroke_min:.4f}, {self.stroke_max:.4f}] of {self.name}",
                reason="width_out_of_stroke",
            )
        return w

    def pad_centers(self, width: float) -> FloatArray:
        """Pad surface centres ``(2, 3)`` in the grasp frame: left ``-x``, right ``+x``."""
        h = float(width) / 2.0
        return np.array([[-h, 0.0, 0.0], [h, 0.0, 0.0]])

    def boxes(self, width: float, pose: np.ndarray | None = None) -> tuple[Box, ...]:
        """Collision boxes ``(palm, finger_left, finger_right)`` at ``width``.

        Parameters
        ----------
        width : float
            Opening (distance between the pad surfaces); not clipped to the stroke, so that a
            caller can ask for a pre-grasp opening beyond it and see the collision.
        pose : (4, 4) float, optional
            Grasp frame -> object frame; the boxes are in the grasp frame when omitted.
        """
        h = float(width) / 2.0
        t = self.finger_thickness
        zc = (self.tip + self.palm_face) / 2.0
        finger_half = np.array([t / 2.0, self.pad_width / 2.0, self.finger_length / 2.0])
        px, py, pz = self.palm_size
        boxes = (
            make_box("palm", [0.0, 0.0, self.palm_face - pz / 2.0], [px / 2, py / 2, pz / 2]),
            make_box("finger_left", [-(h + t / 2.0), 0.0, zc], finger_half),
            make_box("finger_right", [h + t / 2.0, 0.0, zc], finger_half),
        )
        if pose is None:
            return boxes
        return tuple(b.transformed(pose) for b in boxes)


# Presets. Stroke, force and pad size are the manufacturers' published figures; finger and palm
# boxes are bounding boxes of the published outline drawings, rounded to the millimetre.
ROBOTIQ_2F85 = ParallelJawGripper(
    name="robotiq_2f85",
    stroke_min=0.0,
    stroke_max=0.085,  # 85 mm stroke (Robotiq 2F-85 specification)
    finger_length=0.060,  # fingertip protrudes ~60 mm beyond the housing when fully open
    finger_thickness=0.014,  # silicone pad + finger link
    pad_width=0.022,  # 22 mm wide fingertip pad
    pad_height=0.0375,  # 37.5 mm long fingertip pad
    palm_size=(0.150, 0.066, 0.100),  # housing outline (x across the stroke, y, z)
    max_force=235.0,  # 20-235 N grip force
    min_force=20.0,
    pad_friction=0.8,
)

FRANKA_HAND = ParallelJawGripper(
    name="franka_hand",
    stroke_min=0.0,
    stroke_max=0.080,  # 80 mm stroke (2 x 40 mm)
    finger_length=0.045,  # hand base to fingertip (TCP 103.4 mm below the flange, base 58.4 mm)
    finger_thickness=0.010,
    pad_width=0.020,
    pad_height=0.018,
    palm_size=(0.204, 0.063, 0.058),  # hand housing outline
    max_force=70.0,  # 70 N continuous (140 N maximum)
    min_force=0.0,
    pad_friction=0.8,
)

GENERIC_PARALLEL_JAW = ParallelJawGripper(
    name="parallel_jaw",
    stroke_min=0.0,
    stroke_max=0.100,
    finger_length=0.050,
    finger_thickness=0.010,
    pad_width=0.020,
    pad_height=0.020,
    palm_size=(0.140, 0.040, 0.040),
    max_force=100.0,
    min_force=0.0,
    pad_friction=0.8,
)
