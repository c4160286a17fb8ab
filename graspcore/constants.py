"""Numeric conventions and tolerances (DESIGN.md section 3), in one frozen place."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    """Geometric tolerances, in metres unless stated."""

    merge_digits: int = 10
    """Decimal digits used when merging duplicate vertices."""
    zero_area: float = 1e-14
    """Faces with less area than this (m^2) are degenerate; a mesh with less total area is empty."""
    hull: float = 1e-10
    """Distances below this in the (dimensionless) wrench space count as zero."""
    hash_digits: int = 7
    """Vertex coordinates are rounded to this many decimals (0.1 um) before hashing."""


@dataclass(frozen=True)
class GraspDefaults:
    """Grasp-quality conventions (thesis ch. 4 and section 1.1)."""

    friction: float = 0.8
    cone_edges: int = 8
    good_epsilon: float = 0.01
    """A grasp is *good* when its L1 quality exceeds this (thesis ch. 7)."""
    torsion: float = 2.0 / 3.0 * 0.8 * 0.005
    """Soft-finger torsional coefficient gamma (m): 2/3 mu a for a 5 mm contact patch."""


@dataclass(frozen=True)
class MeshLimits:
    """Intake limits; the service overrides them from its settings."""

    max_faces: int = 500_000
    max_vertices: int = 1_500_000
    max_bytes: int = 50 * 1024 * 1024


TOL = Tolerances()
GRASP = GraspDefaults()
LIMITS = MeshLimits()
