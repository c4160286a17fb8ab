"""Per-mesh features for the correspondence Markov network (thesis section 6.2.2).

Everything :func:`graspcore.correspondence.correspond` needs from one mesh is computed here once and
kept as plain arrays (:meth:`MeshFeatures.to_arrays`), so a demo's features can be cached.

Normalisations (DESIGN.md section 3; the sigmas of the potentials only mean something with them):

* **Samples.** Seeded farthest-point sampling of mesh vertices in Euclidean distance; the given
  ``include_vertices`` (the vertices nearest to the demo contacts) come first, then a random vertex
  drawn from ``seed`` when there are none, then repeatedly the vertex farthest from those chosen.
* **Shape contexts** (eq. 6.1). For each sample, a histogram of the vectors to ``area_samples``
  points drawn uniformly by area on the surface (so the tessellation density does not change it),
  normalised to sum 1, hence the chi^2 cost of eq. 6.2 lies in [0, 1]. Bins: ``radial_bins``
  log-spaced radii from ``r_inner`` to ``r_outer`` times the *shape-context scale* (the mean
  distance between area samples, Belongie et al. 2002; points nearer than ``r_inner`` fall in the
  first bin, farther than ``r_outer`` in the last); ``polar_bins`` equal angles from the +z pole;
  ``azimuth_bins`` equal angles of azimuth measured in the horizontal plane from the direction
  pointing away from the object's vertical axis (the vertical line through the area centroid), so a
  rotation about z leaves every histogram unchanged while a mirror image changes it.
* **Geodesics.** Dijkstra shortest paths (scipy ``csgraph.dijkstra``, started only at the samples)
  on a simplified copy of the vertex graph with about ``geodesic_nodes`` cluster centres (see
  :func:`geodesic_matrix`; ``geodesic_nodes=0`` runs on the full mesh edges), divided by
  ``geodesic_scale`` = the mean geodesic distance between distinct samples. Disconnected parts are
  first joined where they intersect (:func:`connected_graph`), so every distance is finite. Graph
  paths overestimate true geodesics by 7 % (mesh edges) to 15 % (simplified) on a sphere, but
  after dividing by the scale the error is about 0.02 of the mean distance for both
  (``bench/correspondence.py`` measures it), far below sigma_g = 0.3.
* **Cross-product relations** (eqs. 6.5-6.6). ``cross[k, l]`` = mean over reference points m of
  sgn(((v_l - v_k) x (v_m - v_k)) . z); the reference points are the first ``cross_reference``
  area samples (divide by their count) so the value is the signed fraction of surface area to the
  left of the vertical plane through v_k and v_l. It lies in [-1, 1] and is antisymmetric.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph as csgraph
from scipy.spatial import cKDTree

from graspcore.constants import WORK
from graspcore.errors import GraspError, MeshError, invalid_parameter, wrong_type
from graspcore.mesh import Mesh
from graspcore.params import Params
from graspcore.typed import FloatArray, IntArray, readonly

FEATURE_VERSION = "sc-area-cross-area-dijkstra-coarse-v3"
"""Changes whenever a feature parameter default or an algorithm here changes."""


@dataclass(frozen=True)
class FeatureParams(Params):
    """Feature parameters (sample counts are arguments of :func:`compute_features`).

    Valid by construction (:mod:`graspcore.params`).

    Attributes
    ----------
    radial_bins, polar_bins, azimuth_bins : int
        Shape-context bins; ``K = radial_bins * polar_bins * azimuth_bins``.
    r_inner, r_outer : float
        Innermost and outermost bin radii, in units of the shape-context scale.
    area_samples : int
        Points drawn uniformly by area for the histograms and the cross-product relations.
    cross_reference : int
        How many of the area samples (the first ones; they are in random order) the cross-product
        relations count.
    geodesic_nodes : int
        Size of the simplified graph for geodesics (0: Dijkstra on the full mesh edges); see
        :func:`geodesic_matrix`.
    """

    radial_bins: int = 5
    polar_bins: int = 6
    azimuth_bins: int = 8
    r_inner: float = 0.125
    r_outer: float = 2.0
    area_samples: int = 3000
    geodesic_nodes: int = 1500
    cross_reference: int = 1500

    def validate(self) -> None:
        """Raise :func:`~graspcore.errors.invalid_parameter` for the first bad field."""
        for name in ("radial_bins", "polar_bins", "azimuth_bins"):
            if int(getattr(self, name)) < 1:
                raise invalid_parameter(name, ">= 1", getattr(self, name))
        if not 0.0 < self.r_inner < self.r_outer:
            raise invalid_parameter("r_inner", f"in (0, r_outer = {self.r_outer})", self.r_inner)
        if self.geodesic_nodes < 0:
            raise invalid_parameter("geodesic_nodes", ">= 0", self.geodesic_nodes)
        if self.cross_reference < 10:
            raise invalid_parameter("cross_reference", ">= 10", self.cross_reference)
        if self.area_samples < 10:
            raise invalid_parameter("area_samples", ">= 10", self.area_samples)

    @property
    def n_bins(self) -> int:
        return self.radial_bins * self.polar_bins * self.azimuth_bins

    def key(self) -> str:
        """A string naming every parameter (part of the cache key, with FEATURE_VERSION)."""
        return ",".join(f"{k}={v}" for k, v in asdict(self).items())


@dataclass(frozen=True, eq=False)
class MeshFeatures:
    """Precomputed features of one mesh (all arrays read-only).

    Attributes
    ----------
    sample_vertices : (s,) int64
        Indices into ``mesh.vertices`` of the samples (the variables or labels of the network).
    points : (s, 3) float64
        Their positions.
    shape_contexts : (s, K) float64
        Histograms, each row sums to 1.
    geodesic : (s, s) float64
        Geodesic distances between samples divided by ``geodesic_scale`` (symmetric, zero diagonal).
    cross : (s, s) float64
        Cross-product relations in [-1, 1] (antisymmetric).
    geodesic_scale : float
        Mean geodesic distance between distinct samples (m).
    version : str
        :data:`FEATURE_VERSION` followed by the parameter key.
    mesh_scale : float
        sqrt(surface area) of the mesh (m).
    seconds : dict[str, float]
        Time per step.
    """

    sample_vertices: IntArray
    points: FloatArray
    shape_contexts: FloatArray
    geodesic: FloatArray
    cross: FloatArray
    geodesic_scale: float
    version: str
    mesh_scale: float = 0.0
    seconds: dict[str, float] = field(default_factory=dict, compare=False)

    @property
    def n_samples(self) -> int:
        return int(len(self.sample_vertices))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (what the service stores); :meth:`from_arrays` inverts it exactly."""
        return {
            "sample_vertices": np.array(self.sample_vertices, dtype=np.int64),
            "points": np.array(self.points, dtype=np.float64),
            "shape_contexts": np.array(self.shape_contexts, dtype=np.float64),
            "geodesic": np.array(self.geodesic, dtype=np.float64),
            "cross": np.array(self.cross, dtype=np.float64),
            "geodesic_scale": np.array(self.geodesic_scale, dtype=np.float64),
            "mesh_scale": np.array(self.mesh_scale, dtype=np.float64),
            "version": np.array(self.version),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any]) -> MeshFeatures:
        """Rebuild features from :meth:`to_arrays` output (e.g. loaded from an ``.npz``)."""
        try:
            return cls(
                sample_vertices=readonly(np.array(arrays["sample_vertices"], dtype=np.int64)),
                points=readonly(np.array(arrays["points"], dtype=np.float64)),
                shape_contexts=readonly(np.array(arrays["shape_contexts"], dtype=np.float64)),
                geodesic=readonly(np.array(arrays["geodesic"], dtype=np.float64)),
                cross=readonly(np.array(arrays["cross"], dtype=np.float64)),
                geodesic_scale=float(np.asarray(arrays["geodesic_scale"])),
                version=str(np.asarray(arrays["version"])),
                mesh_scale=float(np.asarray(arrays.get("mesh_scale", 0.0))),
            )
        except KeyError as exc:
            raise GraspError(f"feature arrays lack {exc.args[0]!r}", reason="bad_features") from exc


