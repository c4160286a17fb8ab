"""Ferrari-Canny grasp quality of point contacts with friction (thesis ch. 4, DESIGN.md section 3).

Conventions, fixed and tested:

* Friction cone: mu = 0.8, approximated by ``k = 8`` generators of unit length,
  ``f_j = normalise(-n + mu (cos t_j t1 + sin t_j t2))``, ``t_j = 2 pi j / k``, where ``n`` is the
  outward normal and ``t1 = normalise(z x n)`` the horizontal tangent (:func:`tangent_basis`).
* Wrench: ``w = [f ; lambda (p - c) x f]`` with ``c`` the centre of mass and ``lambda = 1 / rho``.
* ``epsilon_l1``: radius of the largest origin-centred ball inside ``conv{w_ij}``; 0 when the origin
  is not strictly inside (eq. 4.7-4.9).
* ``epsilon_linf``: the same for the hull of the Minkowski sum of ``{0} U cone_i``.
* Contact model: hard point contacts with friction (the thesis's, the default); ``"soft"`` adds
  torsional friction about the normal (coefficient gamma, metres; two generators per contact
  ``[-n ; lambda ((p - c) x -n +- gamma n)]``), the model of gripper grasps
  (:func:`primitive_wrenches`). Reference: two antipodal soft contacts on the unit sphere have
  ``epsilon_l1 = (1 / gamma^2 + 2 / (R cos(pi / k))^2)^(-1/2)``,
  ``R = sqrt(2) mu / sqrt(1 + mu^2)``, for gamma up to about 0.5 (0.09853 at gamma = 0.1); two
  hard ones have 0.

Both are computed exactly by a nearest-facet search (an expanding polytope, see
:mod:`graspcore._polytope`) instead of a full 6-D hull: ``epsilon_l1`` equals the plain Qhull value
(:func:`epsilon_l1_qhull`) to ~1e-15 on every grasp where Qhull succeeds, at 5-60x its speed, and
``epsilon_linf`` needs milliseconds where the explicit Minkowski sum
(:func:`epsilon_linf_minkowski`) needs seconds to minutes. :func:`epsilon_l1_batch` runs the
search for many grasps in lock step, with an optional ``beat`` bound for hill climbing.

A grasp without force closure is a result (``epsilon = 0``, ``force_closure = False``, with the
reason), never an exception.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from graspcore._polytope import (
    LOCK_BASE,
    Search,
    initial_simplex,
    minkowski_support,
    nearest_facet,
    nearest_facets_lockstep,
    point_support,
)
from graspcore.constants import GRASP, TOL
from graspcore.errors import GraspSpecError, invalid_parameter
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, readonly


@dataclass(frozen=True)
class QualityResult:
    """Ferrari-Canny quality of one grasp.

    Attributes
    ----------
    epsilon_l1 : float
        Largest origin-centred ball in the convex hull of the primitive wrenches (0 if none).
    epsilon_linf : float or None
        The same for the Minkowski-sum hull; None when it was not asked for.
    force_closure : bool
        True when the origin lies strictly inside the wrench hull.
    reason : str
        ``"ok"``, or why the quality is 0: ``"rank_deficient"``, ``"origin_outside"``,
        ``"too_few_contacts"``, ``"hull_failed"``.
    positions, normals : (c, 3) float64
        The contact positions and outward normals actually used.
    center_of_mass : (3,) float64
    torque_scale : float
        lambda = 1 / rho.
    friction : float
    cone_edges : int
    seconds : float
    contact_model : str
        ``"hard"`` (point contacts with friction) or ``"soft"`` (plus torsional friction).
    torsion : float
        gamma (m) of the soft-finger model; 0 for hard contacts.
    """

    epsilon_l1: float
    epsilon_linf: float | None
    force_closure: bool
    reason: str
    positions: FloatArray
    normals: FloatArray
    center_of_mass: FloatArray
    torque_scale: float
    friction: float
    cone_edges: int
    seconds: float = field(default=0.0, compare=False)
    contact_model: str = "hard"
    torsion: float = 0.0

    @property
    def good(self) -> bool:
        """True when ``epsilon_l1`` exceeds the thesis's 0.01."""
        return self.epsilon_l1 > GRASP.good_epsilon


