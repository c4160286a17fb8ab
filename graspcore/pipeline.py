"""The one entry point: adapt the grasps of ranked demo candidates to a new mesh.

For each candidate, best first: correspond (thesis ch. 6) -> adapt each of its grasps (thesis
7.1, :mod:`graspcore.adaptation`) -> accept, or fall back to the next candidate, up to ``k``.
Every attempt is reported. When no candidate succeeds the best attempt comes back marked
unsuccessful: a poor grasp is a result, not an exception.

Acceptance (DESIGN.md section 3): a grasp succeeds when ``epsilon_L1 > epsilon``, no contact
drifted farther than ``drift_limit * rho`` from where the correspondence put it, and the
correspondence's mean confidence is at least ``min_confidence``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from graspcore.adaptation import (
    MOVES,
    SNAP_RADIUS,
    AdaptedGrasp,
    contact_signature,
    grasp_shape,
    hill_climb,
    search_graph,
    snap_contacts,
    transfer_contacts,
)
from graspcore.constants import GRASP, WORK
from graspcore.errors import GraspError, GraspSpecError, MeshError
from graspcore.grasp import Grasp
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, readonly

UPRIGHT_MODES = ("as_is", "pca")


@dataclass(frozen=True)
class Candidate:
    """A stored demo offered for adaptation.

    Attributes
    ----------
    demo_id : int or str
    mesh : Mesh
        The demo mesh (upright, +z up).
    grasps : sequence of Grasp
        Its demo grasps (normals may be missing; they come from the mesh).
    distance : float
        Descriptor distance to the new mesh (reported, not used).
    features : MeshFeatures, optional
        Cached features; computed (including the grasps' contact vertices) when None. Cached
        features should include the contact vertices; otherwise the nearest sample is used.
    name : str
    """

    demo_id: int | str
    mesh: Mesh
    grasps: Sequence[Grasp]
    distance: float = 0.0
    features: Any = None
    name: str = ""


@dataclass(frozen=True)
class AdaptParams:
    """Parameters of :func:`adapt` (validated there).

    Attributes
    ----------
    k : int
        Most candidates tried (with ``fallback``).
    epsilon : float
        Quality a grasp must exceed (thesis: 0.01).
    friction, cone_edges : float, int
    upright : {"as_is", "pca"}
        ``pca`` stands the new mesh up first (:func:`align_upright`); results are reported in
        the mesh's original frame.
    label : str, optional
        Adapt only the demo grasps with this label (else every grasp of the demo).
    demo_samples, new_samples : int
        Correspondence samples on the demo and the new mesh.
    seed : int
    keep_shape : bool
        Keep the adapted grasp's shape close to the demo's: penalise changes of the pairwise
        contact distances and heights (``shape_weight``) and never move a contact more than
        ``drift_limit * rho`` from its transferred position during the search.
    shape_weight : float
    drift_limit : float
        A grasp whose contact drifted farther than this fraction of rho fails.
    fallback : bool
        Try the next candidate when one fails (else only the first).
    snap_radius : float
        After the transfer, move each contact to the vertex within this fraction of rho that
        best matches the demo contact's height and normal (:func:`snap_contacts`; 0 = off).
    spacing : float
        Search-graph spacing, fraction of rho.
    refine_coarse : bool
        Contacts are mesh vertices, so a low-poly mesh (a cup modelled as two rings of
        vertices) offers no contact halfway up its side. When an edge of the new mesh is longer
        than ``4 * spacing * rho``, adapt on a copy whose long edges are split to that size
        (:func:`refine_mesh`; the same surface); contacts that land on added vertices are
        reported with vertex index -1 (their positions and normals are exact).
    moves : {"single", "pairs", "all"}
    max_rounds : int
    min_confidence : float
        A candidate whose correspondence has lower mean confidence fails without adapting.
    height_limit : float or None
        A grasp fails (``off_region``) when a contact's height, as a fraction of the object's
        height, differs from its demo contact's by more than this, or when a contact lies on
        the opposite side of a wall (radial normal component of the other sign, both beyond
        0.3 in magnitude: the inside of a glass for the outside). None disables the check.
    correspondence : CorrespondenceParams, optional
        None for the defaults.
    """

    k: int = 5
    epsilon: float = GRASP.good_epsilon
    friction: float = GRASP.friction
    cone_edges: int = GRASP.cone_edges
    upright: str = "as_is"
    label: str | None = None
    demo_samples: int = 60
    new_samples: int = 170
    seed: int = 0
    keep_shape: bool = True
    shape_weight: float = 0.05
    drift_limit: float = 0.3
    fallback: bool = True
    snap_radius: float = SNAP_RADIUS
    spacing: float = 0.03
    refine_coarse: bool = True
    moves: str = "single"
    max_rounds: int = 30
    min_confidence: float = 0.0
    height_limit: float | None = 0.15
    correspondence: Any = None

    def validate(self) -> None:
        """Raise :class:`GraspSpecError` naming the first bad parameter."""
        def bad(name: str, rule: str) -> None:
            raise GraspSpecError(f"{name} must be {rule}, got {getattr(self, name)!r}")

        if int(self.k) != self.k or self.k < 1:
            bad("k", "an integer >= 1")
        if not (np.isfinite(self.epsilon) and self.epsilon >= 0):
            bad("epsilon", "a finite number >= 0")
        if self.upright not in UPRIGHT_MODES:
            bad("upright", f"one of {', '.join(UPRIGHT_MODES)}")
        if self.moves not in MOVES:
            bad("moves", f"one of {', '.join(MOVES)}")
        for name in ("demo_samples", "new_samples"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 4:
                bad(name, "an integer >= 4")
        if not (np.isfinite(self.drift_limit) and self.drift_limit > 0):
            bad("drift_limit", "a number > 0 (a fraction of rho)")
        if not (np.isfinite(self.snap_radius) and 0 <= self.snap_radius <= 1):
            bad("snap_radius", "in [0, 1] (a fraction of rho)")
        if not (np.isfinite(self.shape_weight) and self.shape_weight >= 0):
            bad("shape_weight", "a number >= 0")
        if self.height_limit is not None and not (
                np.isfinite(self.height_limit) and self.height_limit > 0):
            bad("height_limit", "a number > 0 or None")
        if not 0 <= self.min_confidence <= 1:
            bad("min_confidence", "in [0, 1]")


@dataclass(frozen=True)
class Attempt:
    """One (candidate, demo grasp) attempt.

    Attributes
    ----------
    demo_id, grasp_label, distance
    bp_iterations : int
    converged : bool
    mean_confidence : float
    initial_epsilon, final_epsilon : float
    outcome : {"success", "failed"}
    reason : str
        ``ok``, ``epsilon_not_reached`` (with the search's stop reason), ``drifted``,
        ``low_confidence`` or ``no_matching_grasp``.
    seconds : dict
        ``demo_features``, ``correspond`` (carried by the first attempt on a demo; later
        attempts on the same demo share it and show 0), ``adapt``.
    rounds, evaluations : int
    max_drift : float
        Largest contact drift, fraction of rho.
    grasp : AdaptedGrasp or None
    """

    demo_id: int | str
    grasp_label: str
    distance: float
    bp_iterations: int
    converged: bool
    mean_confidence: float
    initial_epsilon: float
    final_epsilon: float
    outcome: str
    reason: str
    seconds: dict[str, float] = field(compare=False)
    rounds: int = 0
    evaluations: int = 0
    max_drift: float = 0.0
    grasp: AdaptedGrasp | None = field(default=None, compare=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "demo_id": self.demo_id, "grasp_label": self.grasp_label,
            "distance": float(self.distance), "bp_iterations": int(self.bp_iterations),
            "converged": bool(self.converged), "mean_confidence": float(self.mean_confidence),
            "initial_epsilon": float(self.initial_epsilon),
            "final_epsilon": float(self.final_epsilon), "outcome": self.outcome,
            "reason": self.reason, "rounds": int(self.rounds),
            "evaluations": int(self.evaluations), "max_drift": float(self.max_drift),
            "seconds": {k: float(v) for k, v in self.seconds.items()},
        }


@dataclass(frozen=True, eq=False)
class ChosenCorrespondence:
    """What the chosen attempt was built from, for figures (:mod:`graspcore.viz`).

    Everything is in the frames of the inputs: demo points on the demo mesh, new points on the
    new mesh *as given* (before any upright transform), like the result's grasp.

    Attributes
    ----------
    demo_vertices : (s,) int64
        Demo mesh vertex of each correspondence variable.
    new_vertices : (s,) int64
        The new-mesh vertex assigned to it (-1 where it is a vertex the pipeline added when it
        refined a coarse mesh; ``new_points`` still holds its position).
    demo_points, new_points : (s, 3) float64
        Their positions (row i matches row i).
    confidence : (s,) float64
        Max belief of each assignment.
    demo_label : str
        Label of the demo grasp the chosen grasp was adapted from.
    demo_positions, demo_normals : (c, 3) float64
        That demo grasp's contacts (outward normals), on the demo mesh; row i became contact i
        of the chosen grasp.
    """

    demo_vertices: np.ndarray
    new_vertices: np.ndarray
    demo_points: FloatArray
    new_points: FloatArray
    confidence: FloatArray
    demo_label: str
    demo_positions: FloatArray
    demo_normals: FloatArray

    def to_json(self) -> dict[str, Any]:
        return {
            "demo_vertices": [int(v) for v in self.demo_vertices],
            "new_vertices": [int(v) for v in self.new_vertices],
            "demo_points": np.asarray(self.demo_points, dtype=np.float64).tolist(),
            "new_points": np.asarray(self.new_points, dtype=np.float64).tolist(),
            "confidence": np.asarray(self.confidence, dtype=np.float64).tolist(),
            "demo_grasp": {  # the grasp JSON format
                "label": self.demo_label,
                "contacts": [{"position": [float(x) for x in q], "normal": [float(x) for x in n]}
                             for q, n in zip(self.demo_positions, self.demo_normals,
                                             strict=True)],
            },
        }


@dataclass(frozen=True)
class AdaptationResult:
    """Outcome of :func:`adapt`.

    Attributes
    ----------
    success : bool
    demo_id : int, str or None
        The chosen demo (the best attempt's when unsuccessful).
    grasp : AdaptedGrasp or None
        The chosen grasp (in the new mesh's original frame).
    grasps : tuple of AdaptedGrasp
        Every adapted grasp of the chosen demo, ranked (successes first, then by quality).
    attempts : tuple of Attempt
    seconds : dict
        Totals per stage (``upright``, ``new_features``, ``search_graph``, ``demo_features``,
        ``correspond``, ``adapt``, ``total``).
    upright_transform : (4, 4) float64
        The transform applied to the new mesh before adapting (identity for ``as_is``).
    correspondence : ChosenCorrespondence or None
        The chosen attempt's correspondence and demo grasp (None when nothing was adapted).
    refined_vertices : int
        Vertices the new mesh was refined to for the search (its own count when not refined).
    """

    success: bool
    demo_id: int | str | None
    grasp: AdaptedGrasp | None
    grasps: tuple[AdaptedGrasp, ...]
    attempts: tuple[Attempt, ...]
    seconds: dict[str, float] = field(compare=False)
    upright_transform: FloatArray = field(default_factory=lambda: readonly(np.eye(4)))
    correspondence: ChosenCorrespondence | None = field(default=None, compare=False)
    refined_vertices: int = 0

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types: what the service stores and returns."""
        return {
            "success": bool(self.success),
            "demo_id": self.demo_id,
            "epsilon_l1": None if self.grasp is None else float(self.grasp.final_epsilon),
            "grasp": None if self.grasp is None else self.grasp.to_json(),
            "grasps": [g.to_json() for g in self.grasps],
            "attempts": [a.to_json() for a in self.attempts],
            "seconds": {k: float(v) for k, v in self.seconds.items()},
            "upright_transform": np.asarray(self.upright_transform).tolist(),
            "correspondence": (None if self.correspondence is None
                               else self.correspondence.to_json()),
            "refined_vertices": int(self.refined_vertices),
        }


# -- upright -------------------------------------------------------------------------------------
def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest proper rotation taking unit vector ``a`` to unit vector ``b``."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:  # half turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def _asymmetry(points: np.ndarray, weights: np.ndarray, axis: np.ndarray) -> float:
    """How far the surface is from rotationally symmetric about ``axis`` (0 = perfectly)."""
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    t = points @ axis
    x, y = points @ u, points @ w
    r, phi = np.hypot(x, y), np.arctan2(y, x)
    hb = np.clip(((t - t.min()) / max(np.ptp(t), 1e-12) * 12).astype(int), 0, 11)
    ab = np.clip(((phi + np.pi) / (2 * np.pi) * 16).astype(int), 0, 15)
    outer = np.zeros((12, 16))
    np.maximum.at(outer, (hb, ab), r)  # silhouette radius per (height, angle) cell
    mass = np.bincount(hb, weights=weights, minlength=12)
    mean = outer.mean(axis=1)
    cv = np.where(mean > 0, outer.std(axis=1) / np.maximum(mean, 1e-12), 0.0)
    return float((cv * mass).sum() / mass.sum())


def _support_normal(mesh: Mesh, axis: np.ndarray) -> FloatArray | None:
    """Outward normal of the flat base the object stands on, if it has one near ``+-axis``.

    Each facet of the convex hull within 45 degrees of ``+-axis`` is scored by the mesh area
    actually lying in its plane (faces within 10 degrees of its normal and 1% of the object's
    extent of the plane): a mug's base is a full disc there, its rim only a thin ring. The best
    facet wins when it holds at least 2% of the surface and 1.5 times the best facet facing the
    other way; otherwise None (decide by mass instead).
    """
    tm = mesh.trimesh
    try:
        hull = tm.convex_hull
        normals, origins = hull.facets_normal, hull.facets_origin
    except Exception:  # a degenerate hull: no base to find
        return None
    if len(normals) == 0:
        return None
    extent = float(np.ptp(mesh.vertices @ axis))
    centers, fn, fa = np.asarray(tm.triangles_center), mesh.face_normals, mesh.face_areas
    best: dict[int, tuple[float, np.ndarray | None]] = {1: (0.0, None), -1: (0.0, None)}
    for n, o in zip(normals, origins, strict=True):
        side = 1 if n @ axis > np.cos(np.radians(45)) else -1 if n @ axis < -np.cos(
            np.radians(45)) else 0
        if side == 0:
            continue
        on = (fn @ n > np.cos(np.radians(10))) & (np.abs((centers - o) @ n) < 0.01 * extent)
        area = float(fa[on].sum())
        if area > best[side][0]:
            best[side] = (area, np.asarray(n, dtype=np.float64))
    (a_up, n_up), (a_dn, n_dn) = best[1], best[-1]
    area, normal, other = (a_dn, n_dn, a_up) if a_dn >= a_up else (a_up, n_up, a_dn)
    if normal is None or area < 0.02 * mesh.area or area < 1.5 * other:
        return None
    return normal / np.linalg.norm(normal)


def align_upright(mesh: Mesh) -> tuple[Mesh, FloatArray]:
    """Stand a mesh up: the axis of rotational symmetry to +z, the heavier end down.

    The up axis is the principal axis (of the area-weighted surface) about which the surface is
    most nearly rotationally symmetric, measured by how much the silhouette radius varies with
    the azimuth at each height. This is right for objects of revolution whether tall (glass,
    bottle) or flat (bowl, hat), and for a mug, whose handle breaks the symmetry about the other
    two axes far more. The object then stands on its flat base when it has one (a convex-hull
    facet near that axis with much more of the surface lying in it than any facet on the
    opposite end: a mug's base disc against its rim ring), whose normal also fixes the axis
    exactly. Without a clear base the sign puts the centre of mass (volume centroid when
    watertight) below the middle of the extent: the heavier end down. The yaw is left
    arbitrary. The rotation is about the centre of mass and is the smallest one taking the
    chosen up direction to +z (the identity when the mesh already stands that way).

    Parameters
    ----------
    mesh : Mesh

    Returns
    -------
    aligned : Mesh
        The rotated mesh (same vertex order).
    transform : (4, 4) float64
        Homogeneous transform from the input frame to the aligned frame.
    """
    tm = mesh.trimesh
    pts = np.asarray(tm.triangles_center)
    wts = mesh.face_areas
    c = mesh.center_of_mass
    q = pts - c
    cov = (q * wts[:, None]).T @ q / wts.sum()
    _, vecs = np.linalg.eigh(cov)
    axes = [vecs[:, i] / np.linalg.norm(vecs[:, i]) for i in range(3)]
    scores = [_asymmetry(q, wts, a) for a in axes]
    up = axes[int(np.argmin(scores))]
    if up[2] < 0:
        up = -up
    base = _support_normal(mesh, up)
    if base is not None:
        up = -base
    else:
        t = mesh.vertices @ up
        if float(c @ up) > 0.5 * (t.min() + t.max()):
            up = -up
    rot = _rotation_between(up, np.array([0.0, 0.0, 1.0]))
    transform = np.eye(4)
    transform[:3, :3] = rot
    transform[:3, 3] = c - rot @ c
    if np.allclose(rot, np.eye(3)):
        return mesh, readonly(np.eye(4))
    return mesh.transformed(transform), readonly(transform)


def _to_frame(g: AdaptedGrasp, transform: np.ndarray) -> AdaptedGrasp:
    """``g`` with positions and normals moved by the (4, 4) rigid ``transform``."""
    rot, t = transform[:3, :3], transform[:3, 3]
    return replace(
        g,
        positions=readonly(g.positions @ rot.T + t),
        normals=readonly(g.normals @ rot.T),
    )


def _off_region(demo_sig: np.ndarray, new_sig: np.ndarray, height_limit: float) -> bool:
    """True when a contact moved too far in height or crossed to the other side of a wall."""
    if (np.abs(new_sig[:, 0] - demo_sig[:, 0]) > height_limit).any():
        return True
    return bool((demo_sig[:, 2] * new_sig[:, 2] < 0)[
        (np.abs(demo_sig[:, 2]) > 0.3) & (np.abs(new_sig[:, 2]) > 0.3)].any())


def refined_faces_bound(mesh: Mesh, max_edge: float) -> int:
    """Upper-bound estimate of the faces :func:`refine_mesh` adds for ``max_edge`` (m).

    A face whose longest edge is ``L`` is bisected ``k = ceil(log2(L / max_edge))`` times and
    becomes at most about ``4^k`` faces; the estimate is the sum of ``4^k - 1`` (on the
    project's meshes it is 1 to 3 times the faces actually added).
    """
    tri = mesh.vertices[mesh.faces]
    longest = np.sqrt(np.max([np.einsum("ij,ij->i", tri[:, a] - tri[:, b], tri[:, a] - tri[:, b])
                              for a, b in ((0, 1), (1, 2), (2, 0))], axis=0))
    k = np.ceil(np.log2(np.maximum(longest / max_edge, 1.0)))
    return int(min(float(np.sum(4.0 ** np.minimum(k, 40) - 1.0)), 2.0**62))


def refine_mesh(mesh: Mesh, max_edge: float, *,
                max_added_faces: int = WORK.refine_added_faces) -> Mesh:
    """``mesh`` with faces split until no edge is longer than ``max_edge`` (m).

    The surface is unchanged (new vertices lie on the old faces) and the original vertices keep
    their indices: vertex ``i < mesh.n_vertices`` of the result is vertex ``i`` of ``mesh``.
    When that would add more than ``max_added_faces`` faces (by :func:`refined_faces_bound`;
    a surface of very many long triangles, e.g. thousands sharing one edge), ``max_edge`` is
    doubled until it fits, so the work is bounded by the mesh's size, not its geometry.
    """
    import trimesh

    from graspcore.mesh_io import mesh_from_arrays

    if not (np.isfinite(max_edge) and max_edge > 0):
        raise GraspSpecError(f"max_edge must be a number > 0, got {max_edge!r}")
    while refined_faces_bound(mesh, max_edge) > max_added_faces:
        max_edge *= 2.0
    try:
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge,
                                                max_iter=12)
    except ValueError as exc:  # "max_iter exceeded!"
        raise MeshError(f"cannot refine the mesh to {max_edge:.3g} m edges: {exc}",
                        reason="too_complex") from None
    out = mesh_from_arrays(v, f, max_faces=mesh.n_faces + 2 * max_added_faces,
                           max_vertices=mesh.n_vertices + 2 * max_added_faces)
    n = mesh.n_vertices
    if out.n_vertices < n or not np.array_equal(out.vertices[:n], mesh.vertices):
        raise GraspError("refining the mesh reordered its vertices", reason="refine_failed")
    return out


# -- the pipeline --------------------------------------------------------------------------------
def _rank(grasps: list[tuple[AdaptedGrasp, bool]]) -> list[AdaptedGrasp]:
    return [g for g, _ in sorted(grasps, key=lambda gs: (not gs[1], -gs[0].final_epsilon))]


def adapt(
    new_mesh: Mesh,
    candidates: Sequence[Candidate],
    params: AdaptParams = AdaptParams(),
    *,
    new_features: Any = None,
    progress: Callable[[str, float], None] | None = None,
) -> AdaptationResult:
    """Adapt the candidates' demo grasps to ``new_mesh``, falling back down the ranking.

    Parameters
    ----------
    new_mesh : Mesh
    candidates : sequence of Candidate
        Ranked, best first.
    params : AdaptParams
    new_features : MeshFeatures, optional
        Precomputed features of ``new_mesh`` (``params.new_samples`` samples); ignored when
        ``upright="pca"`` rotates the mesh.
    progress : callable(stage, fraction), optional
        Called as work proceeds (``features``, ``correspond``, ``adapt``, ``done``).

    Returns
    -------
    AdaptationResult

    Raises
    ------
    GraspError
        Only for unusable input (no candidates, a candidate without grasps, bad parameters).
    """
    from graspcore.correspondence import CorrespondenceParams, correspond
    from graspcore.features import compute_features

    t_start = time.perf_counter()
    params.validate()
    if not isinstance(new_mesh, Mesh):
        raise GraspError(f"new_mesh must be a graspcore Mesh, got {type(new_mesh).__name__}")
    if len(candidates) == 0:
        raise GraspError("no candidates to adapt from", reason="no_candidates")
    for cand in candidates:
        if len(cand.grasps) == 0:
            raise GraspSpecError(f"candidate {cand.demo_id!r} has no grasps")
    report = progress or (lambda stage, fraction: None)
    corr_params = params.correspondence or CorrespondenceParams()
    seconds = dict.fromkeys(("upright", "new_features", "search_graph", "demo_features",
                             "correspond", "adapt"), 0.0)

    t = time.perf_counter()
    transform = np.eye(4)
    mesh = new_mesh
    if params.upright == "pca":
        mesh, transform = align_upright(new_mesh)
        if not np.allclose(transform, np.eye(4)):
            new_features = None
    n_given = mesh.n_vertices
    max_edge = 4 * params.spacing * mesh.rho
    if params.refine_coarse and float(mesh.edge_lengths.max()) > max_edge:
        mesh = refine_mesh(mesh, max_edge)
        new_features = None
    seconds["upright"] = time.perf_counter() - t
    report("features", 0.0)
    t = time.perf_counter()
    if new_features is None:
        new_features = compute_features(mesh, min(params.new_samples, mesh.n_vertices),
                                        seed=params.seed)
    seconds["new_features"] = time.perf_counter() - t
    t = time.perf_counter()
    graph = search_graph(mesh, params.spacing)
    seconds["search_graph"] = time.perf_counter() - t
    back = np.linalg.inv(transform)

    tried = list(candidates[: params.k] if params.fallback else candidates[:1])
    attempts: list[Attempt] = []
    per_demo: dict[int, list[tuple[AdaptedGrasp, bool]]] = {}
    corr_of: dict[int, Any] = {}  # candidate index -> its correspondence
    demo_of: dict[int, Grasp] = {}  # id(adapted grasp) -> the demo grasp (with normals)
    chosen: int | None = None
    for ci, cand in enumerate(tried):
        report("correspond", ci / len(tried))
        t = time.perf_counter()
        demo_features = cand.features
        if demo_features is None:
            contacts = np.concatenate([np.asarray(g.positions) for g in cand.grasps])
            include = np.unique(cand.mesh.nearest_vertices(contacts))
            demo_features = compute_features(
                cand.mesh, min(max(params.demo_samples, len(include)), cand.mesh.n_vertices),
                include_vertices=include, seed=params.seed)
        t_feat = time.perf_counter() - t
        t = time.perf_counter()
        corr = correspond(demo_features, new_features, params=corr_params, new_mesh=mesh)
        t_corr = time.perf_counter() - t
        seconds["demo_features"] += t_feat
        seconds["correspond"] += t_corr
        corr_of[ci] = corr
        mean_conf = float(np.mean(corr.confidence))
        common: dict[str, Any] = dict(demo_id=cand.demo_id, distance=float(cand.distance),
                      bp_iterations=int(corr.iterations), converged=bool(corr.converged),
                      mean_confidence=mean_conf)
        first_seconds = {"demo_features": t_feat, "correspond": t_corr}
        grasps = [g for g in cand.grasps if params.label is None or g.label == params.label]
        if not grasps:
            attempts.append(Attempt(
                grasp_label=params.label or "", initial_epsilon=0.0, final_epsilon=0.0,
                outcome="failed", reason="no_matching_grasp",
                seconds={**first_seconds, "adapt": 0.0}, **common))
            continue
        results: list[tuple[AdaptedGrasp, bool]] = []
        for gi, demo_grasp in enumerate(grasps):
            report("adapt", (ci + gi / len(grasps)) / len(tried))
            t = time.perf_counter()
            start, _ = transfer_contacts(cand.mesh, demo_grasp.positions,
                                         corr.demo_vertices, corr.new_vertices)
            full = demo_grasp.with_mesh_normals(cand.mesh)
            demo_sig = contact_signature(cand.mesh, full.positions, full.normals)
            if params.snap_radius > 0:
                start = snap_contacts(mesh, start, demo_sig, params.snap_radius)
            reference = grasp_shape(cand.mesh, demo_grasp.positions) if params.keep_shape \
                else None
            adapted = hill_climb(
                mesh, start, epsilon=params.epsilon, friction=params.friction,
                cone_edges=params.cone_edges, graph=graph, max_rounds=params.max_rounds,
                moves=params.moves, reference=reference,
                shape_weight=params.shape_weight if params.keep_shape else 0.0,
                max_drift=params.drift_limit if params.keep_shape else None,
                label=demo_grasp.label,
            )
            t_adapt = time.perf_counter() - t
            seconds["adapt"] += t_adapt
            new_sig = contact_signature(mesh, adapted.positions, adapted.normals)
            if mesh.n_vertices > n_given:  # refined: added vertices are not the caller's
                adapted = replace(adapted, vertices=readonly(
                    np.where(adapted.vertices < n_given, adapted.vertices, -1)),
                    initial_vertices=readonly(np.where(
                        adapted.initial_vertices < n_given, adapted.initial_vertices, -1)))
            if not np.allclose(transform, np.eye(4)):
                adapted = _to_frame(adapted, back)
            if mean_conf < params.min_confidence:
                reason = "low_confidence"
            elif adapted.final_epsilon <= params.epsilon:
                reason = f"epsilon_not_reached ({adapted.stop_reason})"
            elif adapted.max_drift > params.drift_limit:
                reason = "drifted"
            elif params.height_limit is not None and _off_region(
                    demo_sig, new_sig, params.height_limit):
                reason = "off_region"
            else:
                reason = "ok"
            ok = reason == "ok"
            results.append((adapted, ok))
            demo_of[id(adapted)] = full
            attempts.append(Attempt(
                grasp_label=demo_grasp.label, initial_epsilon=adapted.initial_epsilon,
                final_epsilon=adapted.final_epsilon, outcome="success" if ok else "failed",
                reason=reason,
                seconds={**(first_seconds if gi == 0 else
                            {"demo_features": 0.0, "correspond": 0.0}), "adapt": t_adapt},
                rounds=adapted.rounds, evaluations=adapted.evaluations,
                max_drift=adapted.max_drift, grasp=adapted, **common))
        per_demo[ci] = results
        if any(ok for _, ok in results):
            chosen = ci
            break

    success = chosen is not None
    if chosen is None and per_demo:  # the best attempt, marked unsuccessful
        chosen = max(per_demo, key=lambda i: max(g.final_epsilon for g, _ in per_demo[i]))
    ranked = _rank(per_demo[chosen]) if chosen is not None else []
    chosen_corr = None
    if ranked and chosen is not None:
        corr, demo_grasp = corr_of[chosen], demo_of[id(ranked[0])]
        dv = np.asarray(corr.demo_vertices, dtype=np.int64)
        nv = np.asarray(corr.new_vertices, dtype=np.int64)
        # positions on the searched mesh (upright, maybe refined), back in the original frame
        new_points = mesh.vertices[nv] @ back[:3, :3].T + back[:3, 3]
        chosen_corr = ChosenCorrespondence(
            demo_vertices=readonly(dv),
            new_vertices=readonly(np.where(nv < n_given, nv, -1)),  # -1: a refined-in vertex
            demo_points=readonly(np.array(tried[chosen].mesh.vertices[dv])),
            new_points=readonly(np.asarray(new_points, dtype=np.float64)),
            confidence=readonly(np.asarray(corr.confidence, dtype=np.float64)),
            demo_label=demo_grasp.label,
            demo_positions=readonly(np.asarray(demo_grasp.positions, dtype=np.float64)),
            demo_normals=readonly(np.asarray(demo_grasp.normals, dtype=np.float64)),
        )
    seconds["total"] = time.perf_counter() - t_start
    report("done", 1.0)
    return AdaptationResult(
        success=success,
        demo_id=tried[chosen].demo_id if chosen is not None else None,
        grasp=ranked[0] if ranked else None,
        grasps=tuple(ranked),
        attempts=tuple(attempts),
        seconds=seconds,
        upright_transform=readonly(np.array(transform, dtype=np.float64)),
        correspondence=chosen_corr,
        refined_vertices=mesh.n_vertices,
    )
