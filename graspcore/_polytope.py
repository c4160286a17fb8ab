"""Nearest-facet search: the exact origin-to-boundary distance of a 6-D polytope (private).

The engine behind :func:`graspcore.quality.epsilon_l1`, :func:`~graspcore.quality.epsilon_l1_batch`
and :func:`~graspcore.quality.epsilon_linf`; use those. A polytope is seen only through its support
function ``support(u) -> (h, point)``, so the L-infinity Minkowski sum is never formed.

The exact quality is min over the facets F of conv(P) of their offset b_F (the origin's distance
to the facet's hyperplane).  An expanding polytope (EPA) finds it without building the whole
hull: keep Q = conv(some vertices of P) with *all* its facets.  Since Q is inside P, every
direction's support satisfies h_Q <= h_P, so min_F b_F(Q) <= epsilon(P) (a lower bound); the
support h_P(a) of any unit direction a is an upper bound.  Pop Q's nearest facet F; if
h_P(a_F) = b_F, F lies on a supporting hyperplane of P and both bounds meet: epsilon = b_F
exactly.  Otherwise the support point is strictly beyond F: add it (beneath-beyond update of
Q's facets) and repeat.  Each step adds a new vertex of P, so the search is finite; in 6-D it
touches a few dozen facets where Qhull builds hundreds to thousands.  P is only seen through
its support function, which is what makes the L-infinity Minkowski sum cheap (the support of
a Minkowski sum is the sum of the supports).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgeqp3

from graspcore.typed import FloatArray

_DROP = np.array([[j for j in range(6) if j != r] for r in range(6)])  # ridge r omits vertex r
_KEY_BASE = 4096  # local vertex ids < _KEY_BASE; a ridge key packs 5 ids in 60 bits
_KEY_POW = _KEY_BASE ** np.arange(5, dtype=np.int64)
_STOP = 1e-12  # stop when the bounds meet to this (times the point-set scale)

Support = Callable[[np.ndarray], tuple[float, np.ndarray]]


@dataclass(frozen=True)
class Search:
    """Outcome of :func:`nearest_facet`.

    ``epsilon`` is exact (to ``_STOP``) when ``converged``; when the search stopped at ``beat``
    it is an upper bound ``<= beat``; ``None`` asks the caller to fall back to a full hull.
    """

    epsilon: float | None
    converged: bool
    iterations: int
    facets: int
    direction: np.ndarray | None


def _singletons(keys: np.ndarray) -> np.ndarray:
    """Indices of the keys that occur exactly once (the horizon: ridges seen by one facet)."""
    order = np.argsort(keys)
    sk = keys[order]
    single = np.ones(len(sk), dtype=bool)
    dup = sk[1:] == sk[:-1]
    single[1:] &= ~dup
    single[:-1] &= ~dup
    return order[single]


def initial_simplex(candidates: np.ndarray, tol: float) -> np.ndarray | None:
    """Indices of 7 affinely independent rows of large volume; None if they span < 6-D.

    The row farthest from the centroid, then the six that pivoted QR (LAPACK ``dgeqp3``, the
    greedy Gram-Schmidt choice of the largest residual) takes from the differences to it.
    """
    centred = candidates - candidates.mean(axis=0)
    j0 = int(np.argmax(np.einsum("ij,ij->i", centred, centred)))
    qr, jpvt, _, _, info = dgeqp3((candidates - candidates[j0]).T)
    if info != 0 or abs(qr[5, 5]) <= tol:
        return None
    return np.concatenate([[j0], jpvt[:6] - 1])


_ONES = np.ones((256, 6, 1))


def _facet_planes(coords: np.ndarray, verts: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """Planes ``[a, -b]`` (f, 7) of simplicial facets: unit outward ``a``, origin offset ``b``.

    ``coords`` are vertex coordinates relative to ``inner``, a point strictly inside Q, so each
    facet solves ``X n = 1`` (its hyperplane misses ``inner``) and ``n`` points outward.
    """
    f = len(verts)
    rhs = _ONES[:f] if f <= len(_ONES) else np.ones((f, 6, 1))
    n = np.linalg.solve(coords[verts], rhs)[..., 0]
    inv_norm = 1.0 / np.sqrt(np.einsum("ij,ij->i", n, n))
    planes = np.empty((f, 7))
    planes[:, :6] = n * inv_norm[:, None]
    planes[:, 6] = -inv_norm - planes[:, :6] @ inner
    return planes


def _closed_and_convex(
    vertices: np.ndarray, verts: np.ndarray, planes: np.ndarray, tol: float
) -> bool:
    """Check that Q's facets close up and that no vertex of Q lies above any facet.

    Near-coplanar points can make the beneath-beyond update choose an inconsistent visible set
    (then the facet list no longer bounds conv(Q) and the lower bound is void); these two
    necessary conditions catch that, and the caller falls back to the full hull.

    Parameters
    ----------
    vertices : (v, 6) float64
    verts : (f, 6) int64
        Sorted vertex ids of each facet.
    planes : (f, 7) float64
    """
    above = vertices @ planes[:, :6].T + planes[:, 6]
    if above.max() > 1e3 * tol:
        return False
    keys = np.sort(verts[:, _DROP].reshape(-1, 5) @ _KEY_POW)
    pairs = keys.reshape(-1, 2)  # every ridge is shared by exactly two facets
    return bool((pairs[:, 0] == pairs[:, 1]).all() and (pairs[1:, 0] > pairs[:-1, 1]).all())


def nearest_facet(
    support: Support,
    start: np.ndarray,
    scale: float,
    *,
    beat: float | None = None,
    probes: np.ndarray | None = None,
    max_vertices: int = _KEY_BASE,
) -> Search:
    """Exact origin-to-boundary distance of a 6-D polytope given by its support function.

    Parameters
    ----------
    support : callable
        ``support(u) -> (h, point)`` with ``h = max_{x in P} u.x`` attained at ``point`` (6,).
    start : (7, 6) float64
        Affinely independent points of P (the first Q).
    scale : float
        Size of P (largest coordinate norm); tolerances are relative to it.
    beat : float, optional
        Stop as soon as some support value proves ``epsilon <= beat``.
    probes : (p, 6) float64, optional
        Unit directions whose supports are tried first (upper bounds for ``beat``).
    max_vertices : int
        Give up (``epsilon = None``) when Q would need more vertices.
    """
    tol = _STOP * max(scale, 1.0)
    upper = np.inf
    direction = None
    if probes is not None and beat is not None:
        for u in probes:
            h = support(u)[0]
            if h < upper:
                upper, direction = h, u
        if upper <= beat:
            return Search(upper, False, 0, 0, direction)
    inner = start.mean(axis=0)
    coords = np.empty((64, 6))
    coords[:7] = start - inner
    n_vertices = 7
    verts = np.array([[j for j in range(7) if j != r] for r in range(7)], dtype=np.int64)
    lifted = np.ones(7)
    try:
        planes = _facet_planes(coords, verts, inner)
        iterations = 0
        while True:
            iterations += 1
            i = int(np.argmax(planes[:, 6]))  # the nearest facet has the smallest offset
            b = -float(planes[i, 6])
            h, point = support(planes[i, :6])
            if h < upper:
                upper, direction = h, planes[i, :6]
            if h - b <= tol:
                if not _closed_and_convex(coords[:n_vertices] + inner, verts, planes, tol):
                    return Search(None, False, iterations, len(planes), direction)
                return Search(b, True, iterations, len(planes), planes[i, :6])
            if upper <= tol or (beat is not None and upper <= beat):
                return Search(upper, False, iterations, len(planes), direction)
            if n_vertices >= max_vertices or not np.isfinite(b):
                return Search(None, False, iterations, len(planes), direction)
            # Beneath-beyond: drop the facets that see the new point, cap the horizon.
            lifted[:6] = point
            visible = planes @ lifted > tol
            ridges = verts[visible][:, _DROP].reshape(-1, 5)  # ids stay sorted
            horizon = ridges[_singletons(ridges @ _KEY_POW)]
            if n_vertices == len(coords):
                coords = np.concatenate([coords, np.empty_like(coords)])
            coords[n_vertices] = point - inner
            new = np.empty((len(horizon), 6), dtype=np.int64)
            new[:, :5] = horizon
            new[:, 5] = n_vertices  # the newest id is the largest: rows stay sorted
            n_vertices += 1
            keep = ~visible
            verts = np.concatenate([verts[keep], new])
            planes = np.concatenate([planes[keep], _facet_planes(coords, new, inner)])
    except np.linalg.LinAlgError:
        return Search(None, False, 0, 0, direction)


LOCK_BASE = 128  # lock-step keys: 5 local ids < 128 in 35 bits, the grasp id above them
_LOCK_POW = LOCK_BASE ** np.arange(5, dtype=np.int64)


def nearest_facets_lockstep(
    w: np.ndarray, start: np.ndarray, beat: float | None
) -> tuple[FloatArray, np.ndarray] | None:
    """:func:`nearest_facet` for many point sets at once, one vectorised step for all.

    The same expanding polytope, with every grasp's facets in one array (tagged by grasp), so
    each step costs a fixed number of numpy calls however many grasps are still expanding.

    Parameters
    ----------
    w : (b, m, 6) float64
        Full-rank wrench sets, ``m < 128``.
    start : (b, 7) int
        Initial simplex of each (rows of :func:`initial_simplex`).
    beat : float, optional

    Returns
    -------
    epsilon : (b,) float64
        As :func:`nearest_facet` (an upper bound ``<= beat`` where it stopped at ``beat``).
    failed : (b,) bool
        Grasps to redo one at a time (numerical trouble); ``None`` if nothing could be done.
    """
    b, m, _ = w.shape
    if m >= LOCK_BASE or b >= 2**27:
        return None
    rows = np.arange(b)
    tol = _STOP * np.maximum(np.sqrt(np.einsum("gmd,gmd->gm", w, w).max(axis=1)), 1.0)
    simplex = w[rows[:, None], start]
    inner = simplex.mean(axis=1)
    coords = np.empty((b, m, 6))
    coords[:, :7] = simplex - inner[:, None]
    n_vertices = np.full(b, 7)
    first = np.array([[j for j in range(7) if j != r] for r in range(7)], dtype=np.int64)
    g = np.repeat(rows, 7)
    verts = np.tile(first, (b, 1))
    eps = np.zeros(b)
    upper = np.full(b, np.inf)
    failed = np.zeros(b, dtype=bool)

    def planes_of(gid: np.ndarray, vv: np.ndarray) -> np.ndarray:
        n = np.linalg.solve(coords[gid[:, None], vv], np.ones((len(vv), 6, 1)))[..., 0]
        inv_norm = 1.0 / np.sqrt(np.einsum("ij,ij->i", n, n))
        out = np.empty((len(vv), 7))
        out[:, :6] = n * inv_norm[:, None]
        out[:, 6] = -inv_norm - np.einsum("ij,ij->i", out[:, :6], inner[gid])
        return out

    try:
        planes = planes_of(g, verts)
    except np.linalg.LinAlgError:
        return None
    for _ in range(m - 5):
        if len(g) == 0:
            break
        off = -planes[:, 6]
        nearest = np.full(b, np.inf)
        np.minimum.at(nearest, g, off)
        tied = np.flatnonzero(off == nearest[g])
        ga, head = np.unique(g[tied], return_index=True)  # grasps still searching
        fi = tied[head]  # and their nearest facet
        lo = off[fi]
        u = planes[fi, :6]
        hs = np.einsum("amd,ad->am", w[ga], u)
        j = np.argmax(hs, axis=1)
        h = hs[np.arange(len(ga)), j]
        up = np.minimum(upper[ga], h)
        upper[ga] = up
        met = h - lo <= tol[ga]
        stop = met | (up <= tol[ga]) | (up <= beat if beat is not None else False)
        eps[ga] = np.where(met, lo, up)
        grow = ga[~stop]
        if len(grow) == 0:
            g = g[:0]
            break
        point = w[grow, j[~stop]]
        lifted = np.zeros((b, 7))
        lifted[grow, :6] = point
        lifted[grow, 6] = 1.0
        growing = np.zeros(b, dtype=bool)
        growing[grow] = True
        live = growing[g]
        visible = live & (np.einsum("fd,fd->f", planes, lifted[g]) > tol[g])
        ridges = verts[visible][:, _DROP].reshape(-1, 5)
        rg = np.repeat(g[visible], 6)
        pick = _singletons(ridges @ _LOCK_POW + (rg << 35))
        hg = rg[pick]
        new = np.empty((len(hg), 6), dtype=np.int64)
        new[:, :5] = ridges[pick]
        new[:, 5] = n_vertices[hg]
        coords[grow, n_vertices[grow]] = point - inner[grow]
        n_vertices[grow] += 1
        try:
            new_planes = planes_of(hg, new)
        except np.linalg.LinAlgError:
            return None
        keep = live & ~visible
        g = np.concatenate([g[keep], hg])
        verts = np.concatenate([verts[keep], new])
        planes = np.concatenate([planes[keep], new_planes])
        bad = ~np.isfinite(planes).all(axis=1)
        if bad.any():
            failed[g[bad]] = True
            ok = ~failed[g]
            g, verts, planes = g[ok], verts[ok], planes[ok]
    failed[np.unique(g)] = True  # still expanding after m additions: cannot happen, but check
    return eps, failed


def point_support(points: np.ndarray) -> Support:
    def support(u: np.ndarray) -> tuple[float, np.ndarray]:
        h = points @ u
        j = int(np.argmax(h))
        return float(h[j]), points[j]

    return support


def minkowski_support(cones: np.ndarray) -> Support:
    """Support of sum_i conv({0} U cone_i) for ``cones`` (c, k, 6)."""
    flat = cones.reshape(-1, 6)
    c, k = cones.shape[:2]
    rows = np.arange(c) * k

    def support(u: np.ndarray) -> tuple[float, np.ndarray]:
        h = (flat @ u).reshape(c, k)
        j = np.argmax(h, axis=1)
        best = h[np.arange(c), j]
        on = best > 0
        return float(best[on].sum()), flat[rows[on] + j[on]].sum(axis=0)

    return support
