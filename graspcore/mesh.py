"""The validated triangle mesh every stage works on, and the geometric queries they share.

A :class:`Mesh` wraps a cleaned :class:`trimesh.Trimesh` (build one with
:func:`graspcore.mesh_io.load_mesh` or :func:`graspcore.mesh_io.mesh_from_arrays`). Its arrays are
read-only and its derived quantities are computed once, on first use.

Conventions (DESIGN.md section 3): metres, +z up; the centre of mass is the volume centroid for a
watertight mesh and the area centroid otherwise; ``rho`` is the largest distance from the centre of
mass to a vertex, and the torque scale of the wrench space is ``1 / rho``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse
import trimesh

from graspcore.constants import TOL
from graspcore.typed import FloatArray, IntArray, readonly


@dataclass(frozen=True)
class ClosestPoints:
    """Closest surface points of a set of query points.

    Attributes
    ----------
    face : (q,) int64
        Index of the face holding each closest point.
    position : (q, 3) float64
        The closest surface point.
    normal : (q, 3) float64
        Outward unit normal of that face.
    distance : (q,) float64
        Distance from each query point to its closest point.
    """

    face: IntArray
    position: FloatArray
    normal: FloatArray
    distance: FloatArray


class Mesh:
    """A cleaned, read-only triangle mesh with cached geometric properties.

    Parameters
    ----------
    tm : trimesh.Trimesh
        An already cleaned mesh (see :func:`graspcore.mesh_io.mesh_from_arrays`). It is copied.
    """

    def __init__(self, tm: trimesh.Trimesh) -> None:
        self._tm = trimesh.Trimesh(
            vertices=np.array(tm.vertices, dtype=np.float64),
            faces=np.array(tm.faces, dtype=np.int64),
            process=False,
            validate=False,
        )

    # -- basic arrays --------------------------------------------------------------------------
    @cached_property
    def vertices(self) -> FloatArray:
        """(n, 3) float64 vertex positions."""
        return readonly(np.array(self._tm.vertices, dtype=np.float64))

    @cached_property
    def faces(self) -> IntArray:
        """(m, 3) int64 triangle vertex indices, wound so that normals point outward."""
        return readonly(np.array(self._tm.faces, dtype=np.int64))

    @property
    def trimesh(self) -> trimesh.Trimesh:
        """A copy of the underlying :class:`trimesh.Trimesh` (safe to modify)."""
        return self._tm.copy()

    @property
    def n_vertices(self) -> int:
        return len(self._tm.vertices)

    @property
    def n_faces(self) -> int:
        return len(self._tm.faces)

    def __repr__(self) -> str:
        return (
            f"Mesh(vertices={self.n_vertices}, faces={self.n_faces}, "
            f"watertight={self.watertight}, area={self.area:.4g})"
        )

    # -- properties ----------------------------------------------------------------------------
    @cached_property
    def watertight(self) -> bool:
        """True when every edge is shared by exactly two consistently wound faces."""
        return bool(self._tm.is_watertight and self._tm.is_winding_consistent)

    @cached_property
    def area(self) -> float:
        """Total surface area in m^2."""
        return float(self._tm.area)

    @cached_property
    def face_areas(self) -> FloatArray:
        """(m,) float64 face areas."""
        return readonly(np.array(self._tm.area_faces, dtype=np.float64))

    @cached_property
    def volume(self) -> float:
        """Enclosed volume in m^3 for a watertight mesh, else 0."""
        return float(abs(self._tm.volume)) if self.watertight else 0.0

    @cached_property
    def area_centroid(self) -> FloatArray:
        """(3,) area-weighted centroid of the surface."""
        w = self.face_areas
        return readonly(
            np.asarray(w @ self._tm.triangles_center / w.sum(), dtype=np.float64)
        )

    @cached_property
    def center_of_mass(self) -> FloatArray:
        """(3,) volume centroid when watertight (uniform density), else the area centroid."""
        if self.watertight and self._tm.volume > TOL.zero_area**1.5:
            return readonly(np.array(self._tm.center_mass, dtype=np.float64))
        return self.area_centroid

    @cached_property
    def rho(self) -> float:
        """Largest distance from the centre of mass to a vertex (m); torque scale is 1/rho."""
        return float(np.linalg.norm(self.vertices - self.center_of_mass, axis=1).max())

    @cached_property
    def scale(self) -> float:
        """sqrt(area): the length scale used to normalise correspondence errors."""
        return float(np.sqrt(self.area))

    @cached_property
    def bounds(self) -> FloatArray:
        """(2, 3) axis-aligned bounding box, min row then max row."""
        return readonly(np.array(self._tm.bounds, dtype=np.float64))

    @cached_property
    def _face_cross(self) -> FloatArray:
        """(m, 3) cross products of each face's edges: 2 x area x unit normal."""
        tri = self.vertices[self.faces]
        return np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])

    @cached_property
    def face_normals(self) -> FloatArray:
        """(m, 3) outward unit face normals.

        Computed in float64 from the edge cross product, so sliver faces that trimesh leaves
        without a normal still get theirs; a face of exactly zero area takes the mean of its
        vertices' normals.
        """
        c = self._face_cross
        norm = np.linalg.norm(c, axis=1)
        n = np.zeros_like(c)
        ok = norm > 0
        n[ok] = c[ok] / norm[ok, None]
        if not ok.all():
            fill = self.vertex_normals[self.faces[~ok]].sum(axis=1)
            n[~ok] = fill / np.maximum(np.linalg.norm(fill, axis=1, keepdims=True), 1e-300)
        return readonly(n)

    @cached_property
    def vertex_normals(self) -> FloatArray:
        """(n, 3) outward unit vertex normals: incident unit face normals weighted by the face
        angle at the vertex (trimesh's convention).

        A vertex whose incident faces cancel or have no area takes the mean of its edge
        neighbours' normals.
        """
        c = self._face_cross
        norm = np.linalg.norm(c, axis=1, keepdims=True)
        unit = np.divide(c, norm, out=np.zeros_like(c), where=norm > 0)
        tri = self.vertices[self.faces]
        acc = np.zeros((self.n_vertices, 3))
        for k in range(3):
            a = tri[:, (k + 1) % 3] - tri[:, k]
            b = tri[:, (k + 2) % 3] - tri[:, k]
            angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
            np.add.at(acc, self.faces[:, k], angle[:, None] * unit)
        norm = np.linalg.norm(acc, axis=1)
        bad = norm <= 1e-300
        acc[~bad] /= norm[~bad, None]
        if bad.any():
            adj = self.vertex_adjacency.copy()
            adj.data[:] = 1.0
            for _ in range(3):  # a few rounds of neighbour averaging reach every isolated case
                fill = adj[np.flatnonzero(bad)] @ acc
                fnorm = np.linalg.norm(fill, axis=1)
                good = fnorm > 1e-300
                idx = np.flatnonzero(bad)[good]
                acc[idx] = fill[good] / fnorm[good, None]
                bad[idx] = False
                if not bad.any():
                    break
            acc[bad] = [0.0, 0.0, 1.0]
        return readonly(acc)

    @cached_property
    def edges(self) -> IntArray:
        """(e, 2) int64 unique undirected edges."""
        return readonly(np.array(self._tm.edges_unique, dtype=np.int64))

    @cached_property
    def edge_lengths(self) -> FloatArray:
        """(e,) float64 lengths of :attr:`edges`."""
        return readonly(np.array(self._tm.edges_unique_length, dtype=np.float64))

    @cached_property
    def vertex_adjacency(self) -> scipy.sparse.csr_matrix:
        """(n, n) symmetric sparse matrix of edge lengths (0 where no edge)."""
        e, w, n = self.edges, self.edge_lengths, self.n_vertices
        a = scipy.sparse.coo_matrix(
            (np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                      np.concatenate([e[:, 1], e[:, 0]]))),
            shape=(n, n),
        )
        return a.tocsr()

    @cached_property
    def vertex_neighbors(self) -> list[IntArray]:
        """For each vertex, the int64 indices of its edge neighbours."""
        adj = self.vertex_adjacency
        return [adj.indices[adj.indptr[i] : adj.indptr[i + 1]] for i in range(self.n_vertices)]

    @cached_property
    def content_hash(self) -> str:
        """sha256 hex digest of the geometry (vertices rounded to 0.1 um, faces).

        The same geometry stored in another file format hashes the same as long as the format
        keeps coordinates to that precision and the vertex and face order.
        """
        h = hashlib.sha256()
        v = np.round(self.vertices, TOL.hash_digits) + 0.0  # +0.0 folds -0.0 into 0.0
        h.update(np.ascontiguousarray(v, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(self.faces, dtype="<i8").tobytes())
        return h.hexdigest()

    # -- queries -------------------------------------------------------------------------------
    def closest_points(self, points: np.ndarray) -> ClosestPoints:
        """Closest surface points, their faces and outward normals.

        Parameters
        ----------
        points : (q, 3) float
            Query points.
        """
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        position, distance, face = trimesh.proximity.closest_point(self._tm, q)
        face = np.asarray(face, dtype=np.int64)
        return ClosestPoints(
            face=readonly(face),
            position=readonly(np.asarray(position, dtype=np.float64)),
            normal=readonly(np.array(self.face_normals[face])),
            distance=readonly(np.asarray(distance, dtype=np.float64)),
        )

    def opposite_points(self, points: np.ndarray, normals: np.ndarray, *,
                        min_depth: float = 1e-4) -> tuple[IntArray, FloatArray, FloatArray]:
        """Where a ray from each surface point into the object, along its inward normal, first
        leaves the material: the opposite side of an antipodal pair (Dex-Net 1.0's sampling).

        Each ray starts 1e-5 m outside ``points`` (q, 3) and runs along ``-normals`` (outward
        unit normals); its first hit farther than ``min_depth`` (m) along the ray counts (the
        point's own face is skipped that way; the first of equal hits in trimesh's order).

        Returns
        -------
        index : (h,) int
            The points (rows of ``points``) whose ray hits, increasing.
        position, normal : (h, 3) float
            The hit and the outward normal of the face hit, for each of ``index``.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        empty = np.zeros((0, 3))
        if len(p) == 0:
            return readonly(np.zeros(0, dtype=np.int64)), readonly(empty), readonly(empty)
        loc, ray, tri = self._tm.ray.intersects_location(p - 1e-5 * n, -n, multiple_hits=True)
        ray = np.asarray(ray, dtype=np.int64)
        loc = np.asarray(loc, dtype=np.float64).reshape(-1, 3)
        depth = np.einsum("ij,ij->i", loc - p[ray], -n[ray])
        keep = np.flatnonzero(depth > min_depth)
        order = keep[np.lexsort((depth[keep], ray[keep]))]  # stable: by ray, then depth
        index, first = np.unique(ray[order], return_index=True)
        hit = order[first]
        return (readonly(index), readonly(loc[hit]),
                readonly(np.array(self.face_normals[np.asarray(tri, dtype=np.int64)[hit]])))

    def nearest_vertices(self, points: np.ndarray) -> IntArray:
        """(q,) index of the vertex nearest (Euclidean) to each of ``points`` (q, 3)."""
        return readonly(np.asarray(self._kdtree.query(np.asarray(points).reshape(-1, 3))[1],
                                   dtype=np.int64))

    @cached_property
    def _kdtree(self):
        from scipy.spatial import cKDTree

        return cKDTree(self.vertices)

    def transformed(self, matrix: np.ndarray) -> Mesh:
        """A copy moved by the (4, 4) homogeneous ``matrix`` (normals kept outward)."""
        tm = self.trimesh
        tm.apply_transform(np.asarray(matrix, dtype=np.float64))  # flips winding if det < 0
        return Mesh(tm)
