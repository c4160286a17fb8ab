"""Grasp adaptation: transfer demo contacts through a correspondence, then hill-climb (thesis 7.1).

1. Each demo contact goes to its nearest demo vertex, which is one of the correspondence's demo
   sample vertices (the demo sampling includes the contact vertices, DESIGN.md section 3); the
   initial contact on the new mesh is the new-mesh vertex assigned to that sample.
2. Hill climbing over *neighbour grasps*: every contact stays or moves to an adjacent node of a
   :class:`SearchGraph`, a coarse graph over the new mesh whose spacing is a fraction of the
   object size ``rho`` (so a 100k-vertex scan does not take a thousand tiny steps). The
   neighbour with the best score is taken while the score improves; the search stops when
   ``epsilon_L1 > epsilon``, at a local maximum, or after ``max_rounds`` rounds.

:func:`adapt_grasp` does both for one demo grasp (with :func:`snap_contacts` and the shape
reference in between); :func:`graspcore.pipeline.adapt` calls it for every grasp it tries.

Neighbourhoods. The thesis allows every combination of stay/move, ``(deg + 1)^c - 1`` grasps per
round (about 340 for three contacts, 2400 for four). ``moves="single"`` (the default) moves one
contact at a time, ``c * deg`` grasps; ``"pairs"`` adds every simultaneous move of two contacts;
``"all"`` is the thesis's full neighbourhood, refused above ``max_neighbours`` grasps.

Search. The climb is greedy (the thesis's): it ends at the first local maximum. With
``search="best_first"`` a climb that ends below ``epsilon`` goes on best-first over the same
neighbourhood (:func:`hill_climb`): the evaluated grasps are a frontier, the unexpanded one of
highest quality is expanded next and the shape penalty only breaks near-ties, within
``expansions`` nodes. :func:`graspcore.pipeline.adapt` runs it only after every candidate
failed with the greedy climb (``AdaptParams.search``; not the default,
``bench/results/adaptation.md``).

Shape keeping (thesis 7.2-7.3 failure modes: contacts that wander until the grasp no longer
resembles the demo). With a :class:`GraspShape` reference the score is
``epsilon_L1 - shape_weight * shape_penalty``, where the penalty is the mean change of the
contacts' pairwise distances (as fractions of ``rho``) plus the mean change of their heights (as
fractions of the object's height) relative to the demo grasp. ``max_drift`` additionally excludes
neighbours that move any contact farther than ``max_drift * rho`` from its transferred position.

Contacts are always mesh vertices with the mesh's outward vertex normals. Neighbour grasps are
evaluated together with :func:`graspcore.quality.epsilon_l1_batch`, whose ``beat`` bound skips
those that cannot improve on the current grasp, in chunks of ``WORK.neighbour_chunk``; a contact
has at most ``WORK.search_options`` moves (the nearest), so a round's work is bounded whatever
the mesh's vertex degrees (:class:`graspcore.constants.WorkLimits`).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TypedDict, Unpack

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import dijkstra

from graspcore.constants import GRASP, WORK
from graspcore.errors import GraspSpecError, invalid_parameter
from graspcore.mesh import Mesh
from graspcore.quality import epsilon_l1_batch, primitive_wrenches
from graspcore.typed import FloatArray, IntArray, readonly

MOVES = ("single", "pairs", "all")
"""Neighbourhood kinds accepted by :func:`hill_climb`."""

SNAP_RADIUS = 0.15
"""Default :func:`snap_contacts` radius, fraction of rho (bench/adaptation.py --snap-sweep)."""

TIE_TOLERANCE = 0.05
"""With ``shape_tie_break``, neighbours within this fraction of the best quality count as ties."""

SEARCHES = ("greedy", "best_first")
"""Values of :func:`hill_climb`'s ``search``."""

STOP_REASONS = ("epsilon_reached", "local_maximum", "max_rounds")
"""Values of :attr:`AdaptedGrasp.stop_reason`."""


