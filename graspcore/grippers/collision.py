"""Exact box-versus-mesh collision and ray casts, vectorised over triangles.

Why this and not python-fcl or MuJoCo: a gripper's collision geometry here is a handful of
oriented boxes (palm, fingers, links) and the swept volume of a box translating along one of its
own axes is again a box, so every check the solvers need -- the gripper at the grasp, along the
straight pre-grasp/retreat path, and the fingers' closing sweep -- is "does this box intersect the
object's triangles". That has an exact, branch-free answer by the separating-axis theorem (13 axes:
the box's 3 face normals, the triangle normal and the 9 edge-edge cross products; Akenine-Moeller
2001), which numpy evaluates for thousands of triangles at once. The broad phase keeps only the
triangles whose bounding spheres reach the box's slabs; it tests the faces of a uniform grid's
cells only where the cell (its faces' centre bounds and largest radius) can hold such a face, so
a box far from the surface costs a test of a few hundred cells, and the faces kept are exactly
those of testing every face. The ray casts cull the same way. No extra dependency, no mesh
conversion per query, deterministic.

A box that contains part of the object counts (every triangle inside it intersects it). A box
strictly inside a closed object touches no triangle; the solvers never meet one because every
volume they test is a swept box starting at the pre-grasp, outside the object's reach, so its
swept volume crosses the surface. :meth:`MeshCollider.inside` (ray parity) answers that case
when needed.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from graspcore.grippers.frames import Box
from graspcore.mesh import Mesh
from graspcore.typed import BoolArray, FloatArray, IntArray

CELLS = 12
"""Grid cells along the longest side of an object in :class:`MeshCollider`'s broad phases."""


@dataclass(frozen=True)
class RayHits:
    """First hits of a bundle of rays.

    Attributes
    ----------
    distance : (r,) float64
        Distance along each (unit) ray to its first hit, ``inf`` where it hits nothing.
    face : (r,) int64
        Face index of the hit, -1 where none.
    """

    distance: FloatArray
    face: IntArray

    @property
    def hit(self) -> BoolArray:
        return np.isfinite(self.distance)