def tangent_basis(normals: np.ndarray) -> tuple[FloatArray, FloatArray]:
    """Orthonormal tangents ``(t1, t2)`` orienting each discretised friction cone.

    ``t1`` is the horizontal tangent ``normalise(z x n)`` (``x`` where ``n`` is vertical) and
    ``t2 = n x t1``. Tying the pyramid to +z (the up axis every mesh shares) makes the quality
    exactly invariant to rotation about z and to translation, the motions an upright object
    arrives with; a general rotation changes it only by the pyramid's approximation error.

    Parameters
    ----------
    normals : (c, 3) float
        Unit normals.

    Returns
    -------
    t1, t2 : (c, 3) float64
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    t1 = np.stack([-n[:, 1], n[:, 0], np.zeros(len(n))], axis=1)  # z x n
    norm = np.linalg.norm(t1, axis=1)
    vertical = norm < 1e-9
    t1[vertical] = [1.0, 0.0, 0.0]
    norm[vertical] = 1.0
    t1 /= norm[:, None]
    t2 = np.cross(n, t1)
    return t1, t2


def friction_cones(
    normals: np.ndarray, friction: float | np.ndarray = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
) -> FloatArray:
    """Unit-length friction-cone generators pushing along the inward normal.

    Parameters
    ----------
    normals : (c, 3) float
        Outward unit normals.
    friction : float or (c,) float
        Coulomb coefficient mu >= 0, one for all contacts or one per contact.
    cone_edges : int
        Number of generators k >= 3.

    Returns
    -------
    forces : (c, k, 3) float64
    """
    _check_params(friction, cone_edges)
    n = _unit(normals)
    t1, t2 = tangent_basis(n)
    theta = 2.0 * np.pi * np.arange(cone_edges) / cone_edges
    mu = _friction_of(friction, len(n), "contact")
    f = (
        -n[:, None, :]
        + mu * np.cos(theta)[None, :, None] * t1[:, None, :]
        + mu * np.sin(theta)[None, :, None] * t2[:, None, :]
    )
    return f / np.linalg.norm(f, axis=2, keepdims=True)


def primitive_wrenches(
    positions: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    torque_scale: float,
    friction: float | np.ndarray = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    *,
    contact_model: str = "hard",
    torsion: float = GRASP.torsion,
) -> FloatArray:
    """Primitive contact wrenches ``[f ; lambda (p - c) x f]``.

    Parameters
    ----------
    positions, normals : (c, 3) float
        Contact points and outward unit normals.
    center : (3,) float
        Centre of mass.
    torque_scale : float
        lambda (1 / rho).
    friction : float or (c,) float
        mu, one for all contacts or one per contact (:func:`friction_cones`).
    contact_model : ``"hard"`` or ``"soft"``
        ``"hard"`` (the thesis's point contact with friction, the default): the ``k`` cone edges.
        ``"soft"`` (soft finger, DESIGN section 3, gripper grasps): the ``k`` cone edges plus two
        torsional generators per contact, ``[-n ; lambda ((p - c) x -n +- gamma n)]``: the unit
        normal push with the largest torsional friction it can carry. With the cone edges these
        span the inscribed linearisation of the soft-finger limit surface
        ``(|f_t| / mu)^2 + (tau_n / gamma)^2 <= f_n^2`` at unit normal force (GraspIt!'s
        soft-finger contact); the torsion is scaled by lambda exactly like the
        moment of the other generators, so it stays dimensionless. (Dex-Net appends *pure*
        torques ``[0 ; +-gamma n]`` instead, which lets a contact resist torsion without any
        normal force; we do not.)
    torsion : float
        gamma (m): the torque about the normal a unit normal force can resist, ``>= 0``. For a
        circular patch of radius ``a`` under uniform pressure ``gamma = 2/3 mu a``; the default
        :data:`GRASP.torsion <graspcore.constants.GraspDefaults.torsion>` is a 5 mm patch.

    Returns
    -------
    wrenches : (c * m, 6) float64
        Contact-major, ``m = k`` (hard) or ``k + 2`` (soft): rows ``i * m ... i * m + m - 1``
        belong to contact ``i``, the two torsional rows (``+gamma``, ``-gamma``) last.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    f = friction_cones(normals, friction, cone_edges)  # (c, k, 3)
    soft = _contact_model(contact_model) == "soft"
    if soft:
        if not (np.isfinite(torsion) and torsion >= 0):
            raise GraspSpecError(f"torsion must be a finite number >= 0, got {torsion!r}")
        push = -_unit(normals)[:, None, :]
        f = np.concatenate([f, push, push], axis=1)  # (c, k + 2, 3)
    r = (p - np.asarray(center, dtype=np.float64))[:, None, :]
    tau = torque_scale * np.cross(np.broadcast_to(r, f.shape), f)
    if soft:
        spin = torque_scale * torsion * -push[:, 0, :]  # lambda gamma n
        tau[:, -2] += spin
        tau[:, -1] -= spin
    return np.concatenate([f, tau], axis=2).reshape(-1, 6)


CONTACT_MODELS = ("hard", "soft")


def _contact_model(name: str) -> str:
    if name not in CONTACT_MODELS:
        raise GraspSpecError(f"contact_model must be 'hard' or 'soft', got {name!r}")
    return name


def generators_per_contact(cone_edges: int, contact_model: str = "hard") -> int:
    """Rows of :func:`primitive_wrenches` per contact: ``k``, or ``k + 2`` for soft fingers."""
    return cone_edges + (2 if _contact_model(contact_model) == "soft" else 0)


def _rank_deficient(points: np.ndarray) -> bool:
    """True when ``points`` do not span 6-D affinely (the hull has no interior)."""
    if len(points) < 7:
        return True
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return bool(sv[-1] <= TOL.hull * max(sv[0], 1.0))


def _hull_min_offset(points: np.ndarray, options: str | None = None) -> tuple[float, str]:
    """Plain reference: the nearest facet of one full Qhull hull (0 if not strictly inside).

    ``options`` are extra Qhull options (``None``: scipy's defaults, the plain baseline).
    """
    if _rank_deficient(points):
        return 0.0, "rank_deficient"
    try:
        hull = ConvexHull(points, qhull_options=options)
    except QhullError:
        return 0.0, "hull_failed"
    dist = -hull.equations[:, -1]  # inside: n.x + d <= 0, so the origin's distance is -d
    eps = float(dist.min())
    if eps <= TOL.hull:
        return 0.0, "origin_outside"
    return eps, "ok"


def _epsilon_l1_search(
    w: np.ndarray, *, beat: float | None = None, probes: np.ndarray | None = None
) -> tuple[float, str, Search | None]:
    """epsilon_L1 of a full-rank wrench set by the nearest-facet search (Qhull if it fails)."""
    start = initial_simplex(w, 1e-9 * max(1.0, float(np.abs(w).max())))
    if start is None:
        return 0.0, "rank_deficient", None
    scale = float(np.sqrt(np.einsum("ij,ij->i", w, w).max()))
    found = nearest_facet(point_support(w), w[start], scale, beat=beat, probes=probes)
    if found.epsilon is None:  # numerical trouble (not seen in tests): the full hull instead
        eps, reason = _hull_min_offset(w)
        if reason == "hull_failed":  # Qhull's own precision error: joggled input (~1e-11)
            eps, reason = _hull_min_offset(w, "QJ")
        return eps, reason, found
    if found.epsilon <= TOL.hull:
        return 0.0, "origin_outside", found
    return found.epsilon, "ok", found


def epsilon_l1(wrenches: np.ndarray) -> float:
    """Ferrari-Canny L1 quality of a primitive wrench set (exact nearest-facet search).

    Equal to :func:`epsilon_l1_qhull` (the full hull) to about 1e-12.

    Parameters
    ----------
    wrenches : (w, 6) float
        Primitive wrenches (see :func:`primitive_wrenches`).
    """
    w = np.asarray(wrenches, dtype=np.float64).reshape(-1, 6)
    if _rank_deficient(w):
        return 0.0
    return _epsilon_l1_search(w)[0]


def epsilon_l1_qhull(wrenches: np.ndarray) -> float:
    """Plain reference for :func:`epsilon_l1`: one full ``scipy.spatial.ConvexHull``.

    Parameters
    ----------
    wrenches : (w, 6) float
    """
    return _hull_min_offset(np.asarray(wrenches, dtype=np.float64).reshape(-1, 6))[0]


def epsilon_l1_batch(
    positions: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    torque_scale: float,
    *,
    friction: float | np.ndarray = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    beat: float | None = None,
    contact_model: str = "hard",
    torsion: float = GRASP.torsion,
) -> FloatArray:
    """epsilon_L1 of many grasps with the same contact count (e.g. hill-climbing neighbours).

    Parameters
    ----------
    positions, normals : (b, c, 3) float
        Contacts and outward normals of ``b`` grasps.
    center : (3,) float
    torque_scale : float
        lambda = 1 / rho.
    friction : float or (b,) float
        mu >= 0, one for all grasps or one per grasp (e.g. the drawn mu of robustness trials):
        grasp ``g`` is evaluated exactly as :func:`epsilon_l1` with ``friction[g]``.
    beat : float, optional
        Only values above ``beat`` matter (hill climbing). A grasp proven unable to exceed
        ``beat`` returns some value ``<= beat`` (an upper bound on its epsilon, not its exact
        value); every grasp whose epsilon exceeds ``beat`` gets it exactly.

    Returns
    -------
    epsilon : (b,) float64
        Equal to :func:`epsilon_l1` of each grasp (to about 1e-12) unless ``beat`` cut it short.
    contact_model, torsion
        As in :func:`primitive_wrenches`.
    """
    _check_params(friction, cone_edges)
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3:
        raise GraspSpecError(f"positions must have shape (b, c, 3), got {p.shape}")
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != p.shape:
        raise GraspSpecError(f"normals must have the shape of positions {p.shape}, got {n.shape}")
    if not np.isfinite(p).all():
        raise GraspSpecError("contact positions must be finite")
    if beat is not None and not np.isfinite(beat):
        raise invalid_parameter("beat", "a finite number or None", beat)
    b, c = p.shape[:2]
    mu = _friction_of(friction, b, "grasp")
    out = np.zeros(b)
    if b == 0 or c < 2:
        return out
    w = primitive_wrenches(
        p.reshape(-1, 3), _unit(n), np.asarray(center, dtype=np.float64).reshape(3),
        torque_scale, mu if np.ndim(mu) == 0 else np.repeat(mu.reshape(b), c), cone_edges,
        contact_model=contact_model, torsion=torsion,
    ).reshape(b, c * generators_per_contact(cone_edges, contact_model), 6)
    sv = np.linalg.svd(w - w.mean(axis=1, keepdims=True), compute_uv=False)
    full = sv[:, -1] > TOL.hull * np.maximum(sv[:, 0], 1.0)
    todo = np.flatnonzero(full)
    if len(todo) and w.shape[1] < LOCK_BASE:
        scale = np.maximum(1.0, np.abs(w[todo]).max(axis=(1, 2)))
        starts = [initial_simplex(w[g], 1e-9 * s) for g, s in zip(todo, scale, strict=True)]
        ranked = np.array([s is not None for s in starts], dtype=bool)
        todo, rest = todo[ranked], todo[~ranked]
        found = nearest_facets_lockstep(
            w[todo], np.array([s for s in starts if s is not None]).reshape(-1, 7), beat
        ) if len(todo) else (np.zeros(0), np.zeros(0, dtype=bool))
        if found is not None:
            eps, failed = found
            out[todo] = np.where(eps > TOL.hull, eps, 0.0)
            todo = np.concatenate([todo[failed], rest])
        else:
            todo = np.concatenate([todo, rest])
    probes: list[np.ndarray] = []  # nearest-facet normals of earlier grasps: cheap upper bounds
    for g in todo:
        eps_g, _, search = _epsilon_l1_search(
            w[g], beat=beat, probes=np.asarray(probes[-4:]) if probes else None
        )
        out[g] = eps_g
        if beat is not None and search is not None and search.direction is not None:
            probes.append(search.direction)
    return out


def _minkowski_vertices(cones: np.ndarray) -> np.ndarray:
    """Vertices of conv(sum_i ({0} U cone_i)), built one contact at a time with hull pruning."""
    acc = np.zeros((1, 6))
    for cone in cones:
        pts = np.concatenate([np.zeros((1, 6)), cone])
        summed = (acc[:, None, :] + pts[None, :, :]).reshape(-1, 6)
        if len(summed) > 7 and len(acc) > 1:
            try:
                hull = ConvexHull(summed)
                summed = summed[hull.vertices]
            except QhullError:
                pass  # lower-dimensional so far: keep every point
        acc = summed
    return acc


def epsilon_linf_minkowski(wrenches: np.ndarray, cone_edges: int) -> float:
    """Plain reference for :func:`epsilon_linf`: the explicit Minkowski sum and its full hull.

    Exponential in the contact count (about 1 s for 3 contacts, 10 s for 4, 110 s for 5).

    Parameters
    ----------
    wrenches : (c * k, 6) float
    cone_edges : int
    """
    w = np.asarray(wrenches, dtype=np.float64).reshape(-1, cone_edges, 6)
    return _hull_min_offset(_minkowski_vertices(w))[0]


def epsilon_linf(wrenches: np.ndarray, cone_edges: int) -> float:
    """Ferrari-Canny L-infinity quality: the hull of the Minkowski sum of ``{0} U cone_i``.

    The nearest-facet search sees the sum only through its support function (the sum of the
    contacts' supports), so the ``(k + 1) ** c`` sums are never formed.

    Parameters
    ----------
    wrenches : (c * k, 6) float
        Contact-major primitive wrenches.
    cone_edges : int
        k.
    """
    w = np.asarray(wrenches, dtype=np.float64).reshape(-1, 6)
    if _rank_deficient(w):
        return 0.0
    cones = w.reshape(-1, cone_edges, 6)
    support = minkowski_support(cones)
    # Start from large-volume points of the sum: the supports along +-axes and along each
    # primitive wrench, and the primitive wrenches themselves (they span 6-D, checked above).
    dirs = np.concatenate([np.eye(6), -np.eye(6), w / np.linalg.norm(w, axis=1, keepdims=True)])
    cand = np.concatenate([np.array([support(u)[1] for u in dirs]), w])
    start = initial_simplex(cand, 1e-9 * max(1.0, float(np.abs(w).max())))
    if start is None:
        return epsilon_linf_minkowski(w, cone_edges)
    scale = float(np.linalg.norm(np.linalg.norm(cones, axis=2).max(axis=1)))
    found = nearest_facet(support, cand[start], scale)
    if found.epsilon is None:
        return epsilon_linf_minkowski(w, cone_edges)
    return found.epsilon if found.epsilon > TOL.hull else 0.0


def _unit(v: np.ndarray) -> FloatArray:
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if not np.isfinite(v).all() or (norm < 1e-12).any():
        raise GraspSpecError("contact normals must be finite and non-zero")
    return v / norm


def _check_params(friction: float | np.ndarray, cone_edges: int) -> None:
    mu = np.asarray(friction, dtype=np.float64)
    if not (np.isfinite(mu).all() and (mu >= 0).all()):
        raise invalid_parameter("friction", "a finite number >= 0 (each)", friction)
    if int(cone_edges) != cone_edges or cone_edges < 3:
        raise invalid_parameter("cone_edges", "an integer >= 3", cone_edges)


def _friction_of(friction: float | np.ndarray, count: int, per: str) -> float | FloatArray:
    """``friction`` as a float, or as a ``(count, 1, 1)`` array when given one mu per ``per``."""
    if np.ndim(friction) == 0:
        return float(friction)
    mu = np.asarray(friction, dtype=np.float64)
    if mu.shape != (count,):
        raise invalid_parameter("friction", f"a number or an array of shape ({count},), one "
                                f"per {per}", mu.shape)
    return mu.reshape(count, 1, 1)


def grasp_quality(
    positions: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    torque_scale: float,
    *,
    friction: float = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    linf: bool = True,
    contact_model: str = "hard",
    torsion: float = GRASP.torsion,
) -> QualityResult:
    """Quality of contacts given with explicit normals, centre of mass and torque scale.

    Parameters
    ----------
    positions, normals : (c, 3) float
        Contact points and outward normals (normalised here).
    center : (3,) float
    torque_scale : float
        lambda = 1 / rho.
    linf : bool
        Also compute the (slower) L-infinity quality.
    contact_model, torsion
        ``"hard"`` (default) or ``"soft"`` with gamma (m), as in :func:`primitive_wrenches`.
    """
    t0 = time.perf_counter()
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(p).all():
        raise GraspSpecError("contact positions must be finite")
    n = _unit(normals)
    if len(n) != len(p):
        raise GraspSpecError(f"{len(p)} positions but {len(n)} normals")
    c = np.asarray(center, dtype=np.float64).reshape(3)
    if len(p) < 2:
        e1, reason, einf = 0.0, "too_few_contacts", (0.0 if linf else None)
    else:
        w = primitive_wrenches(p, n, c, torque_scale, friction, cone_edges,
                               contact_model=contact_model, torsion=torsion)
        if _rank_deficient(w):
            e1, reason = 0.0, "rank_deficient"
        else:
            e1, reason, _ = _epsilon_l1_search(w)
        per_contact = generators_per_contact(cone_edges, contact_model)
        einf = (epsilon_linf(w, per_contact) if e1 > 0 else 0.0) if linf else None
    return QualityResult(
        epsilon_l1=e1,
        epsilon_linf=einf,
        force_closure=e1 > 0,
        reason=reason,
        positions=readonly(p.copy()),
        normals=readonly(n),
        center_of_mass=readonly(c.copy()),
        torque_scale=float(torque_scale),
        friction=float(friction),
        cone_edges=int(cone_edges),
        seconds=time.perf_counter() - t0,
        contact_model=_contact_model(contact_model),
        torsion=float(torsion) if contact_model == "soft" else 0.0,
    )


def evaluate_grasp(
    mesh: Mesh,
    positions: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    friction: float = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    linf: bool = True,
    contact_model: str = "hard",
    torsion: float = GRASP.torsion,
) -> QualityResult:
    """Quality of a grasp on ``mesh``; missing normals come from the closest surface point.

    Parameters
    ----------
    mesh : Mesh
    positions : (c, 3) float
    normals : (c, 3) float, optional
        Outward normals; rows of NaN (or ``None`` for all) are taken from the mesh.
    contact_model, torsion
        ``"hard"`` (default) or ``"soft"`` with gamma (m), as in :func:`primitive_wrenches`.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if normals is None:
        n = np.full_like(p, np.nan)
    else:
        n = np.array(normals, dtype=np.float64).reshape(-1, 3)
        if len(n) != len(p):
            raise GraspSpecError(f"{len(p)} positions but {len(n)} normals")
    missing = np.isnan(n).any(axis=1)
    if missing.any():
        n[missing] = mesh.closest_points(p[missing]).normal
    return grasp_quality(
        p, n, mesh.center_of_mass, 1.0 / mesh.rho,
        friction=friction, cone_edges=cone_edges, linf=linf,
        contact_model=contact_model, torsion=torsion,
    )
