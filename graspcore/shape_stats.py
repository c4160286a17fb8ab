"""What the spherical-harmonic descriptor throws away: absolute size, proportions, and surface
shape distributions (Osada, Funkhouser, Chazelle & Dobkin 2002).

The SH descriptor (:mod:`graspcore.descriptor`) is normalised for scale, so an 8 cm cup and a
25 cm pitcher look alike to it; a gripper cares. :func:`compute_shape_stats` measures, on the mesh
as stored (metres):

``extents``
    The surface's extents along its principal axes (eigenvectors of the exact area-weighted
    second-moment matrix of the surface), sorted longest first, in metres. Invariant to rotation
    and translation, proportional to scale.
``shell``
    ``log(area / convex-hull area)``: about 0 for a solid convex object (a can, a ball), about
    ``log 2`` for a thin open vessel whose inside is surface too (a cup, a bowl: 0.25-0.47 on the
    real meshes), negative for thin curved or elongated solids whose hull spans empty space (a
    banana -0.26, a hammer -0.6). Invariant to rotation, translation and scale.
``d2``, ``a3``, ``d1``
    Osada's shape distributions, as normalised histograms (sum 1) of ``BINS`` bins:
    D2 = distance between two random surface points, divided by the mean of those distances
    (range ``[0, D2_RANGE]``); A3 = angle at the middle of three random surface points
    (range ``[0, pi]``); D1 = distance of a random surface point from the area centroid, divided
    by its mean (range ``[0, D1_RANGE]``). Invariant to rotation, translation and scale, up to
    the sampling noise of :data:`POINTS` seeded area-weighted samples.

Distances between two :class:`ShapeStats` (each a function below) are what
:mod:`graspcore.rerank` combines with the SH distance. The whole record is one float32 vector of
:data:`STATS_DIM` values (:meth:`ShapeStats.vector`, :meth:`ShapeStats.from_vector`) so that it can
be stored beside the SH descriptor, keyed by :data:`STATS_VERSION`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.spatial

from graspcore.descriptor import surface_moments
from graspcore.errors import GraspError, MeshError
from graspcore.mesh import Mesh
from graspcore.typed import Float32Array, FloatArray, readonly

BINS = 32
"""Histogram bins of each shape distribution."""
POINTS = 1024
"""Area-weighted random surface samples behind each distribution (all pairs are used for D2)."""
TRIPLES = 50_000
"""Random triples of those samples behind A3."""
D2_RANGE = 3.0
"""D2 histogram range, in units of the mean pairwise distance (larger values go in the last bin)."""
D1_RANGE = 3.0
"""D1 histogram range, in units of the mean distance from the centroid."""
SEED = 0
"""Default seed of the surface sampling (the record is a deterministic function of mesh, seed)."""

STATS_VERSION = (f"stats-1:bins{BINS}:points{POINTS}:triples{TRIPLES}"
                 f":d2r{D2_RANGE:g}:d1r{D1_RANGE:g}")
"""Version of :func:`compute_shape_stats`; stored records with another version are stale."""

STATS_DIM = 3 + 1 + 3 * BINS
"""Length of :meth:`ShapeStats.vector`: extents, shell, then the D2, A3 and D1 histograms."""


@dataclass(frozen=True)
class ShapeStats:
    """Size, proportion and shape-distribution features of one mesh.

    Attributes
    ----------
    extents : (3,) float64, read-only
        Principal-axis extents in metres, longest first (all > 0).
    shell : float
        ``log(surface area / convex-hull area)``.
    d2, a3, d1 : (BINS,) float64, read-only
        Normalised histograms (each sums to 1).
    version : str
        :data:`STATS_VERSION` of the code that computed it.
    """

    extents: FloatArray
    shell: float
    d2: FloatArray
    a3: FloatArray
    d1: FloatArray
    version: str = STATS_VERSION

    def __post_init__(self) -> None:
        e = np.array(self.extents, dtype=np.float64).reshape(-1)
        if e.shape != (3,) or not np.all(np.isfinite(e)) or not np.all(e > 0):
            raise GraspError(f"extents must be 3 positive finite values, got {e!r}",
                             reason="invalid_stats")
        object.__setattr__(self, "extents", readonly(e))
        for name in ("d2", "a3", "d1"):
            h = np.array(getattr(self, name), dtype=np.float64).reshape(-1)
            if h.shape != (BINS,) or not np.all(np.isfinite(h)) or np.any(h < 0):
                raise GraspError(f"{name} must be {BINS} non-negative finite values",
                                 reason="invalid_stats")
            object.__setattr__(self, name, readonly(h))
        if not np.isfinite(self.shell):
            raise GraspError("shell must be finite", reason="invalid_stats")
        object.__setattr__(self, "shell", float(self.shell))

    @property
    def proportions(self) -> FloatArray:
        """(2,) ``log(e2 / e1), log(e3 / e1)``: the scale-free part of :attr:`extents`."""
        le = np.log(self.extents)
        return readonly(le[1:] - le[0])

    @property
    def vector(self) -> Float32Array:
        """(STATS_DIM,) float32: extents, shell, d2, a3, d1 (for storage as a blob)."""
        v = np.concatenate([self.extents, [self.shell], self.d2, self.a3, self.d1])
        return readonly(v.astype(np.float32))

    @classmethod
    def from_vector(cls, vector: np.ndarray, *, version: str = STATS_VERSION) -> ShapeStats:
        """Rebuild a record from :attr:`vector` (e.g. a stored float32 blob)."""
        v = np.asarray(vector, dtype=np.float64).reshape(-1)
        if v.size != STATS_DIM:
            raise GraspError(f"vector must have {STATS_DIM} values, got {v.size}",
                             reason="invalid_stats")
        b = 4
        return cls(extents=v[:3], shell=float(v[3]), d2=v[b:b + BINS],
                   a3=v[b + BINS:b + 2 * BINS], d1=v[b + 2 * BINS:], version=version)


def principal_extents(vertices: np.ndarray, faces: np.ndarray) -> FloatArray:
    """Extents of a surface along its principal axes, longest first.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    (3,) float64
        ``max - min`` of the vertices projected on the eigenvectors of the area-weighted
        second-moment matrix of the surface about its area centroid (exact triangle integrals,
        so independent of the tessellation), sorted in decreasing order.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    c, _ = surface_moments(v, f)
    p = v - c
    t = p[f]  # (m, 3, 3)
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    s = t.sum(axis=1)
    # integral of x x^T over a triangle / area = (sum_i p_i p_i^T + s s^T) / 12
    second = (np.einsum("mki,mkj->mij", t, t) + np.einsum("mi,mj->mij", s, s)) / 12.0
    cov = np.einsum("m,mij->ij", area, second) / area.sum()
    _, vec = np.linalg.eigh(cov)
    proj = p @ vec
    ext = np.sort(proj.max(axis=0) - proj.min(axis=0))[::-1]
    return readonly(np.maximum(ext, 1e-12))