class MeshCollider:
    """Per-mesh collision data (triangles, edges, a KD-tree of triangle centres), built once.

    Parameters
    ----------
    mesh : Mesh
    projections : int
        Ray-cast projections kept (one per ray direction, see :meth:`raycast_all`; each holds
        the triangle centres in the rays' frame, 24 bytes per triangle); 0 recomputes them on
        every cast.
    cells : int
        Cells along the longest side of the grid the broad phases cull with (see
        :meth:`_build_cells`; any value gives the same answers, only the cost differs; 0 tests
        every face).
    """

    sparse_rays = True
    """Ray casts test only the (ray, triangle) pairs whose projected bounds overlap (the same
    hits as testing every pair, :func:`_hits_dense`; False: every pair)."""

    def __init__(self, mesh: Mesh, projections: int = 4, cells: int = CELLS) -> None:
        tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]  # (m, 3, 3)
        self.triangles: FloatArray = tri
        self.edges: FloatArray = np.stack(
            [tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], axis=1
        )
        self.face_normals: FloatArray = np.asarray(mesh.face_normals)
        self.centres: FloatArray = tri.mean(axis=1)
        self.radii: FloatArray = np.linalg.norm(tri - self.centres[:, None, :], axis=2).max(axis=1)
        self.radius = float(self.radii.max())
        self.scale = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
        self._projections: dict[bytes, tuple[FloatArray, FloatArray | None, FloatArray,
                                             FloatArray]] = {}
        self._keep = int(projections)
        self._build_cells(cells)
        self.vertices: FloatArray = np.asarray(mesh.vertices)
        self._vertex_cells(cells)

    def _build_cells(self, cells: int) -> None:
        """Bucket the faces by centre in a uniform grid (``cells`` cells along the longest side;
        0: one cell).

        Per occupied cell: the bounds of its faces' centres (``_cell_mid`` +- ``_cell_half``)
        and its largest triangle radius (``_cell_radius``); ``_face_cell`` maps each face to
        its cell. A query first tests the cells with the bound its faces' test would use, grown
        by the cell's half extents, then runs the faces' own test on the faces of the cells
        that pass: the same faces as testing every face, at the cost of a few hundred cells.
        """
        cells = int(cells)
        if cells < 1:  # one cell: every face tested (the reference the tests compare with)
            self._face_cell: IntArray = np.zeros(len(self.centres), dtype=np.int64)
        else:
            lo = self.centres.min(axis=0)
            size = max(float(np.ptp(self.centres, axis=0).max()) / cells, 1e-9)
            ijk = np.minimum(((self.centres - lo) / size).astype(np.int64), cells)
            key = (ijk[:, 0] * (cells + 1) + ijk[:, 1]) * (cells + 1) + ijk[:, 2]
            self._face_cell = np.unique(key, return_inverse=True)[1].reshape(-1)
        k = int(self._face_cell.max()) + 1
        cmin = np.full((k, 3), np.inf)
        cmax = np.full((k, 3), -np.inf)
        rad = np.zeros(k)
        np.minimum.at(cmin, self._face_cell, self.centres)
        np.maximum.at(cmax, self._face_cell, self.centres)
        np.maximum.at(rad, self._face_cell, self.radii)
        self._cell_mid: FloatArray = (cmin + cmax) / 2.0
        self._cell_half: FloatArray = (cmax - cmin) / 2.0
        self._cell_radius: FloatArray = rad

    def _vertex_cells(self, cells: int) -> None:
        """The vertices bucketed in a uniform grid as the faces are (:meth:`_build_cells`)."""
        v = self.vertices
        cells = int(cells)
        if cells < 1 or len(v) == 0:
            self._vertex_cell: IntArray = np.zeros(len(v), dtype=np.int64)
        else:
            lo = v.min(axis=0)
            size = max(float(np.ptp(v, axis=0).max()) / cells, 1e-9)
            ijk = np.minimum(((v - lo) / size).astype(np.int64), cells)
            key = (ijk[:, 0] * (cells + 1) + ijk[:, 1]) * (cells + 1) + ijk[:, 2]
            self._vertex_cell = np.unique(key, return_inverse=True)[1].reshape(-1)
        k = int(self._vertex_cell.max()) + 1 if len(v) else 0
        vmin = np.full((k, 3), np.inf)
        vmax = np.full((k, 3), -np.inf)
        np.minimum.at(vmin, self._vertex_cell, v)
        np.maximum.at(vmax, self._vertex_cell, v)
        self._vcell_mid: FloatArray = (vmin + vmax) / 2.0
        self._vcell_half: FloatArray = (vmax - vmin) / 2.0

    def near_prism(self, origin: np.ndarray, rotation: np.ndarray, half_y: float,
                   half_z: float) -> IntArray:
        """Vertices (ascending) that may lie in the prism ``|y| <= half_y, |z| <= half_z`` of
        the frame (``rotation`` columns x, y, z at ``origin``; unbounded along x): those of the
        grid cells whose bounds, in that frame, reach it (grown by 1e-9 relative; a superset
        of the vertices inside, for the caller's exact test)."""
        mid = (self._vcell_mid - origin) @ rotation[:, 1:]
        grow = self._vcell_half @ np.abs(rotation[:, 1:])
        lim = np.array([half_y, half_z])
        ok = (np.abs(mid) <= (lim + grow) * (1 + 1e-9) + 1e-12).all(axis=1)
        return np.flatnonzero(ok[self._vertex_cell])

    def candidates(self, center: np.ndarray, radius: float) -> IntArray:
        """Faces whose triangles may reach within ``radius`` of ``center`` (broad phase)."""
        d = np.linalg.norm(self.centres - np.asarray(center, dtype=np.float64), axis=1)
        return np.flatnonzero(d <= radius + self.radii)

    def _near_box(self, box: Box, h: np.ndarray) -> IntArray:
        """Faces whose bounding spheres overlap the box's slabs (a cheap, conservative cull).

        A face passes when its centre, in the box frame, lies within ``h`` plus its triangle's
        radius on every axis. Only the faces of the grid cells that can hold such a centre are
        tested (a cell's centre bounds, in the box frame, grown by its largest radius and a
        relative 1e-9: a superset); ascending face order, the same faces as testing all.
        """
        centre = np.asarray(box.center, dtype=np.float64)
        rot = np.asarray(box.rotation, dtype=np.float64)
        local = np.abs((self._cell_mid - centre) @ rot)
        bound = h + self._cell_half @ np.abs(rot) + self._cell_radius[:, None]
        near = (local <= bound * (1 + 1e-9) + 1e-12).all(axis=1)
        if not near.any():
            return np.zeros(0, dtype=np.int64)
        sub = np.flatnonzero(near[self._face_cell])
        local = np.abs((self.centres[sub] - centre) @ rot)
        return sub[(local <= h + self.radii[sub, None]).all(axis=1)]

    def box_hits(self, box: Box, margin: float = 0.0) -> IntArray:
        """Faces intersecting ``box`` grown by ``margin`` (negative shrinks it), exactly (SAT).

        Returns
        -------
        faces : (q,) int64
        """
        h = np.maximum(np.asarray(box.half_extents, dtype=np.float64) + margin, 0.0)
        cand = self._near_box(box, h)
        if len(cand) == 0:
            return cand
        # triangles and edges in the box frame
        v = _rows_at(self.triangles[cand] - box.center, box.rotation)  # (q, 3, 3)
        # axes 1-3: the box faces (triangle AABB against the box)
        sep = ((v.min(axis=1) > h) | (v.max(axis=1) < -h)).any(axis=1)
        keep = ~sep
        if not keep.any():
            return cand[:0]
        cand, v = cand[keep], v[keep]
        e = _rows_at(self.edges[cand], box.rotation)  # (q, 3, 3)
        # axis 4: the triangle normal
        n = _cross(e[:, 0], e[:, 1])
        d = np.einsum("qi,qi->q", n, v[:, 0])
        r = np.abs(n) @ h
        keep = np.abs(d) <= r
        cand, v, e = cand[keep], v[keep], e[keep]
        if len(cand) == 0:
            return cand
        # axes 5-13: box axis i x triangle edge j
        # (the box axes are the unit vectors of its frame: x × e = (0, -e_z, e_y), ...)
        ex, ey, ez = e[..., 0], e[..., 1], e[..., 2]
        zero = np.zeros_like(ex)
        axes = np.stack([np.stack([zero, -ez, ey], axis=-1), np.stack([ez, zero, -ex], axis=-1),
                         np.stack([-ey, ex, zero], axis=-1)], axis=1).reshape(len(cand), 9, 3)
        p = np.einsum("qak,qvk->qav", axes, v)  # (q, 9, 3) projections of the 3 vertices
        r = np.abs(axes) @ h  # (q, 9)
        sep = ((p.min(axis=2) > r) | (p.max(axis=2) < -r)).any(axis=1)
        return cand[~sep]

    def collides(self, box: Box, margin: float = 0.0) -> bool:
        """True when ``box`` (grown by ``margin``) intersects the object's surface."""
        return len(self.box_hits(box, margin)) > 0

    def raycast(self, origins: np.ndarray, direction: np.ndarray, max_distance: float) -> RayHits:
        """First hits of rays ``origins (r, 3)`` along one unit ``direction``, within a distance.

        Moeller-Trumbore on the triangles the broad phase keeps around the rays' segments;
        both faces of a triangle count (a ray leaving the surface is a hit too).
        """
        t, face = self.raycast_all(origins, direction, max_distance)
        if t.shape[1] == 0:
            return RayHits(np.full(len(t), np.inf), np.full(len(t), -1, dtype=np.int64))
        return RayHits(t[:, 0].copy(), face[:, 0].copy())

    def raycast_all(
        self, origins: np.ndarray, direction: np.ndarray, max_distance: float
    ) -> tuple[FloatArray, IntArray]:
        """Every hit of parallel rays ``origins (r, 3)`` along one unit ``direction``.

        The rays are parallel, so in a frame whose first axis is ``direction`` each ray is a
        point of the perpendicular plane and hits a triangle exactly when that point lies in the
        triangle's projection (2-D barycentric test); the hit distance interpolates the
        vertices' depths. Only triangles whose projected bounds overlap the rays' are tested.
        Both faces of a triangle count (a ray leaving the surface is a hit too).

        Returns
        -------
        distance : (r, h) float64
            Sorted hit distances (``0 <= t <= max_distance``) of each ray, padded with ``inf``.
        face : (r, h) int64
            Their faces, -1 in the padding.
        """
        found = self._cast(origins, direction, max_distance, dense_on_tie=True)
        assert found is not None
        return found

    def raycast_groups(self, groups: list[np.ndarray], direction: np.ndarray,
                       max_distance: float) -> list[tuple[FloatArray, IntArray]]:
        """:meth:`raycast_all` of each group of origins ``(r_i, 3)``, cast together.

        One broad phase and one sparse pair test for every group's rays (a solver's pad rays
        for several candidate poses about one closing axis): each (ray, triangle) pair is
        computed with the same arithmetic as when its group is cast alone, so each group gets
        the same hits (the same distances and faces; its columns cut to its own most hits).
        When two hits of some ray tie exactly (where :meth:`raycast_all` sorts them by the
        all-pairs test, whose order among the tied depends on the triangles tested), every
        group is cast alone instead.
        """
        if len(groups) <= 1 or not self.sparse_rays:  # (the all-pairs reference: alone)
            return [self.raycast_all(g, direction, max_distance) for g in groups]
        sizes = [len(g) for g in groups]
        found = self._cast(np.concatenate([np.asarray(g, dtype=np.float64).reshape(-1, 3)
                                           for g in groups]),
                           direction, max_distance, dense_on_tie=False)
        if found is None:
            return [self.raycast_all(g, direction, max_distance) for g in groups]
        dist, face = found
        out = []
        start = 0
        finite = np.isfinite(dist).sum(axis=1)
        for n in sizes:
            h = int(finite[start:start + n].max()) if n else 0
            out.append((dist[start:start + n, :h], face[start:start + n, :h]))
            start += n
        return out

    def _cast(self, origins: np.ndarray, direction: np.ndarray, max_distance: float,
              dense_on_tie: bool) -> tuple[FloatArray, IntArray] | None:
        """:meth:`raycast_all`'s cast; None on an exact tie when not ``dense_on_tie``."""
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(direction, dtype=np.float64).reshape(3)
        d = d / np.linalg.norm(d)
        empty = (np.full((len(o), 0), np.inf), np.full((len(o), 0), -1, dtype=np.int64))
        if len(o) == 0:
            return empty
        basis, c, cell_lo, cell_hi = self._projection(d)
        op = o @ basis  # (r, 3): depth, u, v
        lo, hi = op[:, 1:].min(axis=0), op[:, 1:].max(axis=0)
        d_lo, d_hi = op[:, 0].min(), op[:, 0].max() + max_distance
        # the cells whose faces can pass the faces' test below, then that test on their faces:
        # the same faces as testing every face, in the same (ascending) order
        cells = ((cell_hi[:, 1] >= lo[0]) & (cell_lo[:, 1] <= hi[0])
                 & (cell_hi[:, 2] >= lo[1]) & (cell_lo[:, 2] <= hi[1])
                 & (cell_hi[:, 0] >= d_lo) & (cell_lo[:, 0] <= d_hi))
        if not cells.any():
            return empty
        sub = np.flatnonzero(cells[self._face_cell])
        cs, rr = (c[sub] if c is not None else self.centres[sub] @ basis), self.radii[sub]
        near = sub[
            (cs[:, 1] + rr >= lo[0]) & (cs[:, 1] - rr <= hi[0])
            & (cs[:, 2] + rr >= lo[1]) & (cs[:, 2] - rr <= hi[1])
            & (cs[:, 0] + rr >= d_lo) & (cs[:, 0] - rr <= d_hi)
        ]
        # the near triangles projected (2-D barycentric set-up); edge-on ones cannot be hit
        tp = _rows_at(self.triangles[near], basis)  # (q, 3 vertices, 3)
        a, b, cc = tp[:, 0, 1:], tp[:, 1, 1:], tp[:, 2, 1:]
        v0, v1 = b - a, cc - a  # (q, 2)
        den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        ok = np.abs(den) > 1e-20
        near, tp, a, v0, v1, den = near[ok], tp[ok], a[ok], v0[ok], v1[ok], den[ok]
        if len(near) == 0:
            return empty
        found = _hits_sparse(op, tp, a, v0, v1, den, max_distance) if self.sparse_rays \
            else None
        if found is None:  # the plain all-pairs test (also when two hits of a ray tie exactly)
            if not dense_on_tie:
                return None
            found = _hits_dense(op, tp, a, v0, v1, den, max_distance)
        dist, order = found
        if dist.shape[1] == 0:
            return empty
        # a ray through a shared edge or vertex hits every triangle there once: keep one
        dup = np.zeros_like(dist, dtype=bool)
        with np.errstate(invalid="ignore"):
            dup[:, 1:] = np.isfinite(dist[:, 1:]) & (dist[:, 1:] - dist[:, :-1] <= 1e-10)
        if dup.any():
            dist = np.where(dup, np.inf, dist)
            resort = np.argsort(dist, axis=1)
            dist, order = (np.take_along_axis(x, resort, axis=1) for x in (dist, order))
        face = np.where(np.isfinite(dist), near[order], -1)
        return dist, face

    def _projection(self, d: np.ndarray) -> tuple[FloatArray, FloatArray | None, FloatArray,
                                                    FloatArray]:
        """The frame of parallel rays along unit ``d``, the triangle centres in it and the grid
        cells' bounds in it (cached per direction).

        A solver casts its pad rays along one closing axis for every approach it tries about
        that axis, so the frame, the centres and the cells' bounds (the broad phase of
        :meth:`raycast_all`) are computed once per axis; the triangles themselves are projected
        per cast, only those the broad phase keeps (a robustness draw casts along a new
        direction every time).

        Returns
        -------
        basis : (3, 3)
            Columns: ``d`` and two unit vectors square to it.
        centres : (m, 3) or None
            The triangle centres in that frame (depth along ``d``, then the two others); None
            the first time a direction is cast along (the caller projects the centres it needs:
            the same values, row by row), computed for every face when it is cast along again.
        cell_lo, cell_hi : (k, 3)
            Per grid cell, bounds of its faces' projected centres grown by the cell's largest
            triangle radius (and 1e-9 relative, for rounding): a face of the cell lies within.
        """
        key = np.round(d, 12).tobytes()
        found = self._projections.get(key)
        if found is not None:
            if found[1] is None:  # used again: project every centre once, for every later cast
                found = (found[0], self.centres @ found[0], found[2], found[3])
                self._projections[key] = found
            return found
        helper = np.eye(3)[int(np.argmin(np.abs(d)))]
        e1 = np.cross(d, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        basis = np.stack([d, e1, e2], axis=1)  # columns
        mid = self._cell_mid @ basis
        grow = self._cell_half @ np.abs(basis) + self._cell_radius[:, None]
        grow = grow * (1 + 1e-9) + 1e-9 * (np.abs(mid) + 1e-3)
        found = (basis, None, mid - grow, mid + grow)
        if self._keep > 0:
            if len(self._projections) >= self._keep:
                self._projections.pop(next(iter(self._projections)))
            self._projections[key] = found
        return found

    def inside(self, points: np.ndarray) -> BoolArray:
        """Which ``points (n, 3)`` lie inside the (closed) object: parity of ray crossings.

        The ray direction is a fixed generic one, so that it does not graze the vertices and
        edges of axis-aligned or symmetric meshes.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        reach = self.scale + float(np.linalg.norm(p - self.triangles[0, 0], axis=1).max())
        hits = np.zeros(len(p), dtype=np.int64)
        d = _GENERIC / np.linalg.norm(_GENERIC)
        for chunk in range(0, len(p), 64):
            counts = self._crossings(p[chunk:chunk + 64], d, reach)
            hits[chunk:chunk + 64] = counts
        return hits % 2 == 1

    def _crossings(self, o: np.ndarray, d: np.ndarray, reach: float) -> IntArray:
        tri = self.triangles
        e1 = tri[:, 1] - tri[:, 0]
        e2 = tri[:, 2] - tri[:, 0]
        pvec = np.cross(d, e2)
        det = np.einsum("qi,qi->q", e1, pvec)
        ok = np.abs(det) > 1e-18
        tri, e1, e2, pvec, inv = tri[ok], e1[ok], e2[ok], pvec[ok], 1.0 / det[ok]
        tvec = o[:, None, :] - tri[None, :, 0]
        u = np.einsum("rqi,qi->rq", tvec, pvec) * inv
        qvec = np.cross(tvec, e1[None])
        v = np.einsum("rqi,i->rq", qvec, d) * inv
        t = np.einsum("rqi,qi->rq", qvec, e2) * inv
        return ((u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t <= reach)).sum(axis=1)


def _cross(a: np.ndarray, b: np.ndarray) -> FloatArray:
    """``np.cross`` of ``(q, 3)`` rows, by the same products and differences (so the same bits)
    without its generic set-up."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def _hits_dense(op: np.ndarray, tp: np.ndarray, a: np.ndarray, v0: np.ndarray, v1: np.ndarray,
                den: np.ndarray, max_distance: float) -> tuple[FloatArray, IntArray]:
    """Every ray (``op``: depth and plane coordinates) against every projected triangle:
    ``(distances (r, h) sorted, padded with inf; their triangles' indices)``, ``h`` the most
    hits of one ray (0 without a hit)."""
    w = op[:, None, 1:] - a[None]  # (r, q, 2)
    s_ = (w[..., 0] * v1[:, 1] - w[..., 1] * v1[:, 0]) / den
    t_ = (v0[:, 0] * w[..., 1] - v0[:, 1] * w[..., 0]) / den
    eps = 1e-12
    inside = (s_ >= -eps) & (t_ >= -eps) & (s_ + t_ <= 1 + eps)
    depth = (1 - s_ - t_) * tp[:, 0, 0] + s_ * tp[:, 1, 0] + t_ * tp[:, 2, 0]
    dist = depth - op[:, 0:1]
    hit = inside & (dist >= 0) & (dist <= max_distance)
    if not hit.any():
        return np.full((len(op), 0), np.inf), np.zeros((len(op), 0), dtype=np.int64)
    dist = np.where(hit, dist, np.inf)
    order = np.argsort(dist, axis=1)[:, : int(hit.sum(axis=1).max())]
    return np.take_along_axis(dist, order, axis=1), order