# -- results -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AdaptedGrasp:
    """A grasp adapted to a new mesh, with the search's diagnostics.

    Attributes
    ----------
    vertices : (c,) int64
        New-mesh vertex of each contact (-1 where :func:`graspcore.pipeline.adapt` refined a
        coarse mesh and the contact is at an added vertex, on one of its faces).
    positions : (c, 3) float64
        Their positions.
    normals : (c, 3) float64
        Their outward unit vertex normals (:func:`contact_normals`).
    initial_epsilon, final_epsilon : float
        epsilon_L1 of the transferred grasp and of the returned one.
    rounds : int
        Hill-climbing moves taken.
    evaluations : int
        Grasp-quality evaluations (including the initial grasp).
    stop_reason : str
        One of :data:`STOP_REASONS`.
    label : str
        The demo grasp's label.
    initial_vertices : (c,) int64
        The transferred contacts (where the correspondence put them).
    drift : (c,) float64
        Distance of each contact from its transferred position, as a fraction of ``rho``.
    shape_penalty : float
        Shape change against the demo grasp (see :func:`shape_penalty`); NaN without a reference.
    seconds : float
    regions : tuple of str
        The demonstrated region of each contact (:mod:`graspcore.regions`: a demo part name or
        ``"patch"``); empty when regions were not used (``method="thesis"``).
    in_region : tuple of bool
        Whether each contact lies in the correspondence image of its region.
    found_in : tuple of str
        The demo region (part name, or ``"patch"``/``"outside"``) whose image each contact lies
        in.
    """

    vertices: IntArray
    positions: FloatArray
    normals: FloatArray
    initial_epsilon: float
    final_epsilon: float
    rounds: int
    evaluations: int
    stop_reason: str
    label: str = ""
    initial_vertices: IntArray = field(default_factory=lambda: readonly(np.zeros(0, np.int64)))
    drift: FloatArray = field(default_factory=lambda: readonly(np.zeros(0)))
    shape_penalty: float = float("nan")
    seconds: float = field(default=0.0, compare=False)
    regions: tuple[str, ...] = ()
    in_region: tuple[bool, ...] = ()
    found_in: tuple[str, ...] = ()

    @property
    def good(self) -> bool:
        """True when the final quality exceeds the thesis's 0.01."""
        return self.final_epsilon > GRASP.good_epsilon

    @property
    def max_drift(self) -> float:
        """Largest contact drift, as a fraction of ``rho`` (0 for no contacts)."""
        return float(self.drift.max()) if len(self.drift) else 0.0

    def to_json(self) -> dict:
        """Plain JSON types: contacts with vertex, position and normal, plus the diagnostics."""
        return {
            "label": self.label,
            "contacts": [
                {"vertex": int(v), "position": [float(x) for x in p],
                 "normal": [float(x) for x in n]}
                for v, p, n in zip(self.vertices, self.positions, self.normals, strict=True)
            ],
            "initial_epsilon": float(self.initial_epsilon),
            "final_epsilon": float(self.final_epsilon),
            "rounds": int(self.rounds),
            "evaluations": int(self.evaluations),
            "stop_reason": self.stop_reason,
            "initial_vertices": [int(v) for v in self.initial_vertices],
            "drift": [float(d) for d in self.drift],
            "shape_penalty": None if np.isnan(self.shape_penalty) else float(self.shape_penalty),
            "seconds": float(self.seconds),
            "regions": [
                {"region": r, "inside": bool(i), "found_in": f}
                for r, i, f in zip(self.regions, self.in_region, self.found_in, strict=True)
            ],
        }


@dataclass(frozen=True)
class SearchGraph:
    """A coarse graph over a mesh's vertices for the contact search.

    Nodes are mesh vertices about ``spacing`` apart (one per voxel of that size and normal
    direction, so the two sides of a thin wall keep their own nodes). Every mesh vertex belongs
    to its geodesically nearest node; two nodes are adjacent when a mesh edge joins their cells.

    Attributes
    ----------
    nodes : (g,) int64
        Mesh vertex of each node.
    indptr : (g + 1,) int64
    indices : (a,) int64
        CSR adjacency between nodes.
    owner : (n,) int64
        Node index of each mesh vertex.
    spacing : float
        Voxel size in metres.
    """

    nodes: IntArray
    indptr: IntArray
    indices: IntArray
    owner: IntArray
    spacing: float

    def neighbours(self, vertex: int) -> IntArray:
        """Mesh vertices a contact at ``vertex`` may move to (adjacent nodes, and its own node)."""
        k = int(self.owner[vertex])
        adj = self.nodes[self.indices[self.indptr[k] : self.indptr[k + 1]]]
        own = self.nodes[k]
        if own != vertex:
            adj = np.concatenate([[own], adj])
        return adj[adj != vertex]

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)


def search_graph(mesh: Mesh, spacing: float = 0.03) -> SearchGraph:
    """Build the contact-search graph of ``mesh``.

    Parameters
    ----------
    mesh : Mesh
    spacing : float
        Node spacing as a fraction of ``mesh.rho`` (0 < spacing <= 0.5). Meshes finer than this
        are coarsened; coarser meshes keep their vertices (one node per occupied voxel).

    Returns
    -------
    SearchGraph
    """
    if not (np.isfinite(spacing) and 0 < spacing <= 0.5):
        raise invalid_parameter("spacing", "in (0, 0.5] (a fraction of rho)", spacing)
    v, n = mesh.vertices, contact_normals(mesh)
    s = float(spacing) * mesh.rho
    lo = v.min(axis=0)
    cell = np.floor((v - lo) / s).astype(np.int64)
    axis = np.argmax(np.abs(n), axis=1)
    bucket = 2 * axis + (n[np.arange(len(n)), axis] < 0)
    key = np.concatenate([cell, bucket[:, None]], axis=1)
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    centre = lo + (cell + 0.5) * s
    d = np.linalg.norm(v - centre, axis=1)
    order = np.lexsort((d, group))
    first = np.ones(len(order), dtype=bool)
    first[1:] = group[order][1:] != group[order][:-1]
    nodes = np.sort(order[first]).astype(np.int64)

    adjacency = mesh.vertex_adjacency
    _, _, sources = dijkstra(
        adjacency, directed=False, indices=nodes, min_only=True, return_predecessors=True
    )
    node_index = np.full(len(v), -1, dtype=np.int64)
    node_index[nodes] = np.arange(len(nodes))
    owner = np.where(sources >= 0, node_index[np.maximum(sources, 0)], -1)
    lost = owner < 0
    if lost.any():  # a component without a node of its own: attach to the nearest node
        from scipy.spatial import cKDTree

        owner[lost] = cKDTree(v[nodes]).query(v[lost])[1]
    e = mesh.edges
    a, b = owner[e[:, 0]], owner[e[:, 1]]
    cross = a != b
    g = len(nodes)
    adj = scipy.sparse.coo_matrix(
        (np.ones(2 * int(cross.sum())), (np.concatenate([a[cross], b[cross]]),
                                         np.concatenate([b[cross], a[cross]]))),
        shape=(g, g),
    ).tocsr()
    adj.sum_duplicates()
    return SearchGraph(
        nodes=readonly(nodes),
        indptr=readonly(adj.indptr.astype(np.int64)),
        indices=readonly(adj.indices.astype(np.int64)),
        owner=readonly(owner.astype(np.int64)),
        spacing=s,
    )


