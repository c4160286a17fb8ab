"""Length units of an uploaded object: detect implausible scale, convert to metres.

graspcore works in metres (DESIGN.md section 3). A mesh exported in millimetres (the usual unit
of STL files) or centimetres is otherwise adapted silently at a thousand or a hundred times its
size. The decision is made on the diagonal ``d`` of the axis-aligned bounding box, a size that
does not depend on the pose, for household objects that a hand grasps:

=====================  ==================  =============================================
diagonal in the file   ``units="auto"``     the object in metres
=====================  ==================  =============================================
``d < 0.01``           refused              smaller than 1 cm in metres, and smaller
                                            still in any larger unit
``0.01 <= d <= 1.5``   metres               1 cm to 1.5 m (:data:`PLAUSIBLE_DIAGONAL`)
``1.5 < d < 63.2``     centimetres (warn)   1.5 cm to 63 cm
``63.2 <= d <= 1500``  millimetres (warn)   6.3 cm to 1.5 m
``d > 1500``           refused              larger than 1.5 m even in millimetres
=====================  ==================  =============================================

Metres win whenever they are plausible. Between 10 and 150 both centimetres and millimetres
give a plausible object; the one whose size is nearer (on a log scale) to a typical household
object of :data:`TYPICAL_DIAGONAL` = 0.2 m is taken, which puts the boundary at
``sqrt(0.2**2 / (0.01 * 0.001)) = 63.2``: a 130 mm mug stays a mug, a 13 cm mug too (a 40 mm
chess piece in millimetres is read as 40 cm: pass ``units="mm"`` for small objects in mm).
An explicit unit (``"m"``, ``"cm"``, ``"mm"``, ``"in"``) is converted without guessing; the
result must still lie in the plausible range. Every refusal is a
:class:`~graspcore.errors.MeshError` with reason ``implausible_size`` that names the diagonal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graspcore.errors import MeshError
from graspcore.mesh import Mesh

UNIT_FACTORS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
"""Metres per unit of each accepted explicit unit."""

UNIT_NAMES: dict[str, str] = {"m": "metres", "cm": "centimetres", "mm": "millimetres",
                              "in": "inches"}
UNITS_MODES: tuple[str, ...] = ("auto", *UNIT_FACTORS)
"""Accepted values of the ``units`` option."""

PLAUSIBLE_DIAGONAL: tuple[float, float] = (0.01, 1.5)
"""Bounding-box diagonal (m) of a plausible household object, both ends included."""

TYPICAL_DIAGONAL = 0.2
"""Diagonal (m) of a typical household object; breaks the tie between cm and mm."""

AUTO_CANDIDATES: tuple[str, ...] = ("cm", "mm")
"""Units ``auto`` may fall back to (with a warning) when metres are implausible."""


@dataclass(frozen=True)
class UnitsResult:
    """How an object's coordinates were read.

    Attributes
    ----------
    unit : str
        The unit taken (``"m"``, ``"cm"``, ``"mm"`` or ``"in"``).
    factor : float
        Metres per input unit: multiply the input coordinates by it.
    requested : str
        The ``units`` option (``"auto"`` or the explicit unit).
    diagonal_input : float
        Bounding-box diagonal in the input's own numbers.
    diagonal_m : float
        The same diagonal in metres after conversion.
    warning : str or None
        Set when ``auto`` chose a unit other than metres.
    """

    unit: str
    factor: float
    requested: str
    diagonal_input: float
    diagonal_m: float
    warning: str | None = None

    @property
    def scaled(self) -> bool:
        """True when the coordinates are multiplied by something other than 1."""
        return self.factor != 1.0

    def to_json(self) -> dict[str, object]:
        return {"unit": self.unit, "factor": self.factor, "requested": self.requested,
                "diagonal_input": self.diagonal_input, "diagonal_m": self.diagonal_m,
                "warning": self.warning}


def bbox_diagonal(points: np.ndarray) -> float:
    """Diagonal of the axis-aligned bounding box of ``points (n, 3)``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise MeshError("no points to measure", reason="empty")
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


def plausible(diagonal_m: float) -> bool:
    """True when a diagonal in metres lies in :data:`PLAUSIBLE_DIAGONAL`."""
    lo, hi = PLAUSIBLE_DIAGONAL
    return bool(lo <= diagonal_m <= hi)


def _implausible(diagonal: float, how: str) -> MeshError:
    lo, hi = PLAUSIBLE_DIAGONAL
    return MeshError(
        f"implausible object size: bounding-box diagonal {diagonal:.4g} in the file's units "
        f"{how}; a graspable object measures {lo:g} m to {hi:g} m (pass units=m|cm|mm|in)",
        reason="implausible_size",
    )


def resolve_units(diagonal: float, units: str = "auto") -> UnitsResult:
    """Choose the unit for an object whose bounding-box diagonal is ``diagonal``.

    Parameters
    ----------
    diagonal : float
        Bounding-box diagonal in the input's own numbers (see :func:`bbox_diagonal`).
    units : {"auto", "m", "cm", "mm", "in"}
        ``auto`` applies the table in the module docstring; an explicit unit converts.

    Raises
    ------
    MeshError
        ``implausible_size`` when no accepted reading gives a plausible size;
        ``invalid_units`` for an unknown ``units``.
    """
    if units not in UNITS_MODES:
        raise MeshError(f"units must be one of {', '.join(UNITS_MODES)}; got {units!r}",
                        reason="invalid_units")
    d = float(diagonal)
    if not math.isfinite(d) or d <= 0:
        raise _implausible(d, "(not a positive finite size)")
    if units != "auto":
        f = UNIT_FACTORS[units]
        if not plausible(d * f):
            raise _implausible(d, f"is {d * f:.4g} m when read as {UNIT_NAMES[units]}")
        return UnitsResult(units, f, units, d, d * f)
    if plausible(d):
        return UnitsResult("m", 1.0, "auto", d, d)
    options = [u for u in AUTO_CANDIDATES if plausible(d * UNIT_FACTORS[u])]
    if not options:
        raise _implausible(d, "is implausible in metres, centimetres and millimetres")
    unit = min(options, key=lambda u: abs(math.log(d * UNIT_FACTORS[u] / TYPICAL_DIAGONAL)))
    dm = d * UNIT_FACTORS[unit]
    warning = (f"coordinates read as {UNIT_NAMES[unit]}: the bounding-box diagonal {d:.4g} "
               f"would be a {d:.4g} m object in metres; scaled to {dm:.4g} m "
               f"(pass units=m to refuse the guess)")
    return UnitsResult(unit, UNIT_FACTORS[unit], "auto", d, dm, warning)


def apply_units(mesh: Mesh, units: str = "auto") -> tuple[Mesh, UnitsResult]:
    """``mesh`` converted to metres, and how it was read.

    The scaling is about the origin (a unit conversion, not a normalisation). The mesh is
    returned unchanged (the same object) when the factor is 1.

    Raises
    ------
    MeshError
        See :func:`resolve_units`.
    """
    result = resolve_units(bbox_diagonal(mesh.vertices), units)
    if not result.scaled:
        return mesh, result
    s = np.diag([result.factor, result.factor, result.factor, 1.0])
    return mesh.transformed(s), result


def apply_units_points(points: np.ndarray, units: str = "auto") -> tuple[np.ndarray, UnitsResult]:
    """Points ``(n, 3)`` converted to metres (for point clouds), and how they were read."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    result = resolve_units(bbox_diagonal(p), units)
    return (p * result.factor if result.scaled else p), result