# -- sampling ----------------------------------------------------------------------------------
def farthest_point_sampling(
    points: np.ndarray, n_samples: int, *, include=None, seed: int = 0
) -> IntArray:
    """Seeded farthest-point sampling in Euclidean distance.

    Parameters
    ----------
    points : (n, 3) float
        Candidate points (mesh vertices).
    n_samples : int
        How many to choose (``len(include) <= n_samples <= n``).
    include : (i,) int, optional
        Indices that are always chosen, first and in this order (duplicates dropped).
    seed : int
        Picks the first point when ``include`` is empty.

    Returns
    -------
    (n_samples,) int64
        Distinct indices into ``points``.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if not 1 <= n_samples <= n:
        raise invalid_parameter("n_samples", f"in [1, {n}] (the vertex count)", n_samples)
    chosen: list[int] = []
    if include is not None:
        inc = np.asarray(include, dtype=np.int64).reshape(-1)
        if inc.size and (inc.min() < 0 or inc.max() >= n):
            raise invalid_parameter("include_vertices", f"vertex indices in [0, {n})",
                                    [int(inc.min()), int(inc.max())])
        chosen = list(dict.fromkeys(int(i) for i in inc))
        if len(chosen) > n_samples:
            raise invalid_parameter(
                "include_vertices", f"at most n_samples = {n_samples} distinct vertices",
                f"{len(chosen)} of them")
    if not chosen:
        chosen = [int(np.random.default_rng(seed).integers(n))]
    d = np.full(n, np.inf)
    for c in chosen:
        np.minimum(d, np.einsum("ij,ij->i", pts - pts[c], pts - pts[c]), out=d)
    out = np.empty(n_samples, dtype=np.int64)
    out[: len(chosen)] = chosen
    for k in range(len(chosen), n_samples):
        c = int(np.argmax(d))
        out[k] = c
        diff = pts - pts[c]
        np.minimum(d, np.einsum("ij,ij->i", diff, diff), out=d)
    return out


def area_samples(mesh: Mesh, count: int, *, seed: int = 0) -> FloatArray:
    """(count, 3) points drawn uniformly by area on the surface (seeded)."""
    rng = np.random.default_rng(seed)
    w = mesh.face_areas / mesh.face_areas.sum()
    face = rng.choice(len(w), size=count, p=w)
    r = rng.random((count, 2))
    flip = r.sum(axis=1) > 1.0
    r[flip] = 1.0 - r[flip]
    tri = mesh.vertices[mesh.faces[face]]
    return tri[:, 0] + r[:, :1] * (tri[:, 1] - tri[:, 0]) + r[:, 1:] * (tri[:, 2] - tri[:, 0])


# -- shape contexts ----------------------------------------------------------------------------
def shape_context_scale(cloud: np.ndarray, *, max_points: int = 1000) -> float:
    """Mean distance between points of ``cloud`` (n, 3) (on its first ``max_points``)."""
    c = np.asarray(cloud, dtype=np.float64)[:max_points]
    d = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
    n = len(c)
    return float(d.sum() / max(n * (n - 1), 1))


def shape_contexts(
    points: np.ndarray,
    cloud: np.ndarray,
    *,
    axis_xy: np.ndarray,
    scale: float,
    params: FeatureParams = FeatureParams(),
) -> FloatArray:
    """3D shape contexts of ``points`` over ``cloud`` (eq. 6.1), rows normalised to sum 1.

    Parameters
    ----------
    points : (s, 3) float
        Reference points (the samples).
    cloud : (q, 3) float
        Area-uniform surface points that are counted.
    axis_xy : (2,) float
        Where the object's vertical axis crosses the xy-plane; azimuth 0 points away from it.
    scale : float
        Length unit of the radial bins (m).
    params : FeatureParams
        Bin layout.

    Returns
    -------
    (s, K) float64
        Bin index = (radial * polar_bins + polar) * azimuth_bins + azimuth.
    """
    p = np.asarray(points, dtype=np.float64)
    q = np.asarray(cloud, dtype=np.float64)
    nr, npol, naz = params.radial_bins, params.polar_bins, params.azimuth_bins
    edges = np.geomspace(params.r_inner, params.r_outer, nr + 1)[1:-1] * scale
    out = np.zeros((len(p), nr * npol * naz))
    # azimuth frame per reference point: e_out away from the axis, e_tan = z x e_out
    out_dir = p[:, :2] - np.asarray(axis_xy, dtype=np.float64)[None, :]
    norm = np.linalg.norm(out_dir, axis=1)
    out_dir = np.where(norm[:, None] > 1e-12 * max(scale, 1e-300), out_dir, [1.0, 0.0])
    out_dir /= np.linalg.norm(out_dir, axis=1, keepdims=True)
    # bins by comparisons against precomputed thresholds (no arccos), in float32
    r2_edges = (edges**2).astype(np.float32)
    cos_edges = -np.cos(np.pi * np.arange(1, npol) / npol).astype(np.float32)  # ascending
    qf = q.astype(np.float32)
    chunk = max(1, 1_000_000 // max(len(q), 1))
    n_bins = nr * npol * naz
    for s0 in range(0, len(p), chunk):
        ps = p[s0 : s0 + chunk].astype(np.float32)
        eo = out_dir[s0 : s0 + chunk].astype(np.float32)
        dx = qf[None, :, 0] - ps[:, None, 0]
        dy = qf[None, :, 1] - ps[:, None, 1]
        dz = qf[None, :, 2] - ps[:, None, 2]
        r2 = dx * dx + dy * dy + dz * dz
        rb = np.searchsorted(r2_edges, r2)
        r = np.sqrt(r2)
        neg_cos = np.divide(-dz, r, out=np.full_like(r, -1.0), where=r > 0)
        pb = np.searchsorted(cos_edges, neg_cos)
        x = dx * eo[:, None, 0] + dy * eo[:, None, 1]
        y = dy * eo[:, None, 0] - dx * eo[:, None, 1]
        az = np.arctan2(y, x)
        az += np.float32(np.pi)  # (0, 2pi]; azimuth 0 (away from the axis) sits mid-bin
        ab = np.minimum((az * np.float32(naz / (2.0 * np.pi))).astype(np.int64), naz - 1)
        b = (rb * npol + pb) * naz + ab
        b += np.arange(len(ps))[:, None] * n_bins
        out[s0 : s0 + chunk] = np.bincount(b.ravel(), minlength=len(ps) * n_bins).reshape(
            len(ps), n_bins
        )
    out /= np.maximum(out.sum(axis=1, keepdims=True), 1e-300)
    return out


def chi2_cost(h1: np.ndarray, h2: np.ndarray) -> FloatArray:
    """Shape-context matching cost of eq. 6.2 between every row of ``h1`` and of ``h2``.

    Parameters
    ----------
    h1 : (a, K) float
    h2 : (b, K) float
        Histograms each summing to 1.

    Returns
    -------
    (a, b) float64
        ``0.5 * sum_k (h1 - h2)^2 / (h1 + h2)`` (bins empty in both count 0); in [0, 1].
    """
    a = np.asarray(h1, dtype=np.float64)
    b = np.asarray(h2, dtype=np.float64)
    # (x - y)^2 / (x + y) = x + y - 4xy / (x + y); only bins non-empty in both add to the xy term
    out = np.empty((len(a), len(b)))
    sa, sb = a.sum(axis=1), b.sum(axis=1)
    b32 = b
    for i in range(len(a)):
        nz = np.flatnonzero(a[i])
        x = a[i, nz]
        y = b32[:, nz]
        ssum = x + y
        prod = (x * y) / ssum  # ssum > 0 since x > 0
        out[i] = 0.5 * (sa[i] + sb) - 2.0 * prod.sum(axis=1, dtype=np.float64)
    return np.clip(out, 0.0, 1.0)


# -- geodesics ---------------------------------------------------------------------------------
def connected_graph(mesh: Mesh) -> scipy.sparse.csr_matrix:
    """Vertex graph of edge lengths with disconnected parts bridged where they intersect.

    For each part other than the largest, every vertex's nearest vertex outside the part gives a
    signed offset ``(p - q) . n_q`` (``n_q`` the outward vertex normal there). Where the part
    passes *through* the rest of the mesh, e.g. a handle whose ends are buried in a mug's wall,
    some of its edges join a vertex outside that surface to one inside it; those crossing edges
    (both ends within ``max(edge length, mean edge)`` of the other surface, their nearest outside
    vertices on one sheet: normals less than 90 degrees apart) mark the intersection curve, and
    both their ends are linked to their nearest outside vertices (Euclidean length).
    Parts buried inside a wall *between* two surfaces (a handle's end cap between a mug's outer
    and inner walls) are inside both and get no bridge there, so no short cut from the outer to
    the inner wall appears. A part that only touches the rest or floats apart (no crossing
    edges) is linked from all of its vertices whose nearest outside vertex is within
    ``d_min + edge / 2`` (``edge`` = the mean edge length, ``d_min`` = the part's smallest gap).
    Shortest paths then exist between all vertices.

    Raises
    ------
    MeshError
        ``too_complex`` when the mesh has more than ``WORK.mesh_parts`` parts.
    """
    adj = mesh.vertex_adjacency
    n_comp, label = csgraph.connected_components(adj, directed=False)
    if n_comp == 1:
        return adj
    if n_comp > WORK.mesh_parts:
        # each part costs a k-d tree of the rest: refuse a triangle soup rather than run for hours
        raise MeshError(
            f"mesh has {n_comp} disconnected parts, more than the limit of {WORK.mesh_parts} "
            "for geodesic features (WorkLimits.mesh_parts)", reason="too_complex")
    v = mesh.vertices
    normals = mesh.vertex_normals
    edges = mesh.edges
    elen = mesh.edge_lengths
    main = int(np.argmax(np.bincount(label)))
    reach = float(elen.mean())
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    for c in range(n_comp):
        if c == main:
            continue
        inside = np.flatnonzero(label == c)
        outside = np.flatnonzero(label != c)
        dist, j = cKDTree(v[outside]).query(v[inside])
        pos = np.full(len(v), -1, dtype=np.int64)
        pos[inside] = np.arange(len(inside))
        ea, eb = pos[edges[:, 0]], pos[edges[:, 1]]
        own = (ea >= 0) & (eb >= 0)
        ea, eb, el = ea[own], eb[own], elen[own]
        q = outside[j]
        side = np.einsum("ij,ij->i", v[inside] - v[q], normals[q])
        lim = np.maximum(el, reach)
        same = np.einsum("ij,ij->i", normals[q[ea]], normals[q[eb]]) > 0  # one sheet
        cross = (side[ea] * side[eb] < 0) & same & (dist[ea] <= lim) & (dist[eb] <= lim)
        if cross.any():
            near = np.zeros(len(inside), dtype=bool)
            near[ea[cross]] = True
            near[eb[cross]] = True
        else:
            near = dist <= dist.min() + 0.5 * reach
        rows.append(inside[near])
        cols.append(q[near])
        vals.append(np.maximum(dist[near], 1e-12))
    r, c_, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    lo, hi = np.minimum(r, c_), np.maximum(r, c_)
    _, first = np.unique(lo * len(v) + hi, return_index=True)  # a bridge found from both sides
    lo, hi, w = lo[first], hi[first], w[first]
    extra = scipy.sparse.coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([lo, hi]), np.concatenate([hi, lo]))),
        shape=adj.shape,
    )
    return (adj + extra).tocsr()  # bridges join different parts: never an existing edge


def geodesic_matrix(
    mesh: Mesh, vertices: np.ndarray, *, nodes: int = 0, seed: int = 0, graph=None
) -> FloatArray:
    """(s, s) geodesic distances in metres between ``vertices`` (s,) int, by Dijkstra.

    Parameters
    ----------
    mesh : Mesh
    vertices : (s,) int
        Vertex indices.
    nodes : int
        0: Dijkstra along the mesh edges from each of ``vertices``. Otherwise Dijkstra on a
        simplified copy with about ``nodes`` nodes: the given vertices plus vertices nearest to
        area-uniform random points (seeded) become cluster centres; every mesh vertex joins its
        nearest centre along the mesh edges (one multi-source Dijkstra); two centres are linked when
        a mesh edge joins their clusters, with the length of the shortest such edge path
        (centre -> edge -> centre). Faster when the mesh has many more vertices than ``nodes``.
    seed : int
        Seeds the extra centres.
    graph : scipy.sparse matrix, optional
        A precomputed :func:`connected_graph`.
    """
    g = connected_graph(mesh) if graph is None else graph
    idx = np.asarray(vertices, dtype=np.int64)
    n = g.shape[0]
    if nodes <= 0 or nodes >= n:
        d = csgraph.dijkstra(g, directed=False, indices=idx)[:, idx]
    else:
        extra = mesh.nearest_vertices(area_samples(mesh, max(nodes - len(idx), 0), seed=seed + 7))
        centres = np.unique(np.concatenate([idx, extra]))
        dist, _, src = csgraph.dijkstra(
            g, directed=False, indices=centres, min_only=True, return_predecessors=True
        )
        coo = g.tocoo()
        a, b, w = coo.row, coo.col, coo.data
        keep = src[a] != src[b]
        a, b, w = a[keep], b[keep], w[keep]
        pos = np.full(n, -1, dtype=np.int64)
        pos[centres] = np.arange(len(centres))
        ca, cb = pos[src[a]], pos[src[b]]
        wc = dist[a] + w + dist[b]
        m = len(centres)
        order = np.lexsort((wc, cb, ca))
        ca, cb, wc = ca[order], cb[order], wc[order]
        first = np.ones(len(ca), dtype=bool)
        first[1:] = (ca[1:] != ca[:-1]) | (cb[1:] != cb[:-1])
        cgraph = scipy.sparse.csr_matrix((wc[first], (ca[first], cb[first])), shape=(m, m))
        d = csgraph.dijkstra(cgraph, directed=False, indices=pos[idx])[:, pos[idx]]
    d = 0.5 * (d + d.T)
    np.fill_diagonal(d, 0.0)
    return d


# -- cross-product relations -------------------------------------------------------------------
def cross_relations(points: np.ndarray, reference: np.ndarray | None = None) -> FloatArray:
    """Cross-product relations of eq. 6.6 between all pairs of ``points``.

    Parameters
    ----------
    points : (s, 2 or 3) float
        The vertices v_k (only x and y matter).
    reference : (q, 2 or 3) float, optional
        The vertices v_m that are counted. When omitted, ``points`` themselves (excluding k and l),
        divided by ``s - 2`` exactly as eq. 6.6; otherwise divided by ``q``.

    Returns
    -------
    (s, s) float64
        ``cross[k, l]`` = (#left - #right) / normaliser, where *left* means
        ((v_l - v_k) x (v_m - v_k)) . z > 0. Zero diagonal, antisymmetric, in [-1, 1].
    """
    p = np.asarray(points, dtype=np.float64)[:, :2]
    own = reference is None
    ref = p if own else np.asarray(reference, dtype=np.float64)[:, :2]
    s, q = len(p), len(ref)
    out = np.zeros((s, s))
    if s < 2:
        return out
    two_pi = 2.0 * np.pi
    for k in range(s):
        ang_ref = np.arctan2(ref[:, 1] - p[k, 1], ref[:, 0] - p[k, 0])
        valid = np.hypot(ref[:, 1] - p[k, 1], ref[:, 0] - p[k, 0]) > 0
        if own:
            valid[k] = False
        a = np.sort(ang_ref[valid])
        aa = np.concatenate([a, a + two_pi, a + 2 * two_pi])
        ang_l = np.arctan2(p[:, 1] - p[k, 1], p[:, 0] - p[k, 0])
        ang_l = np.where(ang_l < 0, ang_l + two_pi, ang_l)  # same rounding as in ``aa``
        # angles relative to the direction k->l, in (0, pi) are left, (pi, 2pi) are right
        lo = np.searchsorted(aa, ang_l, side="right")
        mid = np.searchsorted(aa, ang_l + np.pi, side="left")
        mid_r = np.searchsorted(aa, ang_l + np.pi, side="right")
        hi = np.searchsorted(aa, ang_l + two_pi, side="left")
        left = mid - lo
        right = hi - mid_r
        out[k] = left - right
    norm = (s - 2) if own else q
    out /= max(norm, 1)
    np.fill_diagonal(out, 0.0)
    return out


# -- all together ------------------------------------------------------------------------------
def compute_features(
    mesh: Mesh,
    n_samples: int,
    *,
    include_vertices=None,
    seed: int = 0,
    params: FeatureParams = FeatureParams(),
) -> MeshFeatures:
    """Samples, shape contexts, geodesic and cross-product matrices of ``mesh``.

    Parameters
    ----------
    mesh : Mesh
        Upright (+z up) mesh.
    n_samples : int
        Number of samples s (demo: about 50-100, new mesh: 2-3 times as many).
    include_vertices : (i,) int, optional
        Vertex indices that are always among the samples (they come first).
    seed : int
        Seeds the first sample (when nothing is included) and the area samples.
    params : FeatureParams
        Bin layout and area-sample count.

    Returns
    -------
    MeshFeatures
    """
    if not isinstance(mesh, Mesh):
        raise wrong_type("mesh", "a graspcore Mesh", mesh)
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    samples = farthest_point_sampling(
        mesh.vertices, int(n_samples), include=include_vertices, seed=seed
    )
    pts = np.array(mesh.vertices[samples])
    seconds["sampling"] = time.perf_counter() - t

    t = time.perf_counter()
    cloud = area_samples(mesh, params.area_samples, seed=seed)
    axis_xy = cloud[:, :2].mean(axis=0)
    sc_scale = shape_context_scale(cloud)
    hist = shape_contexts(pts, cloud, axis_xy=axis_xy, scale=sc_scale, params=params)
    seconds["shape_contexts"] = time.perf_counter() - t

    t = time.perf_counter()
    geo = geodesic_matrix(mesh, samples, nodes=params.geodesic_nodes, seed=seed)
    s = len(samples)
    g_scale = float(geo.sum() / (s * (s - 1))) if s > 1 else 1.0
    if not np.isfinite(g_scale) or g_scale <= 0:
        g_scale = 1.0
    seconds["geodesic"] = time.perf_counter() - t

    t = time.perf_counter()
    cross = cross_relations(pts, cloud[: params.cross_reference])
    seconds["cross"] = time.perf_counter() - t

    return MeshFeatures(
        sample_vertices=readonly(samples),
        points=readonly(pts),
        shape_contexts=readonly(hist),
        geodesic=readonly(geo / g_scale),
        cross=readonly(cross),
        geodesic_scale=g_scale,
        version=f"{FEATURE_VERSION}:{params.key()}",
        mesh_scale=float(mesh.scale),
        seconds=seconds,
    )
