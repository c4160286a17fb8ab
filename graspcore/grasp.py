"""Grasps as data: the grasp JSON format, parsed and validated.

Grasp JSON (DESIGN.md section 4)::

    {"label": "handle",
     "contacts": [{"position": [x, y, z], "normal": [nx, ny, nz]}, ...]}

``normal`` is optional (the outward unit surface normal); a missing one is taken from the mesh at
the closest surface point. A file may hold one grasp or a list of grasps.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspcore.errors import GraspSpecError
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, readonly

MAX_CONTACTS = 16
"""Most contacts one grasp may have (a hand has few fingers; 100 is an input error)."""

MAX_LABEL_LENGTH = 100
SURFACE_TOLERANCE = 0.05
"""A contact farther than this fraction of rho from the surface is an input error."""


@dataclass(frozen=True)
class Grasp:
    """A set of point contacts with friction.

    Attributes
    ----------
    positions : (c, 3) float64
        Contact points in mesh coordinates (m).
    normals : (c, 3) float64
        Outward unit normals; rows of NaN where none was given.
    label : str
        A name for the grasp (``"handle"``, ``"rim"`` ...); may be empty.
    approach : (3,) float64 or None
        Unit approach direction (palm into the object, mesh frame) of the gripper that made
        this grasp, when the demo was given as a gripper grasp; the pipeline's gripper judge
        step prefers it on the new object (:class:`graspcore.pipeline.AdaptParams`).
    """

    positions: FloatArray
    normals: FloatArray
    label: str = ""
    approach: FloatArray | None = None

    @property
    def n_contacts(self) -> int:
        return len(self.positions)

    @property
    def has_all_normals(self) -> bool:
        return bool(np.isfinite(self.normals).all())

    def to_json(self) -> dict[str, Any]:
        """The grasp JSON object (normals omitted where unknown)."""
        contacts = []
        for p, n in zip(self.positions, self.normals, strict=True):
            c: dict[str, Any] = {"position": [float(x) for x in p]}
            if np.isfinite(n).all():
                c["normal"] = [float(x) for x in n]
            contacts.append(c)
        return {"label": self.label, "contacts": contacts}

    def with_mesh_normals(self, mesh: Mesh) -> Grasp:
        """A copy whose missing normals come from the closest surface point of ``mesh``."""
        missing = ~np.isfinite(self.normals).all(axis=1)
        if not missing.any():
            return self
        n = np.array(self.normals)
        n[missing] = mesh.closest_points(self.positions[missing]).normal
        return Grasp(readonly(np.array(self.positions)), readonly(n), self.label, self.approach)

    def check_on_surface(self, mesh: Mesh, tolerance: float = SURFACE_TOLERANCE) -> None:
        """Raise :class:`GraspSpecError` when a contact is farther than ``tolerance * rho`` away."""
        d = mesh.closest_points(self.positions).distance
        far = d > tolerance * mesh.rho
        if far.any():
            i = int(np.flatnonzero(far)[0])
            raise GraspSpecError(
                f"contacts[{i}].position is {d[i]:.4g} m from the mesh surface "
                f"(more than {tolerance:g} x rho = {tolerance * mesh.rho:.4g} m)",
                reason="contact_off_surface",
            )


def check_text(text: str, where: str) -> None:
    """Raise :class:`GraspSpecError` unless ``text`` is valid Unicode.

    JSON can carry a lone surrogate (``"\\ud800"``), which no UTF-8 database, file or response
    can store. Other characters (control characters included) are text like any other: stored
    as given and never interpreted (tests/reliability/test_security.py).
    """
    for i, ch in enumerate(text):
        code = ord(ch)
        if 0xD800 <= code <= 0xDFFF:
            raise GraspSpecError(
                f"{where} holds a lone surrogate (U+{code:04X}) at index {i}: not valid Unicode")


def _vector(value: Any, where: str) -> list[float]:
    if not isinstance(value, Sequence) or isinstance(value, str | bytes) or len(value) != 3:
        raise GraspSpecError(f"{where} must be a list of 3 numbers")
    out = []
    for k, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise GraspSpecError(f"{where}[{k}] must be a number, got {type(x).__name__}")
        try:
            value = float(x)
        except OverflowError:  # a 309-digit integer: JSON has no size limit on integers
            n = abs(int(x))  # str() refuses integers past 4300 digits: estimate those
            digits = len(str(n)) if n.bit_length() <= 14_000 else int(n.bit_length() * 0.30103)
            raise GraspSpecError(
                f"{where}[{k}] is an integer of {digits} digits, too large for a "
                "coordinate") from None
        if not math.isfinite(value):
            raise GraspSpecError(f"{where}[{k}] must be finite, got {x}")
        out.append(value)
    return out


def parse_grasp(obj: Any, *, where: str = "grasp") -> Grasp:
    """Validate one grasp JSON object.

    Raises
    ------
    GraspSpecError
        Naming the field that is wrong (``grasp.contacts[2].normal[1] must be finite``).
    """
    if not isinstance(obj, Mapping):
        raise GraspSpecError(f"{where} must be an object with 'contacts', got {type(obj).__name__}")
    label = obj.get("label", "") or ""
    if not isinstance(label, str):
        raise GraspSpecError(f"{where}.label must be a string")
    if len(label) > MAX_LABEL_LENGTH:
        raise GraspSpecError(f"{where}.label is longer than {MAX_LABEL_LENGTH} characters")
    check_text(label, f"{where}.label")
    contacts = obj.get("contacts")
    if not isinstance(contacts, Sequence) or isinstance(contacts, str | bytes):
        raise GraspSpecError(f"{where}.contacts must be a list of contacts")
    if not 2 <= len(contacts) <= MAX_CONTACTS:
        raise GraspSpecError(
            f"{where}.contacts has {len(contacts)} contacts; a grasp needs 2 to {MAX_CONTACTS}"
        )
    positions, normals = [], []
    for i, c in enumerate(contacts):
        at = f"{where}.contacts[{i}]"
        if not isinstance(c, Mapping):
            raise GraspSpecError(f"{at} must be an object with 'position'")
        if "position" not in c:
            raise GraspSpecError(f"{at}.position is missing")
        positions.append(_vector(c["position"], f"{at}.position"))
        if c.get("normal") is None:
            normals.append([math.nan] * 3)
        else:
            n = _vector(c["normal"], f"{at}.normal")
            norm = math.sqrt(sum(x * x for x in n))
            if norm < 1e-9:
                raise GraspSpecError(f"{at}.normal must be non-zero")
            normals.append([x / norm for x in n])
    return Grasp(
        readonly(np.array(positions, dtype=np.float64)),
        readonly(np.array(normals, dtype=np.float64)),
        label,
    )


def parse_grasps(obj: Any, *, where: str = "grasps") -> list[Grasp]:
    """Validate one grasp object or a non-empty list of them."""
    if isinstance(obj, Mapping):
        return [parse_grasp(obj, where=where)]
    if not isinstance(obj, Sequence) or isinstance(obj, str | bytes) or len(obj) == 0:
        raise GraspSpecError(f"{where} must be a grasp object or a non-empty list of grasps")
    return [parse_grasp(g, where=f"{where}[{i}]") for i, g in enumerate(obj)]