def _hits_sparse(op: np.ndarray, tp: np.ndarray, a: np.ndarray, v0: np.ndarray, v1: np.ndarray,
                 den: np.ndarray, max_distance: float) -> tuple[FloatArray, IntArray] | None:
    """:func:`_hits_dense`'s answer, testing only the (ray, triangle) pairs where the ray
    lies within the triangle's projected bounds (grown by 1 micrometre).

    Each pair is computed with the same arithmetic as the all-pairs test, and each ray's
    hits are sorted by distance; when two hits of one ray are at exactly the same distance
    (their order is then the all-pairs sort's to decide) it returns None, and the caller
    runs the all-pairs test.
    """
    g = 1e-6
    u, v = tp[:, :, 1], tp[:, :, 2]
    pu, pv = op[:, 1:2], op[:, 2:3]
    ri, fi = np.nonzero((pu >= u.min(axis=1) - g) & (pu <= u.max(axis=1) + g)
                        & (pv >= v.min(axis=1) - g) & (pv <= v.max(axis=1) + g))
    w0, w1 = op[ri, 1] - a[fi, 0], op[ri, 2] - a[fi, 1]
    s_ = (w0 * v1[fi, 1] - w1 * v1[fi, 0]) / den[fi]
    t_ = (v0[fi, 0] * w1 - v0[fi, 1] * w0) / den[fi]
    eps = 1e-12
    inside = (s_ >= -eps) & (t_ >= -eps) & (s_ + t_ <= 1 + eps)
    depth = (1 - s_ - t_) * tp[fi, 0, 0] + s_ * tp[fi, 1, 0] + t_ * tp[fi, 2, 0]
    dist = depth - op[ri, 0]
    hit = inside & (dist >= 0) & (dist <= max_distance)
    ri, fi, dist = ri[hit], fi[hit], dist[hit]
    if len(ri) == 0:
        return np.full((len(op), 0), np.inf), np.zeros((len(op), 0), dtype=np.int64)
    k = np.lexsort((dist, ri))
    ri, fi, dist = ri[k], fi[k], dist[k]
    if ((ri[1:] == ri[:-1]) & (dist[1:] == dist[:-1])).any():
        return None
    counts = np.bincount(ri, minlength=len(op))
    col = np.arange(len(ri)) - np.repeat(np.cumsum(counts) - counts, counts)
    out = np.full((len(op), int(counts.max())), np.inf)
    order = np.zeros(out.shape, dtype=np.int64)
    out[ri, col] = dist
    order[ri, col] = fi
    return out, order


_GENERIC = np.array([0.8017, 0.3341, 0.4957])

_COLLIDERS: weakref.WeakKeyDictionary[Mesh, MeshCollider] = weakref.WeakKeyDictionary()


def use_collider(mesh: Mesh, found: MeshCollider) -> None:
    """Make ``found`` the collider :func:`collider` returns for ``mesh`` (benchmarks compare
    collider settings this way)."""
    _COLLIDERS[mesh] = found


def collider(mesh: Mesh) -> MeshCollider:
    """The :class:`MeshCollider` of ``mesh``, built on first use and kept while the mesh lives."""
    found = _COLLIDERS.get(mesh)
    if found is None:
        found = MeshCollider(mesh)
        _COLLIDERS[mesh] = found
    return found


def _rows_at(a: np.ndarray, m: np.ndarray) -> FloatArray:
    """``a (q, 3, 3) @ m (3, 3)`` as one 2-D product of the ``3 q`` rows: the same bits as the
    stacked product (its items are 3-row products, and the rows of a matrix product do not
    depend on the other rows from two rows up; a single row is BLAS's vector product), without
    its ``q`` small products."""
    return (a.reshape(-1, 3) @ m).reshape(a.shape)