def _surface_points(mesh: Mesh, n: int, rng: np.random.Generator) -> FloatArray:
    tri = mesh.vertices[mesh.faces]
    w = mesh.face_areas
    face = rng.choice(len(tri), size=n, p=w / w.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def _histogram(x: np.ndarray, top: float) -> FloatArray:
    h, _ = np.histogram(np.minimum(x, top * (1 - 1e-9)), bins=BINS, range=(0.0, top))
    h = h.astype(np.float64)
    return h / max(h.sum(), 1.0)


def compute_shape_stats(mesh: Mesh, *, seed: int = SEED) -> ShapeStats:
    """Size, proportion and shape-distribution features of ``mesh`` (see the module docstring).

    Parameters
    ----------
    mesh : Mesh
        In metres.
    seed : int
        Seed of the surface sampling behind the distributions.

    Returns
    -------
    ShapeStats
    """
    if not isinstance(mesh, Mesh):
        raise GraspError(f"mesh must be a graspcore Mesh, got {type(mesh).__name__}",
                         reason="invalid_mesh")
    if not mesh.area > 0:
        raise MeshError("the mesh has no surface area", reason="zero_area")
    rng = np.random.default_rng(seed)
    extents = principal_extents(mesh.vertices, mesh.faces)
    try:
        # joggled ("QJ"): qhull's default merging of nearly coplanar facets is superquadratic
        # on degenerate input (24,000 cocircular vertices: 40 s); joggling is O(n log n) and
        # moves the area by < 1e-10 relative (no float32 feature changed on 61 meshes)
        hull_area = float(scipy.spatial.ConvexHull(mesh.vertices, qhull_options="QJ").area)
    except Exception:  # qhull fails on flat input: a flat surface is its own hull
        hull_area = mesh.area
    shell = float(np.log(mesh.area / max(hull_area, 1e-300)))

    p = _surface_points(mesh, POINTS, rng)
    d = scipy.spatial.distance.pdist(p)  # every pair once (the triu order)
    d2 = _histogram(d / max(d.mean(), 1e-300), D2_RANGE)

    tri = rng.integers(0, POINTS, size=(TRIPLES, 3))
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    a, b = p[tri[:, 0]] - p[tri[:, 1]], p[tri[:, 2]] - p[tri[:, 1]]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    ok = (na > 0) & (nb > 0)
    cos = np.einsum("ij,ij->i", a[ok], b[ok]) / (na[ok] * nb[ok])
    a3 = _histogram(np.arccos(np.clip(cos, -1.0, 1.0)), float(np.pi))

    r = np.linalg.norm(p - mesh.area_centroid, axis=1)
    d1 = _histogram(r / max(r.mean(), 1e-300), D1_RANGE)
    return ShapeStats(extents=extents, shell=shell, d2=d2, a3=a3, d1=d1)


# -- distances (what graspcore.rerank combines) ---------------------------------------------
def size_distance(a: ShapeStats, b: ShapeStats) -> float:
    """Mean ``|log e_a - log e_b|`` over the three principal extents (0.1 = about 10 % larger)."""
    return float(np.abs(np.log(a.extents) - np.log(b.extents)).mean())


def proportion_distance(a: ShapeStats, b: ShapeStats) -> float:
    """Mean ``|difference|`` of the two log aspect ratios (scale free)."""
    return float(np.abs(a.proportions - b.proportions).mean())


def shell_distance(a: ShapeStats, b: ShapeStats) -> float:
    """``|shell_a - shell_b|`` (solid vs hollow)."""
    return abs(a.shell - b.shell)


def histogram_distance(a: np.ndarray, b: np.ndarray) -> float:
    """L1 distance of two normalised histograms, in [0, 2] (Osada et al.'s best-performing norm
    for D2 was a pdf L1 norm)."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).sum())
