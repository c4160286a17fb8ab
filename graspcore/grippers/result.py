"""The result of solving a gripper configuration for a set of contacts."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from graspcore.typed import FloatArray

FAILURE_REASONS = (
    "too_few_contacts",
    "no_opposing_contacts",
    "width_out_of_stroke",
    "pad_missed",
    "no_collision_free_approach",
    "low_quality",
    "ik_residual",
    "ik_collision",
)
"""Stable codes for :attr:`GripperGrasp.failure` (``None`` when the configuration is valid)."""


@dataclass(frozen=True)
class GripperGrasp:
    """A gripper (or hand) configuration for a grasp, valid or with the reason it is not.

    Attributes
    ----------
    model : str
        Registry name of the gripper (``"robotiq_2f85"``, ``"three_finger"`` ...).
    kind : str
        ``"parallel_jaw"`` or ``"three_finger"``.
    pose : (4, 4) float64
        Grasp frame -> object frame (DESIGN.md section 3: x closing, z approach, y = z x x,
        origin midway between the pads or at the palm centre). Identity-free NaNs when no
        configuration was found at all.
    width : float or None
        Opening between the pad surfaces at the grasp (parallel jaw).
    joints : (7,) float64 or None
        Joint angles (three-finger hand, :data:`graspcore.grippers.hand.JOINT_NAMES` order).
    pre_grasp : (4, 4) float64
        The pose ``standoff`` back along -z, where the gripper opens before moving in.
    pre_grasp_width : float or None
        Opening at the pre-grasp (width + margin, within the stroke).
    approach : (3,) float64
        Unit approach direction in the object frame (the pose's z column).
    contacts : (c, 3) float64
        Contacts the gripper makes when it closes (pads closed onto the mesh / fingertips).
    normals : (c, 3) float64
        Outward surface normals at those contacts.
    epsilon : float
        Ferrari-Canny L1 quality of ``contacts`` under ``contact_model``.
    contact_model : str
        ``"soft"`` (gripper grasps, DESIGN section 3) or ``"hard"``.
    failure : str or None
        ``None`` when valid, else one of :data:`FAILURE_REASONS`.
    detail : str
        A human-readable sentence about the failure (or the chosen approach).
    residual : float
        Largest distance (m) from a target contact to where the gripper touches (0 when exact).
    diagnostics : dict
        ``approaches_tried``, ``seconds`` and model-specific counters.
    """

    model: str
    kind: str
    pose: FloatArray
    width: float | None
    joints: FloatArray | None
    pre_grasp: FloatArray
    pre_grasp_width: float | None
    approach: FloatArray
    contacts: FloatArray
    normals: FloatArray
    epsilon: float
    contact_model: str
    failure: str | None
    detail: str = ""
    residual: float = 0.0
    diagnostics: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def valid(self) -> bool:
        """True when a collision-free configuration within the limits was found."""
        return self.failure is None

    def transformed(self, transform: np.ndarray) -> GripperGrasp:
        """This configuration in another frame: ``transform`` (4, 4, rigid) maps this grasp's
        object frame to the new one (poses left-multiplied, directions and contacts rotated)."""
        t = np.asarray(transform, dtype=np.float64)
        rot, shift = t[:3, :3], t[:3, 3]
        return replace(
            self, pose=t @ self.pose, pre_grasp=t @ self.pre_grasp,
            approach=self.approach @ rot.T, contacts=self.contacts @ rot.T + shift,
            normals=self.normals @ rot.T)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (poses as nested lists, row-major)."""

        def arr(a: np.ndarray | None) -> Any:
            return None if a is None else np.asarray(a, dtype=float).tolist()

        return {
            "model": self.model,
            "kind": self.kind,
            "valid": self.valid,
            "failure": self.failure,
            "detail": self.detail,
            "pose": arr(self.pose),
            "width": self.width,
            "joints": arr(self.joints),
            "pre_grasp": arr(self.pre_grasp),
            "pre_grasp_width": self.pre_grasp_width,
            "approach": arr(self.approach),
            "contacts": arr(self.contacts),
            "normals": arr(self.normals),
            "epsilon": self.epsilon,
            "contact_model": self.contact_model,
            "residual": self.residual,
        }
