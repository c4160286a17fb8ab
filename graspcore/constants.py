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


@dataclass(frozen=True)
class WorkLimits:
    """Caps on the work one request may cause, independent of the mesh's geometry.

    The intake limits (:class:`MeshLimits`) bound the input's size; these bound what the stages
    derive from it, which can otherwise grow with the geometry (surface area per voxel, edge
    lengths, vertex degrees) rather than with the size of the file. Every cap is far above what
    real objects need (the largest of the project's meshes is named beside each), so results for
    them are unchanged; beyond a cap a stage either degrades deterministically (and says so in
    its diagnostics) or refuses with ``GraspError(reason="too_complex")`` naming the limit.
    """

    descriptor_samples: int = 4_000_000
    """Most surface samples the descriptor rasterises (a hat with slivers needs 1.2 million);
    beyond, the lattice step grows by sqrt(2) until the count fits."""
    sample_chunk: int = 1 << 19
    """Surface samples generated and binned at once (bounds the rasteriser's memory)."""
    refine_added_faces: int = 250_000
    """Most faces :func:`graspcore.pipeline.refine_mesh` may add, by its upper-bound estimate
    (a coarse hat model: 175,000); beyond, the target edge length doubles until it fits."""
    search_options: int = 64
    """Most moves per contact in a hill-climbing round (a search-graph node has about 6 to 20
    neighbours); beyond, the nearest ones are kept."""
    neighbour_chunk: int = 4096
    """Neighbour grasps evaluated at once in hill climbing (bounds the quality batch's memory)."""
    mesh_parts: int = 1000
    """Most disconnected parts a mesh may have for geodesic features (correspondence)."""
    silhouette_tests: int = 64_000_000
    """Most pixel-centre tests the retrieval silhouettes may make over all their views
    (:func:`graspcore.silhouette.raster_work`, counted before rasterising; about 1 s). An
    ordinary surface needs a few times its projected area, 0.04-0.9 million on the project's
    real and generated meshes, 7.2 million on a coarse hat with slivers; a surface folded over
    itself needs up to 40,960 a triangle. Beyond, ``too_complex``."""
    spectral_nodes: int = 5000
    """Most nodes of the coarse copy the spectral refinement's eigensolve runs on
    (:mod:`graspcore.spectral`; the default is 2000: about 0.2 s for 30 eigenpairs)."""
    spectral_eigenpairs: int = 120
    """Most Laplace-Beltrami eigenpairs the spectral refinement may ask for (default 30)."""
    raster_chunk: int = 1 << 18
    """Pixel-centre tests the silhouette rasteriser makes at once (bounds its memory)."""


TOL = Tolerances()
GRASP = GraspDefaults()
LIMITS = MeshLimits()
WORK = WorkLimits()
