"""Three-finger hand model in the manner of the BarrettHand BH8-282 (DESIGN.md section 3).

Grasp frame: origin at the palm centre, on the palm face; ``z`` the approach (out of the palm, into
the object); ``x`` the closing axis from the thumb towards the two opposing fingers; ``y = z x x``.

Kinematics (link lengths from the BH8-280/282 manual's Denavit-Hartenberg table, section 9.5:
``Aw = 25 mm`` spread-axis offset, ``A1 = 50 mm`` knuckle offset, ``A2 = 70 mm`` proximal link,
``A3 = 50 mm`` distal link, ``phi3 = 42 deg`` fixed distal bend; joint ranges 0-180 deg spread,
0-140 deg proximal, 0-48 deg distal), written in the grasp frame:

* finger ``k`` has a radial direction ``r_k`` in the palm plane: the thumb (finger 3, fixed)
  ``r = -x`` with its proximal joint at ``(-A1, 0, 0)``; fingers 1 and 2 turn about spread axes at
  ``(0, -Aw, 0)`` and ``(0, +Aw, 0)`` by ``-s`` and ``+s`` (one spread joint drives both), with
  proximal joints at ``spread_axis + A1 r_k``, ``r_1,2 = (cos s, -/+ sin s, 0)``; ``s = 0`` puts
  both fingers side by side opposing the thumb;
* in the finger plane (spanned by ``r_k`` and ``z``), the proximal link points along
  ``cos(q1) r + sin(q1) z`` and the distal link along ``cos(q1 + phi3 + q2) r + sin(...) z``:
  ``q1 = 0`` lies flat and open, closing lifts the links towards ``+z`` and inwards;
* the fingertip (the contact point) is the distal link's end on its pad surface, half a link
  thickness off the link axis along the pad direction ``-sin(a) r + cos(a) z`` (``a`` the
  distal angle), the direction it pushes in.

The two phalanges of each finger are independent joints here (the BarrettHand's TorqueSwitch lets
the distal joint keep closing after the proximal one stops, so within the limits both are
reachable); the 9.5 mm lateral fingertip offset ``D3`` is left out. Joint vector order:
``[spread, f1_proximal, f1_distal, f2_proximal, f2_distal, thumb_proximal, thumb_distal]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspcore.errors import GraspSpecError
from graspcore.grippers.frames import Box
from graspcore.typed import FloatArray, readonly

JOINT_NAMES = (
    "spread",
    "f1_proximal",
    "f1_distal",
    "f2_proximal",
    "f2_distal",
    "thumb_proximal",
    "thumb_distal",
)
FINGER_NAMES = ("f1", "f2", "thumb")


@dataclass(frozen=True)
class ThreeFingerHand:
    """A thumb opposing two spreading fingers, two phalanges each (lengths in metres).

    Attributes
    ----------
    name : str
    spread_offset : float
        ``Aw``: distance of fingers 1 and 2's spread axes from the palm centre, along y.
    knuckle_offset : float
        ``A1``: from a spread axis (or the palm centre, thumb) to the proximal joint.
    proximal_length, distal_length : float
        ``A2`` and ``A3``.
    distal_bend : float
        ``phi3`` (rad): fixed angle of the distal link relative to the proximal one.
    spread_limits, proximal_limits, distal_limits : (float, float)
        Joint ranges (rad).
    link_width, link_thickness : float
        Cross-section of the link collision boxes.
    palm_size : (float, float, float)
        Palm box extents (x, y, z); its top face is the palm face ``z = 0``.
    max_force : float
        Largest fingertip force (N).
    pad_friction : float
    """

    name: str
    spread_offset: float
    knuckle_offset: float
    proximal_length: float
    distal_length: float
    distal_bend: float
    spread_limits: tuple[float, float]
    proximal_limits: tuple[float, float]
    distal_limits: tuple[float, float]
    link_width: float
    link_thickness: float
    palm_size: tuple[float, float, float]
    max_force: float
    pad_friction: float = 0.8

    kind = "three_finger"

    def __post_init__(self) -> None:
        for key in ("knuckle_offset", "proximal_length", "distal_length", "link_width",
                    "link_thickness", "max_force"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise GraspSpecError(f"{key} must be > 0, got {value!r}")
        for key in ("spread_limits", "proximal_limits", "distal_limits"):
            lo, hi = getattr(self, key)
            if not lo < hi:
                raise GraspSpecError(f"{key} must be (low, high) with low < high")

    @property
    def n_joints(self) -> int:
        return len(JOINT_NAMES)

    @property
    def lower(self) -> FloatArray:
        """Lower joint limits, ``(7,) float64``."""
        s, p, d = self.spread_limits, self.proximal_limits, self.distal_limits
        return np.array([s[0], p[0], d[0], p[0], d[0], p[0], d[0]])

    @property
    def upper(self) -> FloatArray:
        """Upper joint limits, ``(7,) float64``."""
        s, p, d = self.spread_limits, self.proximal_limits, self.distal_limits
        return np.array([s[1], p[1], d[1], p[1], d[1], p[1], d[1]])

    def clip(self, joints: np.ndarray) -> FloatArray:
        """``joints (..., 7)`` clipped to the limits."""
        return np.clip(np.asarray(joints, dtype=np.float64), self.lower, self.upper)

    def finger_bases(self, spread: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """Proximal-joint positions and radial directions for ``spread (...,)``.

        Returns
        -------
        bases, radial : (..., 3, 3) float64
            Per finger (f1, f2, thumb) in the grasp frame.
        """
        s = np.asarray(spread, dtype=np.float64)
        c, sn = np.cos(s), np.sin(s)
        zero = np.zeros_like(s)
        radial = np.stack(
            [
                np.stack([c, -sn, zero], axis=-1),
                np.stack([c, sn, zero], axis=-1),
                np.stack([-np.ones_like(s), zero, zero], axis=-1),
            ],
            axis=-2,
        )
        axes = np.zeros(s.shape + (3, 3))
        axes[..., 0, 1] = -self.spread_offset
        axes[..., 1, 1] = self.spread_offset
        bases = axes + self.knuckle_offset * radial
        return bases, radial

    def _angles(self, joints: np.ndarray) -> tuple[FloatArray, FloatArray]:
        q = np.asarray(joints, dtype=np.float64)
        if q.shape[-1] != self.n_joints:
            raise GraspSpecError(f"joints must have {self.n_joints} values, got {q.shape[-1]}")
        prox = q[..., [1, 3, 5]]
        dist = prox + self.distal_bend + q[..., [2, 4, 6]]
        return prox, dist

    def forward(self, joints: np.ndarray) -> dict[str, FloatArray]:
        """Forward kinematics in the grasp frame, vectorised over leading axes.

        Parameters
        ----------
        joints : (..., 7) float

        Returns
        -------
        dict with, per finger (f1, f2, thumb) on axis -2:
            ``base`` (..., 3, 3) proximal joints; ``knuckle`` (..., 3, 3) distal joints;
            ``tip`` (..., 3, 3) fingertips (on the pad surface); ``pad_normal`` (..., 3, 3)
            unit directions the fingertip pads push in; ``proximal_dir``, ``distal_dir``,
            ``radial`` (..., 3, 3) link axes and finger-plane radial directions.
        """
        q = np.asarray(joints, dtype=np.float64)
        prox, dist = self._angles(q)
        base, radial = self.finger_bases(q[..., 0])
        z = np.array([0.0, 0.0, 1.0])
        d1 = np.cos(prox)[..., None] * radial + np.sin(prox)[..., None] * z
        d2 = np.cos(dist)[..., None] * radial + np.sin(dist)[..., None] * z
        knuckle = base + self.proximal_length * d1
        pad = -np.sin(dist)[..., None] * radial + np.cos(dist)[..., None] * z
        tip = knuckle + self.distal_length * d2 + (self.link_thickness / 2.0) * pad
        return {
            "base": base,
            "knuckle": knuckle,
            "tip": tip,
            "pad_normal": pad,
            "proximal_dir": d1,
            "distal_dir": d2,
            "radial": radial,
        }

    def fingertips(self, joints: np.ndarray, pose: np.ndarray | None = None) -> FloatArray:
        """Fingertip positions ``(..., 3, 3)`` (f1, f2, thumb), in the object frame given a pose."""
        tips = self.forward(joints)["tip"]
        if pose is None:
            return tips
        t = np.asarray(pose, dtype=np.float64)
        return tips @ t[:3, :3].T + t[:3, 3]

    def boxes(
        self, joints: np.ndarray, pose: np.ndarray | None = None, *, tip_clearance: float = 0.0
    ) -> tuple[Box, ...]:
        """Collision boxes: the palm, then proximal and distal links of f1, f2, thumb.

        Parameters
        ----------
        joints : (7,) float
        pose : (4, 4) float, optional
            Grasp frame -> object frame.
        tip_clearance : float
            Length cut from the distal boxes at the fingertip end, so that a fingertip touching
            the surface at its contact does not count as a collision.
        """
        k = self.forward(np.asarray(joints, dtype=np.float64).reshape(self.n_joints))
        px, py, pz = self.palm_size
        boxes = [
            Box("palm", readonly(np.array([0.0, 0.0, -pz / 2.0])),
                readonly(np.array([px / 2.0, py / 2.0, pz / 2.0])), readonly(np.eye(3))),
        ]
        hw, ht = self.link_width / 2.0, self.link_thickness / 2.0
        segments = []
        for f, name in enumerate(FINGER_NAMES):
            segments.append((f"{name}_proximal", k["base"][f], k["proximal_dir"][f],
                             self.proximal_length, k["radial"][f]))
            length = max(self.distal_length - tip_clearance, 1e-6)
            segments.append((f"{name}_distal", k["knuckle"][f], k["distal_dir"][f], length,
                             k["radial"][f]))
        for name, start, axis, length, radial in segments:
            side = np.cross(np.array([0.0, 0.0, 1.0]), radial)  # the joint axis
            normal = np.cross(axis, side)
            rot = np.stack([axis, side, normal], axis=1)
            boxes.append(Box(name, readonly(start + axis * length / 2.0),
                             readonly(np.array([length / 2.0, hw, ht])), readonly(rot)))
        if pose is None:
            return tuple(boxes)
        return tuple(b.transformed(pose) for b in boxes)


BARRETT_BH8_282 = ThreeFingerHand(
    name="three_finger",
    spread_offset=0.025,  # Aw
    knuckle_offset=0.050,  # A1
    proximal_length=0.070,  # A2
    distal_length=0.050,  # A3
    distal_bend=np.deg2rad(42.0),  # phi3
    spread_limits=(0.0, np.pi),
    proximal_limits=(0.0, np.deg2rad(140.0)),
    distal_limits=(0.0, np.deg2rad(48.0)),
    link_width=0.025,
    link_thickness=0.018,
    palm_size=(0.120, 0.090, 0.084),  # palm face to wrist, Dw = 84 mm
    max_force=20.0,  # fingertip force, BH8-282 specification
    pad_friction=0.8,
)
