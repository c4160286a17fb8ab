"""Light-field-style silhouette descriptor (Chen, Tian, Shen & Ouhyoung 2003), rendered here.

A mesh is moved to its area centroid and scaled into the unit ball (largest vertex distance 1),
then seen from the :data:`VIEWS` = 10 view axes through the vertices of a regular dodecahedron
(its 20 vertices in antipodal pairs; an orthographic silhouette seen from ``-a`` is the mirror image
of the one seen from ``a``). Each silhouette is the union of the projected triangles, rasterised
into an ``IMAGE x IMAGE`` grid by a vectorised numpy rasteriser (:func:`rasterise_triangles`)
with its holes filled, and described by the magnitudes of its Zernike moments up to order
:data:`ORDER` (invariant to rotation and mirroring in the image plane).

Two descriptors are compared as in the light field descriptor: for each of the 60 rotations of
the dodecahedron's rotation group, which permute the 10 view axes, sum the L1 distances of the
matched views' moment vectors, and take the smallest sum (:func:`silhouette_distance`). The
result is invariant to translation and scale, and to rotation up to the dodecahedron's
discretisation of the rotation group (Chen et al. reduce that residual with several light fields
per model; :func:`compute_silhouettes` takes a ``rotation`` for that purpose).

This is graspcore's second stage (:mod:`graspcore.rerank`): rendering one mesh costs tens of
milliseconds, comparing two descriptors a few microseconds, so it runs on the top candidates of
every query; the demos' descriptors are computed once, when a demo is stored or loaded.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.ndimage
from scipy.special import factorial

from graspcore.constants import WORK
from graspcore.errors import GraspError, MeshError
from graspcore.mesh import Mesh
from graspcore.typed import Float32Array, FloatArray, IntArray, readonly

IMAGE = 64
"""Silhouette image size (pixels per side, covering [-1, 1]^2 of the unit ball)."""
ORDER = 10
"""Largest Zernike order ``n``; the moments kept are ``0 <= m <= n``, ``n - m`` even (36)."""
VIEWS = 10
"""View axes (antipodal vertex pairs of a regular dodecahedron)."""

SILHOUETTE_VERSION = f"lfd-1:image{IMAGE}:order{ORDER}:views{VIEWS}:fill"
"""Version of :func:`compute_silhouettes`; stored descriptors of another version are stale."""

KEEP_FACES = 100_000
"""Up to this many faces, :func:`render_silhouettes` keeps the views' projected triangles
between counting the work and rasterising (at most ~0.5 KB a face); above, it projects twice."""

_PHI = (1.0 + 5.0 ** 0.5) / 2.0


@lru_cache(maxsize=1)
def view_axes() -> FloatArray:
    """(10, 3) float64 unit view axes: one vertex of each antipodal pair of a dodecahedron."""
    pts = _dodecahedron()
    first = pts[np.arange(len(pts)), np.argmax(np.abs(pts) > 1e-9, axis=1)]
    return readonly(np.ascontiguousarray(pts[first > 0]))


def _dodecahedron() -> FloatArray:
    v: list[tuple[float, float, float]] = [
        (x, y, z) for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)]
    for a in (-1 / _PHI, 1 / _PHI):
        for b in (-_PHI, _PHI):
            v += [(0.0, a, b), (a, b, 0.0), (b, 0.0, a)]
    pts = np.array(v, dtype=np.float64)
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


def _frame(p: np.ndarray, q: np.ndarray) -> FloatArray:
    e1 = p / np.linalg.norm(p)
    e2 = q - (q @ e1) * e1
    e2 /= np.linalg.norm(e2)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


@lru_cache(maxsize=1)
def view_permutations() -> IntArray:
    """(60, 10) int64: for each rotation of the dodecahedron, the view axis each axis goes to.

    The 60 rotations are found as the maps of one vertex and a neighbour onto every vertex and
    each of its three neighbours (20 x 3 = 60), each checked to map the vertex set onto itself.
    """
    pts = _dodecahedron()
    g = pts @ pts.T
    near = np.max(g[~np.eye(len(pts), dtype=bool)])  # cosine between neighbouring vertices
    nb0 = int(np.flatnonzero(np.isclose(g[0], near))[0])
    base = _frame(pts[0], pts[nb0])
    axes = view_axes()
    perms: list[np.ndarray] = []
    for i in range(len(pts)):
        for j in np.flatnonzero(np.isclose(g[i], near)):
            r = _frame(pts[i], pts[j]) @ base.T
            moved = pts @ r.T
            if not np.allclose(np.abs(moved @ pts.T).max(axis=1), 1.0, atol=1e-9):
                continue
            dots = np.abs((axes @ r.T) @ axes.T)  # |<R a_i, a_j>|
            perms.append(np.argmax(dots, axis=1))
    out = np.unique(np.array(perms, dtype=np.int64), axis=0)
    if out.shape != (60, VIEWS) or not all(len(set(p)) == VIEWS for p in out):
        raise RuntimeError(f"dodecahedral rotation group has {len(out)} elements, not 60")
    return readonly(out)


@lru_cache(maxsize=1)
def _zernike_basis() -> tuple[np.ndarray, IntArray]:
    """(36, IMAGE^2) complex conjugate Zernike basis on the pixel grid, and the (n, m) table."""
    c = (np.arange(IMAGE) + 0.5) / IMAGE * 2.0 - 1.0
    x, y = np.meshgrid(c, c, indexing="xy")
    r = np.hypot(x, y).ravel()
    t = np.arctan2(y, x).ravel()
    inside = r <= 1.0
    rows, nm = [], []
    for n in range(ORDER + 1):
        for m in range(n % 2, n + 1, 2):
            radial = np.zeros_like(r)
            for s in range((n - m) // 2 + 1):
                coef = ((-1) ** s * factorial(n - s)
                        / (factorial(s) * factorial((n + m) // 2 - s)
                           * factorial((n - m) // 2 - s)))
                radial += coef * r ** (n - 2 * s)
            v = radial * np.exp(-1j * m * t) * inside * (n + 1) / np.pi * (2.0 / IMAGE) ** 2
            rows.append(v)
            nm.append((n, m))
    return np.array(rows), readonly(np.array(nm, dtype=np.int64))


MOMENTS = len(_zernike_basis()[1])
"""Zernike magnitudes per view (36 for order 10)."""


@dataclass(frozen=True)
class Silhouettes:
    """The light-field-style descriptor of one mesh.

    Attributes
    ----------
    moments : (VIEWS, MOMENTS) float32, read-only
        Zernike moment magnitudes of each view's silhouette (row ``i`` = :func:`view_axes` ``[i]``).
    version : str
        :data:`SILHOUETTE_VERSION`.
    """

    moments: Float32Array
    version: str = SILHOUETTE_VERSION

    def __post_init__(self) -> None:
        z = np.array(self.moments, dtype=np.float32)
        if z.shape != (VIEWS, MOMENTS) or not np.all(np.isfinite(z)):
            raise GraspError(f"moments must be finite with shape ({VIEWS}, {MOMENTS}), "
                             f"got {z.shape}", reason="invalid_silhouettes")
        object.__setattr__(self, "moments", readonly(z))

    @property
    def vector(self) -> Float32Array:
        """(VIEWS * MOMENTS,) float32 for storage as a blob."""
        return readonly(self.moments.reshape(-1))

    @classmethod
    def from_vector(cls, vector: np.ndarray, *, version: str = SILHOUETTE_VERSION
                    ) -> Silhouettes:
        v = np.asarray(vector, dtype=np.float32).reshape(-1)
        if v.size != VIEWS * MOMENTS:
            raise GraspError(f"vector must have {VIEWS * MOMENTS} values, got {v.size}",
                             reason="invalid_silhouettes")
        return cls(moments=v.reshape(VIEWS, MOMENTS), version=version)


def _edge(p: np.ndarray, q: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """Edge function of the directed edge p -> q at the points (cx, cy) (p, q: (k, 2, 1, 1))."""
    return (q[:, 0] - p[:, 0]) * (cy - p[:, 1]) - (q[:, 1] - p[:, 1]) * (cx - p[:, 0])


def _pixel_boxes(t: np.ndarray, size: int) -> tuple[IntArray, IntArray, IntArray]:
    """Each triangle's first and last pixel centre inside its bounding box, clipped to the image
    ((m, 2) x and y each), and the box's larger side in pixels (m,)."""
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    # elementwise, not .min(axis=1): numpy's reduction over a short strided axis is slow
    lo = np.ceil(np.minimum(np.minimum(a, b), c) - 0.5).astype(np.int64)  # first centre inside
    hi = np.floor(np.maximum(np.maximum(a, b), c) - 0.5).astype(np.int64)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, size - 1)
    span = np.maximum(hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1]) + 1
    return lo, hi, span