def vertex_graph(mesh: Mesh) -> SearchGraph:
    """The mesh's own vertex graph as a :class:`SearchGraph` (thesis 7.1: a contact stays or
    moves to a neighbour vertex); every vertex is a node, adjacent along the mesh edges."""
    n = mesh.n_vertices
    e = mesh.edges
    adj = scipy.sparse.coo_matrix(
        (np.ones(2 * len(e)), (np.concatenate([e[:, 0], e[:, 1]]),
                               np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n)).tocsr()
    adj.sum_duplicates()
    every = np.arange(n, dtype=np.int64)
    return SearchGraph(nodes=readonly(every), indptr=readonly(adj.indptr.astype(np.int64)),
                       indices=readonly(adj.indices.astype(np.int64)),
                       owner=readonly(every.copy()),
                       spacing=float(np.median(mesh.edge_lengths)) if len(e) else 0.0)


def contact_normals(mesh: Mesh) -> FloatArray:
    """(n, 3) outward unit normals for contacts at each vertex.

    The mesh's vertex normals, except where one is not a unit vector (a vertex whose incident
    faces cancel, or whose faces are all too thin for trimesh to give a normal, as some CAD
    exports have): there the normal of the closest face, else of the nearest good vertex.
    """
    n = np.array(mesh.vertex_normals, dtype=np.float64)

    def invalid(x: np.ndarray) -> np.ndarray:
        norm = np.linalg.norm(x, axis=1)
        return ~np.isfinite(norm) | (np.abs(norm - 1.0) > 1e-6)

    bad = invalid(n)
    if bad.any():
        n[bad] = mesh.closest_points(mesh.vertices[bad]).normal
        bad = invalid(n)
    if bad.any() and not bad.all():  # only degenerate faces there: the nearest good vertex's
        from scipy.spatial import cKDTree

        good = np.flatnonzero(~bad)
        n[bad] = n[good[cKDTree(mesh.vertices[good]).query(mesh.vertices[bad])[1]]]
    return readonly(n)


# -- shape keeping -------------------------------------------------------------------------------
@dataclass(frozen=True)
class GraspShape:
    """Size-free signature of a grasp: what "resembles the demo" means here.

    Attributes
    ----------
    distances : (c, c) float64
        Pairwise contact distances divided by the object's ``rho``.
    heights : (c,) float64
        Contact heights as fractions of the object's height, ``(z - z_min) / (z_max - z_min)``.
    """

    distances: FloatArray
    heights: FloatArray


def _frame(mesh: Mesh) -> tuple[float, float, float]:
    zmin, zmax = float(mesh.bounds[0, 2]), float(mesh.bounds[1, 2])
    return mesh.rho, zmin, max(zmax - zmin, 1e-12)


def grasp_shape(mesh: Mesh, positions: np.ndarray) -> GraspShape:
    """The :class:`GraspShape` of contacts ``positions`` (c, 3) on ``mesh``."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    rho, zmin, height = _frame(mesh)
    dist = np.linalg.norm(p[:, None] - p[None], axis=2) / rho
    return GraspShape(readonly(dist), readonly((p[:, 2] - zmin) / height))


def shape_penalty(reference: GraspShape, mesh: Mesh, positions: np.ndarray) -> FloatArray:
    """Shape change of candidate grasps against ``reference``.

    Parameters
    ----------
    reference : GraspShape
        The demo grasp's shape (c contacts).
    mesh : Mesh
        The new mesh (its ``rho`` and height set the scale).
    positions : (b, c, 3) float
        Candidate grasps.

    Returns
    -------
    penalty : (b,) float64
        Mean absolute change of the pairwise distances (fractions of ``rho``) plus the mean
        absolute change of the heights (fractions of the object height).
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    rho, zmin, height = _frame(mesh)
    c = p.shape[1]
    if c != len(reference.heights):
        raise GraspSpecError(f"reference has {len(reference.heights)} contacts, grasps have {c}")
    iu = np.triu_indices(c, 1)
    dist = np.linalg.norm(p[:, iu[0]] - p[:, iu[1]], axis=2) / rho
    dd = np.abs(dist - reference.distances[iu]).mean(axis=1) if len(iu[0]) else 0.0
    dh = np.abs((p[:, :, 2] - zmin) / height - reference.heights).mean(axis=1)
    return np.asarray(dd + dh, dtype=np.float64)


# -- quality --------------------------------------------------------------------------------------
def outside_distance(
    positions: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    torque_scale: float,
    *,
    friction: float = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    iterations: int = 64,
) -> FloatArray:
    """Approximate distance from the origin to the wrench hull of each grasp (0 when inside).

    epsilon_L1 is 0 for every grasp without force closure, which leaves hill climbing on a
    plateau; this distance says how far from force closure such a grasp is, and is the
    search's tie-break there. Frank-Wolfe (Gilbert's algorithm) from the wrench mean: the
    result is an upper bound that tightens with ``iterations``.

    Parameters
    ----------
    positions, normals : (b, c, 3) float
    center : (3,) float
    torque_scale : float

    Returns
    -------
    distance : (b,) float64
    """
    p = np.asarray(positions, dtype=np.float64)
    b, c = p.shape[:2]
    w = primitive_wrenches(p.reshape(-1, 3), np.asarray(normals).reshape(-1, 3), center,
                           torque_scale, friction, cone_edges).reshape(b, c * cone_edges, 6)
    x = w.mean(axis=1)
    for _ in range(iterations):
        s = w[np.arange(b), np.argmin(np.einsum("bmk,bk->bm", w, x), axis=1)]
        d = x - s
        dd = np.einsum("bk,bk->b", d, d)
        t = np.clip(np.einsum("bk,bk->b", x, d) / np.maximum(dd, 1e-300), 0.0, 1.0)
        x = x - t[:, None] * d
    return np.linalg.norm(x, axis=1)


# -- transfer ------------------------------------------------------------------------------------
def transfer_contacts(
    demo_mesh: Mesh,
    positions: np.ndarray,
    demo_vertices: np.ndarray,
    new_vertices: np.ndarray,
) -> tuple[IntArray, FloatArray]:
    """Map demo contacts to new-mesh vertices through a correspondence.

    Parameters
    ----------
    demo_mesh : Mesh
    positions : (c, 3) float
        Demo contact positions.
    demo_vertices, new_vertices : (s,) int
        The correspondence: demo sample vertex ``demo_vertices[k]`` is assigned new-mesh vertex
        ``new_vertices[k]``.

    Returns
    -------
    vertices : (c,) int64
        Initial contacts on the new mesh.
    sample_gap : (c,) float64
        Distance (fraction of the demo's ``rho``) from each contact's nearest demo vertex to the
        sample used; 0 when the sampling included that vertex, as it should.
    """
    dv = np.asarray(demo_vertices, dtype=np.int64).reshape(-1)
    nv = np.asarray(new_vertices, dtype=np.int64).reshape(-1)
    if len(dv) != len(nv) or len(dv) == 0:
        raise GraspSpecError(
            f"correspondence needs equal, non-empty demo/new vertex lists, got {len(dv)}/{len(nv)}"
        )
    near = demo_mesh.nearest_vertices(np.asarray(positions, dtype=np.float64).reshape(-1, 3))
    sample_points = demo_mesh.vertices[dv]
    k = np.empty(len(near), dtype=np.int64)
    gap = np.zeros(len(near))
    for i, vtx in enumerate(near):
        hit = np.flatnonzero(dv == vtx)
        if len(hit):
            k[i] = hit[0]
        else:
            d = np.linalg.norm(sample_points - demo_mesh.vertices[vtx], axis=1)
            k[i] = int(np.argmin(d))
            gap[i] = d[k[i]] / demo_mesh.rho
    return readonly(nv[k]), readonly(gap)


def contact_signature(mesh: Mesh, positions: np.ndarray, normals: np.ndarray) -> FloatArray:
    """Yaw-invariant local signature of contacts: height fraction, n_z and radial normal.

    Parameters
    ----------
    mesh : Mesh
    positions, normals : (c, 3) float
        Contacts and outward unit normals.

    Returns
    -------
    signature : (c, 3) float64
        ``(z - z_min) / height``, the normal's vertical component, and its component along the
        horizontal direction from the vertical axis through the centre of mass to the contact
        (positive on an outer wall, negative on an inner one; 0 on the axis). All three are
        unchanged by rotation about z, translation and scale.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    _, zmin, height = _frame(mesh)
    radial = p[:, :2] - mesh.center_of_mass[:2]
    norm = np.linalg.norm(radial, axis=1, keepdims=True)
    radial = np.where(norm > 1e-9 * mesh.rho, radial / np.maximum(norm, 1e-300), 0.0)
    nr = (n[:, :2] * radial).sum(axis=1)
    return np.stack([(p[:, 2] - zmin) / height, n[:, 2], nr], axis=1)


def snap_contacts(
    mesh: Mesh,
    vertices: np.ndarray,
    signature: np.ndarray,
    radius: float = SNAP_RADIUS,
    allowed: np.ndarray | None = None,
) -> IntArray:
    """Move each transferred contact to the nearby vertex that best matches its demo signature.

    A correspondence that is right to within a wall's thickness can still put a contact on the
    inner wall of a glass (normal reversed) or on the underside of a cap; within ``radius *
    rho`` of the transferred vertex this picks the vertex minimising
    ``|dh| + |d n_z| + |d n_r| + 0.1 * distance / (radius * rho)`` against the demo contact's
    :func:`contact_signature` (the last term keeps ties at the transferred place).

    Parameters
    ----------
    mesh : Mesh
    vertices : (c,) int
        Transferred contacts.
    signature : (c, 3) float
        The demo contacts' signatures (on the demo mesh).
    radius : float
        Search radius, fraction of rho (0 returns ``vertices`` unchanged).
    allowed : (c, n) bool, optional
        Contact i may only snap to vertices where ``allowed[i]`` (its region's image); a contact
        outside it with no allowed vertex within the radius chooses among the allowed vertices
        within the radius of the nearest one.

    Returns
    -------
    vertices : (c,) int64
    """
    v = np.asarray(vertices, dtype=np.int64).reshape(-1)
    if not (np.isfinite(radius) and radius >= 0):
        raise invalid_parameter("radius", "a number >= 0 (a fraction of rho)", radius)
    if radius == 0:
        return readonly(v.copy())
    tree = mesh._kdtree
    normals = contact_normals(mesh)
    r = radius * mesh.rho
    out = v.copy()
    for i, (u, sig) in enumerate(zip(v, np.asarray(signature), strict=True)):
        near = np.asarray(tree.query_ball_point(mesh.vertices[u], r), dtype=np.int64)
        if allowed is not None:
            near = near[allowed[i, near]]
            if len(near) == 0 and not allowed[i, u] and allowed[i].any():
                # outside its region with none of it within reach: the region's vertices within
                # the radius of its nearest one, chosen by the signature as below
                ok = np.flatnonzero(allowed[i])
                dist = np.linalg.norm(mesh.vertices[ok] - mesh.vertices[u], axis=1)
                near = ok[dist <= dist.min() + r]
        if len(near) == 0:
            continue
        s = contact_signature(mesh, mesh.vertices[near], normals[near])
        d = np.linalg.norm(mesh.vertices[near] - mesh.vertices[u], axis=1)
        cost = np.abs(s - sig).sum(axis=1) + 0.1 * d / r
        out[i] = near[int(np.argmin(cost))]
    return readonly(out)


# -- hill climbing -------------------------------------------------------------------------------
class ClimbOptions(TypedDict, total=False):
    """The search options of :func:`hill_climb` that :func:`adapt_grasp` passes on."""

    epsilon: float
    friction: float
    cone_edges: int
    graph: SearchGraph | None
    spacing: float
    max_rounds: int
    moves: str
    max_neighbours: int
    max_drift: float | None
    allowed: np.ndarray | None
    plain_quality: bool
    shape_tie_break: bool
    search: str
    expansions: int


def _neighbour_grasps(
    current: np.ndarray, options: Sequence[np.ndarray], moves: str, max_neighbours: int
) -> np.ndarray:
    """(b, c) candidate vertex sets that move at least one contact of ``current``."""
    c = len(current)
    out: list[np.ndarray] = []
    if moves in ("single", "pairs"):
        for i in range(c):
            if len(options[i]):
                g = np.repeat(current[None], len(options[i]), axis=0)
                g[:, i] = options[i]
                out.append(g)
        if moves == "pairs":
            for i, j in itertools.combinations(range(c), 2):
                if len(options[i]) and len(options[j]):
                    a, b = np.meshgrid(options[i], options[j], indexing="ij")
                    g = np.repeat(current[None], a.size, axis=0)
                    g[:, i], g[:, j] = a.ravel(), b.ravel()
                    out.append(g)
    else:
        count = int(np.prod([len(o) + 1 for o in options])) - 1
        if count > max_neighbours:
            raise GraspSpecError(
                f"moves='all' needs {count} neighbour grasps per round, more than "
                f"max_neighbours={max_neighbours}; use moves='pairs' or 'single'",
                reason="invalid_parameter",
            )
        choices = [np.concatenate([[current[i]], options[i]]) for i in range(c)]
        grid = np.stack(np.meshgrid(*choices, indexing="ij"), axis=-1).reshape(-1, c)
        out.append(grid[1:])  # row 0 is the current grasp (every contact stays)
    if not out:
        return np.zeros((0, c), dtype=np.int64)
    g = np.concatenate(out)
    s = np.sort(g, axis=1)
    distinct = (s[:, 1:] != s[:, :-1]).all(axis=1)  # two fingers on one vertex: not a grasp
    return g[distinct]


def hill_climb(
    mesh: Mesh,
    vertices: np.ndarray,
    *,
    epsilon: float = GRASP.good_epsilon,
    friction: float = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    graph: SearchGraph | None = None,
    spacing: float = 0.03,
    max_rounds: int = 30,
    moves: str = "single",
    max_neighbours: int = 4096,
    reference: GraspShape | None = None,
    shape_weight: float = 0.0,
    max_drift: float | None = None,
    label: str = "",
    allowed: np.ndarray | None = None,
    plain_quality: bool = False,
    shape_tie_break: bool = False,
    search: str = "greedy",
    expansions: int = 0,
) -> AdaptedGrasp:
    """Hill-climb contacts over neighbour grasps until epsilon_L1 exceeds ``epsilon``.

    Parameters
    ----------
    mesh : Mesh
        The new mesh.
    vertices : (c,) int
        Initial contact vertices (the transferred grasp).
    epsilon : float
        Stop once epsilon_L1 exceeds this (thesis: 0.01).
    graph : SearchGraph, optional
        Built with ``search_graph(mesh, spacing)`` when not given.
    spacing : float
        Search-graph spacing as a fraction of rho (used only when ``graph`` is None).
    max_rounds : int
        Bound on the number of moves.
    moves : {"single", "pairs", "all"}
        Neighbourhood (see the module docstring).
    max_neighbours : int
        Refuse ``moves="all"`` when a round would have more neighbour grasps than this.
    reference : GraspShape, optional
        Demo grasp shape; with ``shape_weight > 0`` the score is
        ``epsilon_L1 - shape_weight * shape_penalty``.
    shape_weight : float
        Weight of the shape penalty (>= 0).
    max_drift : float, optional
        Neighbours moving a contact farther than ``max_drift * rho`` from its initial position
        are not considered.
    label : str
        Carried into the result.
    allowed : (c, n) bool, optional
        Contact i may only move to vertices where ``allowed[i]`` (the image of its demonstrated
        region, :mod:`graspcore.regions`).
    plain_quality : bool
        Score a grasp by epsilon_L1 alone, 0 without force closure (the thesis). False: minus
        the distance to force closure where epsilon_L1 is 0 (:func:`outside_distance`), so the
        search can climb towards force closure instead of stopping on a plateau of zeros.
    shape_tie_break : bool
        Use the shape penalty only to choose among neighbours whose quality is within
        ``TIE_TOLERANCE`` (relative) of the best neighbour's, and move only when the quality
        improves: shape keeping then never stops a climb that can still raise epsilon (False:
        the penalty is subtracted from the score, which can stop the search early).
    search : {"greedy", "best_first"}
        ``greedy``: the climb above, ending at the first local maximum (the thesis).
        ``best_first``: when the climb ends below ``epsilon`` (a local maximum, or
        ``max_rounds``), a best-first search continues over the same neighbourhood, inside
        ``allowed`` and ``max_drift``: every grasp evaluated so far is a frontier node, the
        unexpanded one of highest quality (epsilon_L1, or minus the distance to force
        closure) is expanded next, the shape penalty breaking ties of quality only
        (:data:`TIE_TOLERANCE`), until a grasp exceeds ``epsilon`` or ``expansions`` nodes
        have been expanded. It returns the first grasp above ``epsilon``, else the best
        found (the greedy climb's end when nothing better turned up). A climb that already
        passes never searches, so grasps that pass after snapping are unchanged.
    expansions : int
        Budget of the best-first search (nodes expanded; 0: none).

    Returns
    -------
    AdaptedGrasp
    """
    t0 = time.perf_counter()
    v0 = np.asarray(vertices, dtype=np.int64).reshape(-1)
    _check_climb(mesh, v0, moves=moves, max_rounds=max_rounds, epsilon=epsilon,
                 shape_weight=shape_weight, max_drift=max_drift)
    if search not in SEARCHES:
        raise invalid_parameter("search", f"one of {', '.join(SEARCHES)}", search)
    if int(expansions) != expansions or expansions < 0:
        raise invalid_parameter("expansions", "an integer >= 0", expansions)
    if graph is None:
        graph = search_graph(mesh, spacing)
    if allowed is not None:
        allowed = np.asarray(allowed, dtype=bool)
        if allowed.shape != (len(v0), mesh.n_vertices):
            raise GraspSpecError(f"allowed must be ({len(v0)}, {mesh.n_vertices}) booleans, "
                                 f"got {allowed.shape}")
    scorer = _Scorer.on(mesh, friction=friction, cone_edges=cone_edges, reference=reference,
                        shape_weight=shape_weight, plain=plain_quality)
    climb = _climb(scorer, graph, v0, epsilon=epsilon, max_rounds=max_rounds, moves=moves,
                   max_neighbours=max_neighbours, max_drift=max_drift, allowed=allowed,
                   tie_break=shape_tie_break and reference is not None)
    if search == "best_first" and expansions > 0 and climb.epsilon <= epsilon:
        climb = _best_first(scorer, graph, v0, climb, epsilon=epsilon, moves=moves,
                            max_neighbours=max_neighbours, max_drift=max_drift,
                            allowed=allowed, expansions=int(expansions))
    p = scorer.vertices[climb.current]
    drift = np.linalg.norm(p - scorer.vertices[v0], axis=1) / mesh.rho
    return AdaptedGrasp(
        vertices=readonly(climb.current.copy()),
        positions=readonly(np.array(p)),
        normals=readonly(np.array(scorer.normals[climb.current])),
        initial_epsilon=max(climb.initial_epsilon, 0.0),
        final_epsilon=max(climb.epsilon, 0.0),
        rounds=climb.rounds,
        evaluations=climb.evaluations,
        stop_reason=climb.reason,
        label=label,
        initial_vertices=readonly(v0.copy()),
        drift=readonly(drift),
        shape_penalty=climb.penalty if reference is not None else float("nan"),
        seconds=time.perf_counter() - t0,
    )


def _check_climb(mesh: Mesh, v0: np.ndarray, *, moves: str, max_rounds: int, epsilon: float,
                 shape_weight: float, max_drift: float | None) -> None:
    """Raise :class:`GraspSpecError` naming the first bad argument of :func:`hill_climb`."""
    if len(v0) < 2 or (v0 < 0).any() or (v0 >= mesh.n_vertices).any():
        raise GraspSpecError(
            f"vertices must be >= 2 indices into the mesh's {mesh.n_vertices} vertices"
        )
    if moves not in MOVES:
        raise invalid_parameter("moves", f"one of {', '.join(MOVES)}", moves)
    if int(max_rounds) != max_rounds or max_rounds < 0:
        raise invalid_parameter("max_rounds", "an integer >= 0", max_rounds)
    if not (np.isfinite(epsilon) and epsilon >= 0):
        raise invalid_parameter("epsilon", "a finite number >= 0", epsilon)
    if not (np.isfinite(shape_weight) and shape_weight >= 0):
        raise invalid_parameter("shape_weight", "a finite number >= 0", shape_weight)
    if max_drift is not None and not (np.isfinite(max_drift) and max_drift > 0):
        raise invalid_parameter("max_drift", "a number > 0 or None", max_drift)


@dataclass(frozen=True, eq=False)
class _Scorer:
    """Scores of grasps (rows of contact vertices) on one mesh, for the hill climbing.

    ``score = quality - weight * penalty``: quality is epsilon_L1, or minus the distance to
    force closure where epsilon_L1 is 0 (:func:`outside_distance`); the penalty is the
    :func:`shape_penalty` against ``reference`` (0 without one, and then the weight is 0).
    """

    mesh: Mesh
    vertices: FloatArray
    normals: FloatArray
    center: FloatArray
    torque_scale: float
    friction: float
    cone_edges: int
    reference: GraspShape | None
    weight: float
    plain: bool = False

    @classmethod
    def on(cls, mesh: Mesh, *, friction: float, cone_edges: int,
           reference: GraspShape | None, shape_weight: float, plain: bool = False) -> _Scorer:
        return cls(mesh, mesh.vertices, contact_normals(mesh), mesh.center_of_mass,
                   1.0 / mesh.rho, friction, cone_edges, reference,
                   shape_weight if reference is not None else 0.0, plain)

    def penalty(self, g: np.ndarray) -> np.ndarray:
        if self.reference is None:
            return np.zeros(len(g))
        return shape_penalty(self.reference, self.mesh, self.vertices[g])

    def quality(self, g: np.ndarray, beat: float | None) -> np.ndarray:
        """epsilon_L1, or minus the distance to force closure where epsilon_L1 is 0.

        In chunks of ``WORK.neighbour_chunk`` grasps, so memory does not grow with a round's
        size (each grasp's value does not depend on the others in its batch).
        """
        V, N, center, lam = self.vertices, self.normals, self.center, self.torque_scale
        eps = np.empty(len(g))
        for lo in range(0, len(g), WORK.neighbour_chunk):
            part = g[lo : lo + WORK.neighbour_chunk]
            e = epsilon_l1_batch(V[part], N[part], center, lam, friction=self.friction,
                                 cone_edges=self.cone_edges, beat=beat)
            zero = e <= 0
            if self.plain:
                e[zero] = 0.0
            elif zero.any():
                e[zero] = -outside_distance(V[part[zero]], N[part[zero]], center, lam,
                                            friction=self.friction, cone_edges=self.cone_edges)
            eps[lo : lo + len(part)] = e
        return eps


@dataclass(frozen=True, eq=False)
class _Climb:
    """Where a hill climb ended: the grasp, its quality and penalty, and how it got there."""

    current: IntArray
    initial_epsilon: float
    epsilon: float
    penalty: float
    rounds: int
    evaluations: int
    reason: str


def _moves_of(graph: SearchGraph, vertices: np.ndarray, u: int) -> np.ndarray:
    """The search-graph moves of a contact at ``u``: at most ``WORK.search_options``, the
    nearest (a node joined to thousands of others, as in a fan of triangles round one edge,
    would otherwise make a round of thousands of grasps)."""
    opts = graph.neighbours(u)
    if len(opts) <= WORK.search_options:
        return opts
    d = np.einsum("ij,ij->i", vertices[opts] - vertices[u], vertices[opts] - vertices[u])
    keep = np.sort(np.argsort(d, kind="stable")[: WORK.search_options])
    return opts[keep]


def _neighbours_within(graph: SearchGraph, current: np.ndarray, start: np.ndarray,
                       scorer: _Scorer, *, moves: str, max_neighbours: int,
                       max_drift: float | None, allowed: np.ndarray | None = None
                       ) -> np.ndarray:
    """(b, c) neighbour grasps of ``current``, without those moving a contact too far or out of
    its allowed region."""
    options = [_moves_of(graph, scorer.vertices, int(u)) for u in current]
    if allowed is not None:
        options = [o[allowed[i, o]] for i, o in enumerate(options)]
    cand = _neighbour_grasps(current, options, moves, max_neighbours)
    if max_drift is not None and len(cand):
        far = np.linalg.norm(scorer.vertices[cand] - scorer.vertices[start][None],
                             axis=2).max(axis=1)
        cand = cand[far <= max_drift * scorer.mesh.rho]
    return cand


def _climb(scorer: _Scorer, graph: SearchGraph, v0: np.ndarray, *, epsilon: float,
           max_rounds: int, moves: str, max_neighbours: int, max_drift: float | None,
           allowed: np.ndarray | None = None, tie_break: bool = False) -> _Climb:
    """Take the best neighbour grasp while it improves the score (see :func:`hill_climb`)."""
    weight = scorer.weight
    current = v0.copy()
    eps0 = float(scorer.quality(current[None], None)[0])  # < 0: no force closure (distance)
    eps_cur, pen_cur = eps0, float(scorer.penalty(current[None])[0])
    score_cur = eps_cur - weight * pen_cur
    evaluations, rounds, reason = 1, 0, "max_rounds"
    if eps_cur > epsilon:
        reason = "epsilon_reached"
    else:
        while rounds < max_rounds:
            cand = _neighbours_within(graph, current, v0, scorer, moves=moves,
                                      max_neighbours=max_neighbours, max_drift=max_drift,
                                      allowed=allowed)
            if len(cand) == 0:
                reason = "local_maximum"
                break
            pen = scorer.penalty(cand)
            if tie_break:  # quality first; the shape decides among near-equals
                eps = scorer.quality(cand, eps_cur if eps_cur > 0 else None)
                evaluations += len(cand)
                best = float(eps.max())
                if best <= eps_cur + 1e-12:
                    reason = "local_maximum"
                    break
                near = np.flatnonzero((eps >= best - TIE_TOLERANCE * abs(best))
                                      & (eps > eps_cur + 1e-12))
                j = int(near[np.argmin(pen[near])])
                current, eps_cur, pen_cur = cand[j], float(eps[j]), float(pen[j])
                rounds += 1
                if eps_cur > epsilon:
                    reason = "epsilon_reached"
                    break
                continue
            beat = score_cur + weight * float(pen.min())
            eps = scorer.quality(cand, beat if beat > 0 else None)
            evaluations += len(cand)
            score = eps - weight * pen
            j = int(np.argmax(score))
            if score[j] <= score_cur + 1e-12:
                reason = "local_maximum"
                break
            current, eps_cur, pen_cur, score_cur = cand[j], float(eps[j]), float(pen[j]), score[j]
            rounds += 1
            if eps_cur > epsilon:
                reason = "epsilon_reached"
                break
    return _Climb(current, eps0, eps_cur, pen_cur, rounds, evaluations, reason)


def _best_first(scorer: _Scorer, graph: SearchGraph, v0: np.ndarray, climb: _Climb, *,
                epsilon: float, moves: str, max_neighbours: int, max_drift: float | None,
                allowed: np.ndarray | None, expansions: int) -> _Climb:
    """Continue a climb that ended below ``epsilon`` by best-first search (see
    :func:`hill_climb`): expand the unexpanded grasp of highest quality, the shape penalty
    breaking near-ties, until one exceeds ``epsilon`` or ``expansions`` run out."""
    import heapq

    def key(eps: float, pen: float) -> tuple[float, float]:
        # quality first, in steps of TIE_TOLERANCE of its size (near-equal qualities tie), then
        # the smaller shape penalty, then the higher quality
        step = TIE_TOLERANCE * max(abs(eps), 1e-6)
        return (-np.floor(eps / step) * step, pen)

    start = climb.current.copy()
    pen0 = float(scorer.penalty(start[None])[0])
    seen = {tuple(int(x) for x in start), tuple(int(x) for x in v0)}
    heap: list[tuple[tuple[float, float], int, float, float, tuple[int, ...]]] = []
    tick = 0
    heapq.heappush(heap, (key(climb.epsilon, pen0), tick, climb.epsilon, pen0,
                          tuple(int(x) for x in start)))
    best = (climb.epsilon, pen0, start)
    evaluations, expanded = climb.evaluations, 0
    reason = "max_rounds"  # the budget spent
    while heap and expanded < expansions:
        _, _, _, _, node = heapq.heappop(heap)
        expanded += 1
        cand = _neighbours_within(graph, np.asarray(node, dtype=np.int64), v0, scorer,
                                  moves=moves, max_neighbours=max_neighbours,
                                  max_drift=max_drift, allowed=allowed)
        if len(cand):
            fresh = np.array([tuple(int(x) for x in row) not in seen for row in cand])
            cand = cand[fresh]
        if len(cand) == 0:
            continue
        eps = scorer.quality(cand, None)
        pen = scorer.penalty(cand)
        evaluations += len(cand)
        for row, e, q in zip(cand, eps, pen, strict=True):
            t = tuple(int(x) for x in row)
            seen.add(t)
            tick += 1
            heapq.heappush(heap, (key(float(e), float(q)), tick, float(e), float(q), t))
        up = np.flatnonzero(eps > epsilon)
        if len(up):  # the first above the target: the least shape change among them
            j = int(up[np.argmin(pen[up])])
            best = (float(eps[j]), float(pen[j]), cand[j].copy())
            reason = "epsilon_reached"
            break
        j = int(np.argmax(eps))
        if eps[j] > best[0] + 1e-12:
            best = (float(eps[j]), float(pen[j]), cand[j].copy())
    else:
        if not heap:
            reason = "local_maximum"
    return _Climb(np.asarray(best[2], dtype=np.int64), climb.initial_epsilon, best[0],
                  best[1], climb.rounds + expanded, evaluations, reason)


def adapt_grasp(
    demo_mesh: Mesh,
    demo_positions: np.ndarray,
    new_mesh: Mesh,
    demo_vertices: np.ndarray,
    new_vertices: np.ndarray,
    *,
    demo_normals: np.ndarray | None = None,
    snap_radius: float = SNAP_RADIUS,
    keep_shape: bool = True,
    shape_weight: float = 0.05,
    label: str = "",
    **climb: Unpack[ClimbOptions],
) -> AdaptedGrasp:
    """Transfer a demo grasp through a correspondence and hill-climb it on the new mesh.

    The whole of thesis 7.1 for one grasp: :func:`transfer_contacts`, :func:`snap_contacts`
    (when ``snap_radius > 0``), the demo's :func:`grasp_shape` (when ``keep_shape``), then
    :func:`hill_climb`. :func:`graspcore.pipeline.adapt` calls it for every demo grasp.

    Parameters
    ----------
    demo_mesh : Mesh
    demo_positions : (c, 3) float
        The demo grasp's contacts.
    new_mesh : Mesh
    demo_vertices, new_vertices : (s,) int
        The correspondence (see :func:`transfer_contacts`).
    demo_normals : (c, 3) float, optional
        Outward demo contact normals (from the demo mesh's closest points when None).
    snap_radius : float
        :func:`snap_contacts` radius (fraction of the new mesh's rho; 0 = off).
    keep_shape : bool
        Penalise changes of the grasp's shape against the demo with ``shape_weight`` (without
        it the weight is 0).
    label : str
        Carried into the result.
    **climb : ClimbOptions
        The search's options, passed to :func:`hill_climb` (``epsilon``, ``friction``,
        ``cone_edges``, ``graph``, ``spacing``, ``max_rounds``, ``moves``, ``max_neighbours``,
        ``max_drift``, ``allowed`` (also restricts the snapping), ``plain_quality``,
        ``shape_tie_break``).

    Returns
    -------
    AdaptedGrasp
    """
    start, _ = transfer_contacts(demo_mesh, demo_positions, demo_vertices, new_vertices)
    if snap_radius > 0:
        n = demo_mesh.closest_points(demo_positions).normal if demo_normals is None \
            else demo_normals
        start = snap_contacts(new_mesh, start,
                              contact_signature(demo_mesh, demo_positions, n), snap_radius,
                              allowed=climb.get("allowed"))
    reference = grasp_shape(demo_mesh, demo_positions) if keep_shape else None
    return hill_climb(new_mesh, start, reference=reference,
                      shape_weight=shape_weight if keep_shape else 0.0, label=label, **climb)
