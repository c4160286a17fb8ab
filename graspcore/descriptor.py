"""Rotation-invariant spherical-harmonic shape descriptor (Kazhdan, Funkhouser & Rusinkiewicz 2003).

The defaults follow the reference implementation (Kazhdan's public ShapeSPH ``ShapeDescriptor``):

1. Move the area-weighted surface centroid to the origin and scale so that twice the RMS distance of
   the surface from the centroid equals the grid's half-width (32 voxels). Surface beyond that
   radius falls outside the grid and is dropped, as in the reference; the fraction dropped is
   reported as :attr:`ShapeDescriptor.clipped_fraction`.
2. Rasterise the surface into a 64^3 occupancy grid. A voxel ``i`` covers ``[i - 1/2, i + 1/2)``
   in grid coordinates and the centroid sits at grid coordinate 32. Each triangle is sampled on a
   barycentric lattice no coarser than :data:`SAMPLE_STEP` voxels, so the occupied set is that of
   the surface, not of its tessellation (a finer re-meshing of the same surface changes a few
   boundary voxels only). The samples are binned in chunks, and a surface that would need more
   than ``WORK.descriptor_samples`` of them (one folded over itself thousands of times inside the
   grid: thousands of triangles sharing an edge) is sampled with a coarser step instead
   (:func:`sample_step`), so memory and time are bounded by the mesh's size, not its geometry.
3. Take the Gaussian of the Euclidean distance transform, ``exp(-d^2 / (2 sigma^2))`` with
   ``sigma = sqrt(8)`` voxels. With ``distance="voxel"`` (the reference), ``d`` is the distance
   from each voxel centre to the nearest occupied voxel centre. With ``distance="subvoxel"`` (the
   default), the transform still picks the nearest occupied voxel, but ``d`` is measured to the
   mean of the surface samples inside it, so the surface is not snapped to the lattice.
4. Sample 32 concentric spheres of radius ``i + 0.5`` voxels (``i = 0..31``) around the grid centre
   on a 64 x 64 equiangular (Driscoll-Healy) grid by trilinear interpolation (zero outside the
   grid), each sphere weighted by ``sqrt(4 pi r^2)``.
5. Take each sphere's spherical-harmonic transform (orthonormal harmonics, FFT in longitude,
   associated Legendre functions with Driscoll-Healy quadrature weights in colatitude) and keep,
   for bands ``l = 0..15``, the norm of the band ``sqrt(sum_m |a_lm|^2)`` -- invariant to rotation.
6. Scale the 32 x 16 result to unit L2 norm. Descriptors are compared with the L2 distance.

Differences from the reference executable: (a) as the issue specifies, the signature is the plain
band norms (the reference's default replaces bands 0 and 2 by a "constant and quadratic" split,
17 values per radius; ``--noCQ`` gives the band norms used here), normalised over the 16 bands kept
(the reference normalises over all 32 bands before truncating); (b) the default ``"subvoxel"``
distance of stage 3 (``distance="voxel"`` is the reference's). Both modes give the reference's
values in kind (sphere, box, cuboid; tests/graspcore/test_descriptor.py); the sub-voxel distance
changes several times less under rotation of flat-faced shapes (bench/results/retrieval.md).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from types import MappingProxyType

import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.special

from graspcore.constants import WORK
from graspcore.errors import GraspError, MeshError, invalid_parameter, wrong_type
from graspcore.mesh import Mesh
from graspcore.typed import Float32Array, FloatArray, IntArray, readonly

GRID = 64
"""Voxel grid resolution (voxels per side)."""
RADII = 32
"""Number of concentric spheres; sphere ``i`` has radius ``i + 0.5`` voxels."""
BANDS = 16
"""Spherical-harmonic bands kept, ``l = 0 .. BANDS - 1``."""
SPHERE_GRID = 64
"""Samples per sphere in colatitude and in longitude (bandwidth ``SPHERE_GRID // 2``)."""
SIGMA = float(np.sqrt(8.0))
"""Fall-off of the Gaussian distance transform, in voxels."""
MOMENT_SCALE = 2.0
"""``MOMENT_SCALE * RMS radius`` of the surface maps to the grid's half-width."""
SAMPLE_STEP = 0.5
"""Largest spacing (voxels) of the surface samples used to rasterise a triangle."""


def descriptor_version(distance: str = "subvoxel") -> str:
    """Version string of descriptors computed with the given stage-3 ``distance`` mode."""
    return (f"sph-1:grid{GRID}:radii{RADII}:bands{BANDS}:sphere{SPHERE_GRID}:sigma{SIGMA:.4f}"
            f":moment{MOMENT_SCALE:g}:step{SAMPLE_STEP:g}:{distance}:unit-l2")


DESCRIPTOR_VERSION = descriptor_version()
"""Version of the default descriptor; changes whenever a parameter or the algorithm changes
(cached descriptors are then stale)."""

DIM = RADII * BANDS
"""Length of :attr:`ShapeDescriptor.vector` (512)."""


@dataclass(frozen=True)
class ShapeDescriptor:
    """A rotation-invariant spherical-harmonic shape descriptor.

    Attributes
    ----------
    values : (32, 16) float32, read-only
        Norm of each spherical-harmonic band (columns, ``l = 0..15``) of each concentric sphere
        (rows, radius ``i + 0.5`` voxels); unit L2 norm overall.
    seconds : float
        Wall time to compute it.
    version : str
        :data:`DESCRIPTOR_VERSION` of the code that computed it.
    occupied_voxels : int
        Number of occupied voxels of the rasterised surface (diagnostic).
    clipped_fraction : float
        Fraction of the surface samples that fell outside the grid (beyond ``MOMENT_SCALE`` times
        the RMS radius) and were dropped (diagnostic; 0 for compact shapes).
    sample_step : float
        Lattice step of the rasterisation in voxels (diagnostic): :data:`SAMPLE_STEP`, larger
        only for surfaces that would need more than ``WORK.descriptor_samples`` samples.
    timings : Mapping[str, float]
        Seconds per stage: ``rasterise``, ``distance``, ``spheres``, ``harmonics``.
    """

    values: Float32Array
    seconds: float = 0.0
    version: str = DESCRIPTOR_VERSION
    occupied_voxels: int = 0
    clipped_fraction: float = 0.0
    timings: Mapping[str, float] = field(default_factory=dict)
    sample_step: float = SAMPLE_STEP

    def __post_init__(self) -> None:
        v = np.array(self.values, dtype=np.float32)
        if v.shape != (RADII, BANDS):
            raise GraspError(f"values must have shape ({RADII}, {BANDS}), got {v.shape}",
                             reason="invalid_descriptor")
        if not np.all(np.isfinite(v)):
            raise GraspError("values must be finite", reason="invalid_descriptor")
        object.__setattr__(self, "values", readonly(v))
        object.__setattr__(self, "timings", MappingProxyType(dict(self.timings)))

    @property
    def vector(self) -> Float32Array:
        """(512,) float32 read-only flattened :attr:`values` (radius-major)."""
        return readonly(self.values.reshape(-1))

    def distance(self, other: ShapeDescriptor) -> float:
        """L2 distance to another descriptor (0 = identical; at most sqrt(2), the values being
        non-negative with unit norm)."""
        if not isinstance(other, ShapeDescriptor):
            raise wrong_type("other", "a ShapeDescriptor", other)
        d = self.values.astype(np.float64) - other.values.astype(np.float64)
        return float(np.sqrt(np.sum(d * d)))

    @classmethod
    def from_vector(cls, vector: np.ndarray, *, version: str = DESCRIPTOR_VERSION
                    ) -> ShapeDescriptor:
        """Rebuild a descriptor from a stored (512,) vector (e.g. a float32 blob)."""
        v = np.asarray(vector, dtype=np.float32).reshape(-1)
        if v.size != DIM:
            raise GraspError(f"vector must have {DIM} values, got {v.size}",
                             reason="invalid_descriptor")
        return cls(values=v.reshape(RADII, BANDS), version=version)


# -- stage 1 and 2: normalise and rasterise ---------------------------------------------------
def surface_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[FloatArray, float]:
    """Area-weighted centroid and RMS distance of a triangle surface from it (exact integrals).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    centroid : (3,) float64
    rms : float
        ``sqrt(integral |x - centroid|^2 dA / area)``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    shift = v.mean(axis=0)  # work near the origin: no cancellation in E|x|^2 - |c|^2
    v = v - shift
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    cross = np.cross(e1, e2)
    area = 0.5 * np.sqrt(np.einsum("ij,ij->i", cross, cross))
    total = area.sum()
    if not total > 0:
        raise MeshError("the mesh has no surface area", reason="zero_area")
    tsum = p0 + p1 + p2
    # einsum, not BLAS: a multithreaded OpenBLAS call stalls ~20 ms on a loaded machine
    centroid = np.einsum("i,ij->j", area, tsum) / (3.0 * total)
    # mean of |x|^2 over a triangle abc = (|a|^2 + |b|^2 + |c|^2 + |a + b + c|^2) / 12
    sq = np.einsum("ij,ij->i", v, v)
    second = (sq[f].sum(axis=1) + np.einsum("ij,ij->i", tsum, tsum)) / 12.0
    var = np.einsum("i,i->", area, second) / total - np.einsum("i,i->", centroid, centroid)
    return centroid + shift, float(np.sqrt(max(var, 0.0)))


@lru_cache(maxsize=256)
def _lattice(n: int) -> FloatArray:
    """(p, 3) barycentric coordinates of a triangle lattice with ``n`` steps per edge, corners
    excluded (``n >= 2``)."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    i, j = i[keep], j[keep]
    w = np.stack([n - i - j, i, j], axis=1)
    w = w[w.max(axis=1) < n]  # the corners are the mesh's vertices, sampled once each
    return readonly(w.astype(np.float64) / n)


def _lattice_steps(v: np.ndarray, f: np.ndarray, step: float) -> IntArray:
    """(m,) lattice steps per triangle: ``ceil(longest edge / step)``."""
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    longest = np.maximum(np.maximum(np.einsum("ij,ij->i", p1 - p0, p1 - p0),
                                    np.einsum("ij,ij->i", p2 - p1, p2 - p1)),
                         np.einsum("ij,ij->i", p0 - p2, p0 - p2))
    return np.ceil(np.sqrt(longest) / step).astype(np.int64)


def surface_sample_count(vertices: np.ndarray, faces: np.ndarray, step: float) -> int:
    """How many points :func:`surface_samples` returns, without making them (O(m) memory)."""
    if not step > 0:
        raise ValueError(f"step must be positive, got {step}")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = _lattice_steps(v, f, step)
    n = n[n >= 2]
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    # a lattice of n steps has (n + 1)(n + 2) / 2 points, 3 of them corners
    return int(np.count_nonzero(used)) + int(((n + 1) * (n + 2) // 2 - 3).sum())


def _surface_sample_chunks(v: np.ndarray, f: np.ndarray, step: float,
                           chunk: int) -> Iterator[FloatArray]:
    """The points of :func:`surface_samples`, in its order, as arrays of at most about
    ``chunk`` points (a single triangle's lattice may exceed it)."""
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    corners = np.flatnonzero(used)
    for lo in range(0, len(corners), chunk):
        yield v[corners[lo : lo + chunk]]
    n = _lattice_steps(v, f, step)
    big = np.flatnonzero(n >= 2)
    if not len(big):
        return
    order = big[np.argsort(n[big], kind="stable")]
    n_sorted = n[order]
    cuts = np.flatnonzero(np.diff(n_sorted)) + 1
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(order)], strict=True):
        w = _lattice(int(n_sorted[lo]))
        per = max(1, chunk // len(w))  # triangles per chunk
        for a in range(lo, hi, per):
            ids = order[a : min(a + per, hi)]
            tri = np.stack([v[f[ids, 0]], v[f[ids, 1]], v[f[ids, 2]]], axis=1)
            yield np.einsum("pk,gkd->gpd", w, tri).reshape(-1, 3)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, step: float) -> FloatArray:
    """Points on a triangle surface, no farther than ``step`` apart along any triangle.

    Parameters
    ----------
    vertices : (n, 3) float
        Vertex positions (in the units of ``step``).
    faces : (m, 3) int
    step : float
        Largest spacing between neighbouring samples along an edge direction.

    Returns
    -------
    (p, 3) float64
        Every vertex used by a face (once), then, for each triangle with an edge longer than
        ``step``, the non-corner points of a barycentric lattice of ``ceil(edge / step)`` steps
        (``p`` = :func:`surface_sample_count`; :func:`rasterise` bins them in chunks instead).
    """
    if not step > 0:
        raise invalid_parameter("step", "positive", step)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return np.concatenate(list(_surface_sample_chunks(v, f, step, 1 << 62)), axis=0)


def sample_step(vertices: np.ndarray, faces: np.ndarray, step: float = SAMPLE_STEP,
                max_samples: int = WORK.descriptor_samples) -> tuple[float, int]:
    """The lattice step the rasteriser uses: ``step``, or, when that would make more than
    ``max_samples`` points (a surface folded over itself many times inside the grid, e.g.
    thousands of triangles sharing one edge), ``step * sqrt(2)^k`` for the smallest ``k`` that
    fits. Returns the step and its sample count."""
    count = surface_sample_count(vertices, faces, step)
    while count > max_samples:
        step *= float(np.sqrt(2.0))
        count = surface_sample_count(vertices, faces, step)
    return step, count


@dataclass(frozen=True)
class Rasterisation:
    """The surface of a mesh in the normalised 64^3 grid (stages 1 and 2).

    Attributes
    ----------
    occupied : (64, 64, 64) bool
        True where the surface passes through the voxel (a voxel ``i`` covers
        ``[i - 1/2, i + 1/2)``); the surface centroid is at grid coordinate (32, 32, 32) and
        ``MOMENT_SCALE`` RMS radii span 32 voxels.
    anchors : (64, 64, 64, 3) float32
        For each occupied voxel, the mean of the surface samples inside it (a point on or very
        near the surface, in grid coordinates); undefined (0) elsewhere.
    clipped_fraction : float
        Fraction of the surface samples that fell outside the grid (dropped).
    sample_step : float
        Lattice step used (voxels): :data:`SAMPLE_STEP`, larger only past
        ``WORK.descriptor_samples`` (see :func:`sample_step`).
    samples : int
        Surface samples binned.
    """

    occupied: np.ndarray
    anchors: np.ndarray
    clipped_fraction: float
    sample_step: float = SAMPLE_STEP
    samples: int = 0


def rasterise(mesh: Mesh, *, max_samples: int = WORK.descriptor_samples) -> Rasterisation:
    """Normalise the mesh into the grid and rasterise its surface (stages 1 and 2).

    Memory is bounded whatever the geometry: the surface samples are made and binned in chunks
    of ``WORK.sample_chunk`` points, and there are at most ``max_samples`` of them (see
    :func:`sample_step`).
    """
    centroid, rms = surface_moments(mesh.vertices, mesh.faces)
    if not rms > 0:
        raise MeshError("the surface has zero extent", reason="zero_area")
    half = GRID / 2
    scale = half / (MOMENT_SCALE * rms)
    v = (mesh.vertices - centroid) * scale + half
    f = np.asarray(mesh.faces, dtype=np.int64)
    step, total = sample_step(v, f, SAMPLE_STEP, max_samples)
    count = np.zeros(GRID**3, dtype=np.int64)
    sums = np.zeros((3, GRID**3))
    kept = 0
    for pts in _surface_sample_chunks(v, f, step, WORK.sample_chunk):
        idx = np.floor(pts + 0.5).astype(np.int64)
        inside = ((idx >= 0) & (idx < GRID)).all(axis=1)
        idx, pts = idx[inside], pts[inside]
        kept += len(idx)
        flat = (idx[:, 0] * GRID + idx[:, 1]) * GRID + idx[:, 2]
        count += np.bincount(flat, minlength=GRID**3)
        for k in range(3):
            sums[k] += np.bincount(flat, weights=pts[:, k], minlength=GRID**3)
    cells = np.flatnonzero(count)
    occupied = np.zeros(GRID**3, dtype=bool)
    occupied[cells] = True
    anchors = np.zeros((GRID**3, 3), dtype=np.float32)
    for k in range(3):
        anchors[cells, k] = sums[k, cells] / count[cells]
    return Rasterisation(
        occupied=readonly(occupied.reshape(GRID, GRID, GRID)),
        anchors=readonly(anchors.reshape(GRID, GRID, GRID, 3)),
        clipped_fraction=float(1.0 - kept / max(total, 1)),
        sample_step=step,
        samples=total,
    )


# -- stage 3: Gaussian distance transform ------------------------------------------------------
DISTANCES = ("subvoxel", "voxel")
"""How the distance ``d`` to the rasterised surface is measured (see :func:`gaussian_edt`)."""


@lru_cache(maxsize=2)
def _voxel_centres(r: int) -> np.ndarray:
    """(r^3, 3) float32 grid coordinates of the voxel centres, in flat (C) order."""
    return readonly(np.indices((r, r, r), dtype=np.float32).reshape(3, -1).T.copy())


def gaussian_edt(raster: Rasterisation, sigma: float = SIGMA,
                 distance: str = "subvoxel") -> FloatArray:
    """``exp(-d^2 / (2 sigma^2))`` of the distance ``d`` (voxels) to the rasterised surface.

    Parameters
    ----------
    raster : Rasterisation
    sigma : float
        Fall-off in voxels.
    distance : {"subvoxel", "voxel"}
        ``"voxel"`` (the reference implementation): ``d`` is the Euclidean distance transform of
        the occupancy grid, the distance from the voxel centre to the nearest occupied voxel
        *centre* (0 on the surface voxels). ``"subvoxel"`` (default): the same transform picks
        the nearest occupied voxel, and ``d`` is the distance to that voxel's surface anchor
        instead of its centre. The rasterised surface is then no longer snapped to the lattice,
        which cuts the descriptor's change under rotation several times on flat-faced shapes
        (see bench/results/retrieval.md).

    Returns
    -------
    (r, r, r) float64
        Largest (1 or nearly) on the surface, decaying away from it; all 0 for an empty grid.
    """
    if distance not in DISTANCES:
        raise invalid_parameter("distance", f"one of {DISTANCES}", distance)
    if not sigma > 0:
        raise invalid_parameter("sigma", "positive", sigma)
    occ = raster.occupied
    if not np.any(occ):
        return np.zeros(occ.shape)
    r = occ.shape[0]
    ind = scipy.ndimage.distance_transform_edt(~occ, return_distances=False, return_indices=True)
    nearest = ((ind[0] * r + ind[1]) * r + ind[2]).reshape(-1)  # nearest occupied voxel
    centres = _voxel_centres(r)
    target = centres[nearest] if distance == "voxel" else raster.anchors.reshape(-1, 3)[nearest]
    diff = target - centres
    d2 = np.einsum("ij,ij->i", diff, diff).astype(np.float64).reshape(occ.shape)
    return np.exp(-d2 / (2.0 * sigma * sigma))


# -- stages 4 and 5: spheres and their harmonic transform --------------------------------------
@lru_cache(maxsize=4)
def sphere_grid(n: int) -> tuple[FloatArray, FloatArray]:
    """Driscoll-Healy equiangular grid with ``n`` samples in colatitude and longitude.

    Returns
    -------
    theta : (n,) float64
        Colatitudes ``pi (2 j + 1) / (2 n)``.
    phi : (n,) float64
        Longitudes ``2 pi k / n``.
    """
    j = np.arange(n)
    return readonly(np.pi * (2 * j + 1) / (2 * n)), readonly(2 * np.pi * j / n)


@lru_cache(maxsize=4)
def quadrature_weights(n: int) -> FloatArray:
    """(n,) Driscoll-Healy colatitude weights: ``sum_j w_j g(theta_j) = int_0^pi g sin(theta)``.

    Exact for ``g(theta) = P(cos theta)`` with ``P`` a polynomial of degree below ``n``
    (bandwidth ``b = n / 2``).
    """
    if n % 2:
        raise invalid_parameter("n", "even", n)
    b = n // 2
    theta, _ = sphere_grid(n)
    k = np.arange(b)
    s = np.sin(np.outer(2 * np.arange(n) + 1, 2 * k + 1) * np.pi / (4 * b)) / (2 * k + 1)
    return readonly((2.0 / b) * np.sin(theta) * s.sum(axis=1))


@lru_cache(maxsize=4)
def _harmonic_basis(n: int, bands: int) -> np.ndarray:
    """(n, bands, bands) weighted Legendre basis ``w_j N_lm P_l^m(cos theta_j)`` (0 for m > l)."""
    theta, _ = sphere_grid(n)
    w = quadrature_weights(n)
    l_, m_ = np.meshgrid(np.arange(bands), np.arange(bands), indexing="ij")
    valid = m_ <= l_
    # sph_harm_y(l, m, theta, phi=0) = N_lm P_l^m(cos theta), orthonormal on the sphere
    y = scipy.special.sph_harm_y(l_[None], np.where(valid, m_, 0)[None], theta[:, None, None], 0.0)
    basis = np.where(valid[None], np.real(y), 0.0) * w[:, None, None]
    return readonly(basis)


def sample_spheres(field_: np.ndarray, radii: int = RADII, n: int = SPHERE_GRID) -> FloatArray:
    """Trilinear samples of a grid on concentric spheres about its centre, weighted by radius.

    Parameters
    ----------
    field_ : (r, r, r) float
        The function on the grid (index coordinates; the centre is ``r / 2``).
    radii : int
        Spheres of radius ``i + 0.5`` voxels, ``i = 0 .. radii - 1``.
    n : int
        Samples per sphere in colatitude and longitude.

    Returns
    -------
    (radii, n, n) float64
        ``sqrt(4 pi r^2) * f(centre + r u(theta_j, phi_k))``, zero outside the grid.
    """
    r = field_.shape[0]
    if field_.shape != (r, r, r):
        raise GraspError(f"field_ must be a cube, got shape {field_.shape}",
                         reason="invalid_array")
    s = _sphere_sampler(r, radii, n) @ np.asarray(field_, dtype=np.float64).reshape(-1)
    return s.reshape(radii, n, n)


@lru_cache(maxsize=2)
def _sphere_sampler(r: int, radii: int, n: int) -> scipy.sparse.csr_matrix:
    """(radii * n * n, r^3) sparse trilinear-interpolation matrix of :func:`sample_spheres`,
    rows scaled by ``sqrt(4 pi rho^2)``; grid points outside the cube contribute 0.

    Row ``p`` holds sample ``p``'s corners in ``np.ndindex(2, 2, 2)`` order (ascending
    columns), without the corners outside the cube or of weight 0. The rows are written
    straight into CSR form (no COO sort: a command-line call builds this once per process).
    """
    theta, phi = sphere_grid(n)
    u = np.stack(np.broadcast_arrays(
        np.sin(theta)[:, None] * np.cos(phi)[None, :],
        np.sin(theta)[:, None] * np.sin(phi)[None, :],
        np.cos(theta)[:, None],
    ), axis=0)  # (3, n, n)
    rho = np.arange(radii) + 0.5
    coords = (r / 2 + rho[None, :, None, None] * u[:, None]).reshape(3, -1)  # (3, P)
    base = np.floor(coords).astype(np.int64)
    frac = coords - base
    weight = (1 - frac, frac)  # per axis: the weights of the lower and the upper corner
    inside = ((base >= 0) & (base < r), (base + 1 >= 0) & (base + 1 < r))
    scale = np.repeat(np.sqrt(4 * np.pi * rho * rho), n * n)
    p = coords.shape[1]
    vals = np.empty((p, 8))
    cols = np.empty((p, 8), dtype=np.int32 if r**3 < 2**31 else np.int64)
    ok = np.empty((p, 8), dtype=bool)
    for c, (i, j, k) in enumerate(np.ndindex(2, 2, 2)):
        w = weight[i][0] * weight[j][1] * weight[k][2]
        ok[:, c] = inside[i][0] & inside[j][1] & inside[k][2] & (w > 0)
        cols[:, c] = ((base[0] + i) * r + (base[1] + j)) * r + (base[2] + k)
        vals[:, c] = w * scale
    indptr = np.zeros(p + 1, dtype=cols.dtype)
    np.cumsum(ok.sum(axis=1), out=indptr[1:])
    return scipy.sparse.csr_matrix((vals[ok], cols[ok], indptr), shape=(p, r**3))


def band_norms(spheres: np.ndarray, bands: int = BANDS) -> FloatArray:
    """Norm of each spherical-harmonic band of functions on Driscoll-Healy grids.

    Parameters
    ----------
    spheres : (s, n, n) float
        Real functions sampled at colatitude ``j`` (axis 1) and longitude ``k`` (axis 2) of
        :func:`sphere_grid`.
    bands : int
        Bands ``l = 0 .. bands - 1``; needs ``bands <= n / 2``.

    Returns
    -------
    (s, bands) float64
        ``sqrt(sum_{m=-l..l} |a_lm|^2)`` with ``a_lm`` the coefficients in orthonormal harmonics;
        the L2 norm on the sphere of the function's component in band ``l``.
    """
    s, n, n2 = spheres.shape
    if n != n2 or n % 2:
        raise GraspError(f"spheres must be (s, n, n) with n even, got {spheres.shape}",
                         reason="invalid_array")
    if not 1 <= bands <= n // 2:
        raise invalid_parameter("bands", f"in [1, {n // 2}]", bands)
    # F_m(theta_j) = int f(theta_j, phi) e^{-i m phi} dphi (rectangle rule; exact if band-limited)
    f_m = np.fft.rfft(spheres, axis=2)[:, :, :bands] * (2 * np.pi / n)
    a = np.einsum("sjm,jlm->slm", f_m, _harmonic_basis(n, bands))  # a_lm for m >= 0
    power = np.abs(a) ** 2
    power[:, :, 1:] *= 2.0  # a_{l,-m} = (-1)^m conj(a_lm) for a real function
    return np.sqrt(power.sum(axis=2))


# -- the whole descriptor ----------------------------------------------------------------------
def compute_descriptor(mesh: Mesh, *, distance: str = "subvoxel") -> ShapeDescriptor:
    """Spherical-harmonic shape descriptor of a mesh (see the module docstring for the steps).

    Parameters
    ----------
    mesh : Mesh
        Any triangle surface (watertight or not); only its surface is used.
    distance : {"subvoxel", "voxel"}
        How stage 3 measures the distance to the surface (see :func:`gaussian_edt`);
        ``"voxel"`` reproduces the reference implementation exactly.

    Returns
    -------
    ShapeDescriptor
        ``values`` (32, 16), unit L2 norm; invariant to rotation, translation and uniform scale.

    Raises
    ------
    MeshError
        ``zero_area`` when the surface has no area.
    """
    if not isinstance(mesh, Mesh):
        raise wrong_type("mesh", "a graspcore.mesh.Mesh", mesh)
    if distance not in DISTANCES:
        raise invalid_parameter("distance", f"one of {DISTANCES}", distance)
    t0 = time.perf_counter()
    raster = rasterise(mesh)
    t1 = time.perf_counter()
    g = gaussian_edt(raster, distance=distance)
    t2 = time.perf_counter()
    spheres = sample_spheres(g)
    t3 = time.perf_counter()
    values = band_norms(spheres)
    norm = float(np.linalg.norm(values))
    if not norm > 0:
        raise MeshError("the surface falls outside the descriptor grid", reason="zero_area")
    values = values / norm
    t4 = time.perf_counter()
    return ShapeDescriptor(
        values=values.astype(np.float32),
        seconds=t4 - t0,
        version=descriptor_version(distance),
        occupied_voxels=int(np.count_nonzero(raster.occupied)),
        clipped_fraction=raster.clipped_fraction,
        sample_step=raster.sample_step,
        timings={"rasterise": t1 - t0, "distance": t2 - t1, "spheres": t3 - t2,
                 "harmonics": t4 - t3},
    )