def raster_work(triangles: np.ndarray, size: int = IMAGE) -> int:
    """Pixel centres :func:`rasterise_triangles` tests for these triangles: each one tests the
    ``s x s`` block of its bounding box's bucket (``s`` its larger side rounded up to a power of
    two). About twice the summed projected area on an ordinary surface; for a surface folded
    over itself it grows with the folds (the depth complexity), up to ``size**2`` a triangle."""
    t = np.asarray(triangles, dtype=np.float64)
    if len(t) == 0:
        return 0
    _, _, span = _pixel_boxes(t, size)
    side = 1 << np.ceil(np.log2(np.maximum(span, 1))).astype(np.int64)
    return int(np.sum(np.where(span > 0, side * side, 0)))


def rasterise_triangles(triangles: np.ndarray, size: int = IMAGE, *,
                        corners: np.ndarray | None = None) -> np.ndarray:
    """(size, size) bool image of the union of 2-D triangles (pixel ``(row, col)`` covers
    ``[col, col + 1) x [row, row + 1)``; a pixel is set when its centre is inside a triangle or
    a corner of one falls in it).

    Parameters
    ----------
    triangles : (m, 3, 2) float
        Corners in pixel coordinates (x = column, y = row).
    corners : (k, 2) float, optional
        The points whose pixels are set as triangle corners (default: the triangles' own
        corners; :func:`render_silhouettes` passes every face's corners while it rasterises
        only the front faces of a closed surface).

    Notes
    -----
    Vectorised by bucketing the triangles by the size of their pixel bounding box (powers of
    two): each bucket tests the centres of an ``s x s`` block of pixels per triangle at once, so
    the work is about the summed bounding-box area, whatever the tessellation.
    """
    t = np.asarray(triangles, dtype=np.float64)
    img = np.zeros(size * size, dtype=bool)
    pts = t.reshape(-1, 2) if corners is None else np.asarray(corners, dtype=np.float64)
    corner = np.clip(np.floor(pts).astype(np.int64), 0, size - 1)
    img[corner[:, 1] * size + corner[:, 0]] = True
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    lo, hi, span = _pixel_boxes(t, size)
    s = 1
    while s <= size:
        bucket = np.flatnonzero(((span > s // 2) & (span <= s)) if s > 1 else (span == 1))
        step = max(1, WORK.raster_chunk // (s * s))  # bounds the (k, s, s) temporaries
        for start in range(0, len(bucket), step):
            sel = bucket[start:start + step]
            off = np.arange(s)
            px = lo[sel, 0, None, None] + off[None, None, :]  # (k, 1, s)
            py = lo[sel, 1, None, None] + off[None, :, None]  # (k, s, 1)
            cx, cy = px + 0.5, py + 0.5

            pa, pb, pc = a[sel, :, None, None], b[sel, :, None, None], c[sel, :, None, None]
            e0, e1, e2 = (_edge(pa, pb, cx, cy), _edge(pb, pc, cx, cy),
                          _edge(pc, pa, cx, cy))
            inside = (((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0)))
            inside &= (px <= hi[sel, 0, None, None]) & (py <= hi[sel, 1, None, None])
            k, r, q = np.nonzero(inside)
            img[(lo[sel[k], 1] + r) * size + lo[sel[k], 0] + q] = True
        s *= 2
    return img.reshape(size, size)


def closed_surface(faces: np.ndarray, n_vertices: int) -> bool:
    """True when the faces form closed, consistently wound surfaces: every directed edge
    ``(a, b)`` occurs exactly once and so does its reverse ``(b, a)`` (two sorts of the 3m
    edge codes; no trimesh processing)."""
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return False
    a, b = f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)
    n = np.int64(max(int(n_vertices), 1))
    fwd, rev = np.sort(a * n + b), np.sort(b * n + a)
    return bool(np.array_equal(fwd, rev) and np.all(fwd[1:] != fwd[:-1]))


def render_silhouettes(mesh: Mesh, *, rotation: np.ndarray | None = None) -> np.ndarray:
    """(VIEWS, IMAGE, IMAGE) bool orthographic silhouettes of ``mesh`` scaled into the unit ball.

    Parameters
    ----------
    mesh : Mesh
    rotation : (3, 3) float, optional
        Rotate the view axes by this matrix first (another light field of the same mesh).

    Notes
    -----
    On a closed, consistently wound surface (:func:`closed_surface`) only the faces of one
    orientation in each view (projected signed area >= 0) are rasterised, with every face's
    corners still marked: a line along the view axis that crosses a face of the other
    orientation crosses one of this orientation too (the signed count of crossings of a closed
    oriented surface is zero), so the image is the same at about half the cost. Other meshes
    rasterise every face.
    """
    v = np.asarray(mesh.vertices, dtype=np.float64) - mesh.area_centroid
    radius = float(np.sqrt(np.einsum("ij,ij->i", v, v).max()))
    if not radius > 0:
        raise GraspError("the mesh has no extent", reason="zero_area")
    v = v / radius
    faces = np.asarray(mesh.faces)
    axes = view_axes() if rotation is None else view_axes() @ np.asarray(rotation).T
    frames = _image_frames(axes)  # (VIEWS, 2, 3): image x and y directions
    cull = closed_surface(faces, len(v))
    if cull:
        cross = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
        # signed projected area ~ cross . axis (image x cross image y = axis); faces within
        # rounding of edge-on are kept in both orientations (a superset is always safe)
        facing = np.einsum("mj,vj->vm", cross, axes)
        slack = 1e-9 * np.sqrt(np.einsum("mj,mj->m", cross, cross))
        used = np.zeros(len(v), dtype=bool)
        used[faces.reshape(-1)] = True

    def triangles(i: int) -> tuple[FloatArray, FloatArray | None]:
        uv = (np.stack([v @ frames[i, 0], v @ frames[i, 1]], axis=1) + 1.0) * (0.5 * IMAGE)
        if cull:
            return uv[faces[facing[i] >= -slack]], uv[used]
        return uv[faces], None

    # the work is counted before any is done: a surface folded over itself (thousands of
    # triangles each spanning the image) costs up to IMAGE**2 tests a triangle a view. The
    # views' triangles are kept for the rasteriser when small, else projected again.
    keep = len(faces) <= KEEP_FACES
    views = [triangles(i) for i in range(len(axes))] if keep else []
    work = sum(raster_work((views[i] if keep else triangles(i))[0]) for i in range(len(axes)))
    if work > WORK.silhouette_tests:
        raise MeshError(
            f"the silhouettes of this mesh would test {work:,} pixel centres, more than "
            f"{WORK.silhouette_tests:,} (WorkLimits.silhouette_tests): the bounding boxes of its "
            f"{len(faces):,} faces cover each view about {work / (VIEWS * IMAGE * IMAGE):,.0f} "
            "times over, as a surface folded over itself does (a degenerate mesh)",
            reason="too_complex")
    images = np.zeros((VIEWS, IMAGE, IMAGE), dtype=bool)
    for i in range(len(axes)):
        tri, corners = views[i] if keep else triangles(i)
        images[i] = scipy.ndimage.binary_fill_holes(rasterise_triangles(tri, corners=corners))
    return images


def _image_frames(axes: np.ndarray) -> FloatArray:
    """(k, 2, 3) image x and y directions of views along ``axes`` (k, 3): x = axis x z
    (x axis when the view is near z), normalised; y = axis x x."""
    a = np.asarray(axes, dtype=np.float64)
    ref = np.where((np.abs(a[:, 2]) < 0.9)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    u = np.cross(a, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return np.stack([u, np.cross(a, u)], axis=1)


def compute_silhouettes(mesh: Mesh, *, rotation: np.ndarray | None = None) -> Silhouettes:
    """The light-field-style descriptor of ``mesh`` (see the module docstring).

    Parameters
    ----------
    mesh : Mesh
    rotation : (3, 3) float, optional
        Rotate the dodecahedron of views by this matrix (a second light field of the same mesh).
    """
    if not isinstance(mesh, Mesh):
        raise GraspError(f"mesh must be a graspcore Mesh, got {type(mesh).__name__}",
                         reason="invalid_mesh")
    images = render_silhouettes(mesh, rotation=rotation)
    basis, _ = _zernike_basis()
    flat = images.reshape(VIEWS, -1).astype(np.float64)
    # einsum, not BLAS: a multithreaded matmul stalls tens of ms on a loaded machine
    z = np.hypot(np.einsum("vp,kp->vk", flat, basis.real), np.einsum("vp,kp->vk", flat, basis.imag))
    return Silhouettes(moments=z.astype(np.float32))


def silhouette_distance(a: Silhouettes, b: Silhouettes) -> float:
    """Light-field distance: the smallest, over the 60 rotations of the dodecahedron, of the
    summed L1 distances between the matched views' Zernike magnitudes."""
    return float(silhouette_distances(a.moments, b.moments[None])[0])


def silhouette_distances(query: np.ndarray, stored: np.ndarray) -> FloatArray:
    """Vectorised :func:`silhouette_distance` of one query against many.

    Parameters
    ----------
    query : (VIEWS, MOMENTS) float
    stored : (c, VIEWS, MOMENTS) float

    Returns
    -------
    (c,) float64
    """
    q = np.asarray(query, dtype=np.float64)
    s = np.asarray(stored, dtype=np.float64)
    # cost[c, i, j] = L1 between query view i and candidate view j
    cost = np.abs(q[None, :, None, :] - s[:, None, :, :]).sum(axis=3)
    perms = view_permutations()
    total = cost[:, np.arange(VIEWS)[None, :], perms].sum(axis=2)  # (c, 60)
    return readonly(total.min(axis=1))
