"""Spectral refinement of a correspondence: functional maps upsampled by ZoomOut.

ZoomOut (Melzi, Ren, Rodola, Sharma, Wonka, Ovsjanikov, "ZoomOut: Spectral Upsampling for
Efficient Shape Correspondence", ACM TOG 38(6), 2019) refines a pointwise map between two shapes
by alternating, for a growing number k of Laplace-Beltrami eigenfunctions, between the functional
map it induces and the pointwise map that functional map induces. Here it starts from the Markov
network's map of the demo samples (:func:`graspcore.correspondence.correspond`), so it stays in
the basin the MRF chose -- its yaw and its left/right orientation -- and only straightens the map
locally and globally where the two surfaces differ by a smooth, non-isometric change (a stretch, a
longer part, a bulge).

Steps, each bounded by the parameters, not by the mesh:

1. **A coarse copy of each mesh** (:func:`cluster_mesh`): about ``nodes`` cluster centres (the
   given sample vertices plus vertices nearest to area-uniform random points, seeded), every vertex
   joined to its nearest centre *along the mesh* (one multi-source Dijkstra on
   :func:`graspcore.features.connected_graph`, the clustering of
   :func:`graspcore.features.geodesic_matrix`), and one coarse triangle for each mesh face whose
   corners lie in three different clusters. Clusters follow the surface, so a thin wall's two
   sides stay apart. The coarse triangles may be non-manifold; the intrinsic Laplacian below
   handles that.
2. **Eigenbasis** (:func:`spectral_basis`): the intrinsic-Delaunay cotangent Laplacian L and the
   lumped mass matrix M of the coarse mesh (robust-laplacian, Sharp & Crane, "A Laplacian for
   Nonmanifold Triangle Meshes", SGP 2020; its tufted cover accepts non-manifold and
   non-watertight input), positions scaled to unit area, and the ``k`` smallest eigenpairs of
   ``L phi = lambda M phi`` by ARPACK in shift-invert mode (``scipy.sparse.linalg.eigsh``, sigma
   -0.01, a fixed start vector: deterministic). Eigenvectors are M-orthonormal.
3. **Initial functional map** from the given point pairs (demo sample -> new vertex, both
   centres of their coarse meshes): ``C0 = argmin || Phi_N[b, :k0] C - Phi_D[a, :k0] ||^2`` (a
   small ridge), k0 = ``k_start``.
4. **ZoomOut** (:func:`zoomout`, in ZoomOut's direction, new -> demo): for k = k0, k0 + step,
   ..., k_max: every new node x takes the demo node whose spectral embedding ``Phi_D[y, :k]`` is
   nearest to ``Phi_N[x, :k] C`` (scipy ``cKDTree``); then ``C = Phi_N[:, :k']^T M_N
   Phi_D[T, :k']`` with k' the next size (the projection of the pointwise map, Phi_N being
   M-orthonormal). At the end each demo sample takes the new node whose ``Phi_N C`` is nearest
   to its ``Phi_D`` (the other direction, demo -> new, lost on the stretches of the bench).
5. :func:`graspcore.correspondence.correspond` then snaps these images to the full-resolution
   mesh with its affine refinement (the same as after BP).

The demo's coarse mesh and basis depend only on the demo and the parameters, so a service can
compute them once per demo (:func:`spectral_basis` is a pure function of its inputs).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

from graspcore.errors import GraspError
from graspcore.features import area_samples, connected_graph
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, IntArray, readonly

SIGMA = -0.01
"""Shift of the shift-invert eigensolve (unit-area meshes: the first nonzero eigenvalue is ~10)."""


@dataclass(frozen=True, eq=False)
class ClusterMesh:
    """A coarse copy of a mesh (arrays read-only).

    Attributes
    ----------
    centres : (m,) int64
        Mesh vertex at each node (the given vertices first, in their order).
    owner : (n,) int64
        Node of each mesh vertex (its nearest centre along the mesh).
    faces : (f, 3) int64
        Coarse triangles (node indices), one per mesh face spanning three clusters, deduplicated.
    """

    centres: IntArray
    owner: IntArray
    faces: IntArray


@dataclass(frozen=True, eq=False)
class SpectralBasis:
    """Laplace-Beltrami eigenbasis of a coarse copy of a mesh (arrays read-only).

    Attributes
    ----------
    cluster : ClusterMesh
    evals : (k,) float64
        Eigenvalues, ascending (unit-area scaling).
    evecs : (m, k) float64
        M-orthonormal eigenvectors, one row per node.
    mass : (m,) float64
        Lumped mass of each node (unit-area scaling; sums to about 1).
    seconds : dict[str, float]
        ``cluster``, ``laplacian``, ``eigsh``.
    """

    cluster: ClusterMesh
    evals: FloatArray
    evecs: FloatArray
    mass: FloatArray
    seconds: dict[str, float]

    @property
    def k(self) -> int:
        return int(self.evecs.shape[1])


def cluster_mesh(mesh: Mesh, nodes: int, *, include=None, seed: int = 0,
                 graph=None) -> ClusterMesh:
    """Cluster ``mesh`` into about ``nodes`` surface patches and triangulate their centres.

    Parameters
    ----------
    mesh : Mesh
    nodes : int
        About this many clusters (all vertices when the mesh has no more).
    include : (i,) int, optional
        Vertices that are centres (they come first, in this order; duplicates removed).
    seed : int
        Seeds the other centres.
    graph : scipy.sparse matrix, optional
        A precomputed :func:`graspcore.features.connected_graph` of ``mesh``.
    """
    n = mesh.n_vertices
    inc = np.zeros(0, dtype=np.int64) if include is None else np.asarray(include, dtype=np.int64)
    _, first = np.unique(inc, return_index=True)
    inc = inc[np.sort(first)]
    if nodes >= n:
        centres = np.concatenate([inc, np.setdiff1d(np.arange(n), inc)])
        owner = np.empty(n, dtype=np.int64)
        owner[centres] = np.arange(n)
    else:
        extra = mesh.nearest_vertices(area_samples(mesh, max(nodes - len(inc), 0), seed=seed + 11))
        extra = np.setdiff1d(np.unique(extra), inc)
        centres = np.concatenate([inc, extra])
        g = connected_graph(mesh) if graph is None else graph
        _, _, src = csgraph.dijkstra(g, directed=False, indices=centres, min_only=True,
                                     return_predecessors=True)
        pos = np.full(n, -1, dtype=np.int64)
        pos[centres] = np.arange(len(centres))
        owner = pos[src]
        if (owner < 0).any():  # unreachable vertices (cannot happen on a connected graph)
            bad = np.flatnonzero(owner < 0)
            owner[bad] = cKDTree(mesh.vertices[centres]).query(mesh.vertices[bad])[1]
    f = owner[np.asarray(mesh.faces)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    if len(f):
        _, keep = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
        f = f[np.sort(keep)]
    return ClusterMesh(readonly(np.asarray(centres, dtype=np.int64)),
                       readonly(np.asarray(owner, dtype=np.int64)),
                       readonly(np.asarray(f, dtype=np.int64).reshape(-1, 3)))


def spectral_basis(mesh: Mesh, *, nodes: int = 2000, k: int = 30, include=None, seed: int = 0,
                   graph=None) -> SpectralBasis:
    """The ``k`` lowest Laplace-Beltrami eigenpairs of a coarse copy of ``mesh`` (module doc).

    Nodes that no coarse triangle touches (a cluster too small to span a face) get the mass and
    stiffness of a point-cloud Laplacian neighbourhood instead, so M stays positive definite.

    Raises
    ------
    GraspError
        ``spectral_failed`` when the coarse mesh is too small for ``k`` eigenpairs or ARPACK
        does not converge.
    """
    import robust_laplacian  # lazy: only the spectral refinement needs it

    seconds: dict[str, float] = {}
    t = time.perf_counter()
    cm = cluster_mesh(mesh, nodes, include=include, seed=seed, graph=graph)
    seconds["cluster"] = time.perf_counter() - t
    m = len(cm.centres)
    if m < 10 or len(cm.faces) == 0:
        raise GraspError(f"a coarse mesh of {m} nodes and {len(cm.faces)} triangles is too "
                         "small for an eigenbasis", reason="spectral_failed")
    k = min(int(k), m - 2)  # a small mesh: fewer eigenpairs (ZoomOut uses the smaller basis)
    t = time.perf_counter()
    pts = np.asarray(mesh.vertices[cm.centres], dtype=np.float64)
    pts = (pts - pts.mean(axis=0)) / np.sqrt(max(mesh.area, 1e-300))
    used = np.zeros(m, dtype=bool)
    used[cm.faces.ravel()] = True
    L, M = robust_laplacian.mesh_laplacian(pts, np.asarray(cm.faces), mollify_factor=1e-5)
    L, M = L.tocsr(), M.tocsr()
    if not used.all():  # isolated nodes: a point-cloud Laplacian over their neighbours
        Lp, Mp = robust_laplacian.point_cloud_laplacian(pts, mollify_factor=1e-5, n_neighbors=8)
        iso = scipy.sparse.diags((~used).astype(np.float64))
        L = (L + iso @ Lp.tocsr() + Lp.tocsr() @ iso) * 1.0
        L = L - scipy.sparse.diags(np.asarray(L.sum(axis=1)).ravel())  # rows sum to 0 again
        M = M + iso @ Mp.tocsr()
    mass = np.asarray(M.diagonal(), dtype=np.float64)
    seconds["laplacian"] = time.perf_counter() - t
    t = time.perf_counter()
    v0 = np.random.default_rng(seed).uniform(0.5, 1.5, m)  # fixed start: deterministic
    try:
        # a few more than asked: Lanczos can miss one of a degenerate cluster (a surface of
        # revolution's cos/sin pairs, a sphere's 2l+1) at the end of the range
        extra = min(int(k) + max(4, int(k) // 5), m - 2)
        evals, evecs = sla.eigsh(L.tocsc(), k=extra, M=M.tocsc(), sigma=SIGMA, which="LM",
                                 v0=v0, tol=1e-8)
    except (sla.ArpackNoConvergence, RuntimeError) as exc:
        raise GraspError(f"eigensolve failed: {exc}", reason="spectral_failed") from exc
    order = np.argsort(evals)[: int(k)]
    evals, evecs = evals[order], evecs[:, order]
    # a fixed sign per eigenvector (ARPACK's is arbitrary): the largest |entry| positive
    flip = evecs[np.argmax(np.abs(evecs), axis=0), np.arange(evecs.shape[1])] < 0
    evecs[:, flip] *= -1.0
    seconds["eigsh"] = time.perf_counter() - t
    return SpectralBasis(cm, readonly(evals), readonly(np.ascontiguousarray(evecs)),
                         readonly(mass), seconds)


def fit_functional_map(demo_rows: np.ndarray, new_rows: np.ndarray, *,
                       ridge: float = 1e-3) -> FloatArray:
    """(k, k) C minimising ``||demo_rows C - new_rows||^2 + ridge ||C||^2`` (rows: point pairs)."""
    a = np.asarray(demo_rows, dtype=np.float64)
    b = np.asarray(new_rows, dtype=np.float64)
    lhs = a.T @ a + ridge * np.trace(a.T @ a) / max(a.shape[1], 1) * np.eye(a.shape[1])
    return np.linalg.solve(lhs, a.T @ b)


def zoomout(demo: SpectralBasis, new: SpectralBasis, demo_nodes: np.ndarray,
            new_nodes: np.ndarray, *, k_start: int = 8, k_end: int | None = None,
            step: int = 4, direction: str = "new_to_demo") -> tuple[IntArray, FloatArray]:
    """ZoomOut from point pairs ``demo_nodes[i] -> new_nodes[i]`` (node indices).

    ``direction="new_to_demo"`` (ZoomOut's own): every new node takes a demo node and
    ``C = Phi_N^T M_N Phi_D[T]`` maps new coefficients to demo ones; the demo nodes are then read
    out through C (each takes the new node whose ``Phi_N C`` is nearest to its ``Phi_D``).
    ``"demo_to_new"``: the same with the meshes' roles swapped.

    Returns
    -------
    image : (m_D,) int64
        New node of every demo node after the last size.
    C : (k, k) float64
        The last functional map.
    """
    kmax = min(demo.k, new.k) if k_end is None else min(int(k_end), demo.k, new.k)
    k = max(1, min(int(k_start), kmax))
    phi_d, phi_n = np.asarray(demo.evecs), np.asarray(new.evecs)
    if direction == "demo_to_new":
        src, dst, src_nodes, dst_nodes, mass = phi_d, phi_n, demo_nodes, new_nodes, demo.mass
    else:
        src, dst, src_nodes, dst_nodes, mass = phi_n, phi_d, new_nodes, demo_nodes, new.mass
    C = fit_functional_map(src[src_nodes, :k], dst[dst_nodes, :k])
    while True:
        emb = src[:, :k] @ C
        t_map = cKDTree(dst[:, :k]).query(emb)[1].astype(np.int64)
        if k >= kmax:
            break
        k = min(k + int(step), kmax)
        C = src[:, :k].T @ (np.asarray(mass)[:, None] * dst[t_map, :k])
    if direction == "demo_to_new":
        return t_map, C
    return cKDTree(emb).query(phi_d[:, :k])[1].astype(np.int64), C


def spectral_refine(demo_mesh: Mesh, new_mesh: Mesh, demo_vertices: np.ndarray,
                    new_vertices: np.ndarray, *, nodes: int = 2000, k_start: int = 8,
                    k_end: int = 30, step: int = 4, seed: int = 0,
                    direction: str = "new_to_demo",
                    demo_basis: SpectralBasis | None = None,
                    seconds: dict[str, float] | None = None) -> IntArray:
    """New-mesh vertex of each of ``demo_vertices`` after ZoomOut from the pairs given.

    Parameters
    ----------
    demo_mesh, new_mesh : Mesh
    demo_vertices, new_vertices : (s,) int
        The initial map (the MRF's, refined): demo vertex -> new vertex.
    nodes, k_start, k_end, step
        Coarse mesh size and ZoomOut schedule (see :class:`CorrespondenceParams`).
    demo_basis : SpectralBasis, optional
        A precomputed ``spectral_basis(demo_mesh, nodes=nodes, k=k_end, include=demo_vertices)``.
    seconds : dict, optional
        Receives ``spectral_basis`` and ``zoomout`` times.
    """
    t = time.perf_counter()
    dv = np.asarray(demo_vertices, dtype=np.int64)
    nv = np.asarray(new_vertices, dtype=np.int64)
    db = demo_basis if demo_basis is not None else spectral_basis(
        demo_mesh, nodes=nodes, k=k_end, include=dv, seed=seed)
    nb = spectral_basis(new_mesh, nodes=nodes, k=k_end, include=nv, seed=seed + 1)
    t_basis = time.perf_counter() - t
    t = time.perf_counter()
    d_nodes = np.asarray(db.cluster.owner)[dv]
    n_nodes = np.asarray(nb.cluster.owner)[nv]
    image, _ = zoomout(db, nb, d_nodes, n_nodes, k_start=k_start, k_end=k_end, step=step,
                       direction=direction)
    out = np.asarray(nb.cluster.centres)[image[d_nodes]]
    if seconds is not None:
        seconds["spectral_basis"] = t_basis
        seconds["zoomout"] = time.perf_counter() - t
    return readonly(np.asarray(out, dtype=np.int64))
