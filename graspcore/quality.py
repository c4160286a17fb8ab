"""Ferrari-Canny grasp quality of point contacts with friction (thesis ch. 4, DESIGN.md section 3).

Conventions, fixed and tested:

* Friction cone: mu = 0.8, approximated by ``k = 8`` generators of unit length,
  ``f_j = normalise(-n + mu (cos t_j t1 + sin t_j t2))``, ``t_j = 2 pi j / k``, where ``n`` is the
  outward normal and ``t1 = normalise(z x n)`` the horizontal tangent (:func:`tangent_basis`).
* Wrench: ``w = [f ; lambda (p - c) x f]`` with ``c`` the centre of mass and ``lambda = 1 / rho``.
* ``epsilon_l1``: radius of the largest origin-centred ball inside ``conv{w_ij}``; 0 when the origin
  is not strictly inside (eq. 4.7-4.9).
* ``epsilon_linf``: the same for the hull of the Minkowski sum of ``{0} U cone_i``.

A grasp without force closure is a result (``epsilon = 0``, ``force_closure = False``, with the
reason), never an exception.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from graspcore.constants import GRASP, TOL
from graspcore.errors import GraspSpecError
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
    normals: np.ndarray, friction: float = GRASP.friction, cone_edges: int = GRASP.cone_edges
) -> FloatArray:
    """Unit-length friction-cone generators pushing along the inward normal.

    Parameters
    ----------
    normals : (c, 3) float
        Outward unit normals.
    friction : float
        Coulomb coefficient mu >= 0.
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
    f = (
        -n[:, None, :]
        + friction * np.cos(theta)[None, :, None] * t1[:, None, :]
        + friction * np.sin(theta)[None, :, None] * t2[:, None, :]
    )
    return f / np.linalg.norm(f, axis=2, keepdims=True)


def primitive_wrenches(
    positions: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    torque_scale: float,
    friction: float = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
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

    Returns
    -------
    wrenches : (c * k, 6) float64
        Contact-major: rows ``i * k ... i * k + k - 1`` belong to contact ``i``.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    f = friction_cones(normals, friction, cone_edges)  # (c, k, 3)
    r = (p - np.asarray(center, dtype=np.float64))[:, None, :]
    tau = torque_scale * np.cross(np.broadcast_to(r, f.shape), f)
    return np.concatenate([f, tau], axis=2).reshape(-1, 6)


def _hull_min_offset(points: np.ndarray) -> tuple[float, str]:
    """Distance from the origin to the nearest facet of conv(points), 0 if not strictly inside."""
    if len(points) < 7:
        return 0.0, "rank_deficient"
    centered = points - points.mean(axis=0)
    sv = np.linalg.svd(centered, compute_uv=False)
    if sv[-1] <= TOL.hull * max(sv[0], 1.0):
        return 0.0, "rank_deficient"
    try:
        hull = ConvexHull(points)
    except QhullError:
        return 0.0, "hull_failed"
    dist = -hull.equations[:, -1]  # inside: n.x + d <= 0, so the origin's distance is -d
    eps = float(dist.min())
    if eps <= TOL.hull:
        return 0.0, "origin_outside"
    return eps, "ok"


def epsilon_l1(wrenches: np.ndarray) -> float:
    """Ferrari-Canny L1 quality of a primitive wrench set.

    Parameters
    ----------
    wrenches : (w, 6) float
        Primitive wrenches (see :func:`primitive_wrenches`).
    """
    return _hull_min_offset(np.asarray(wrenches, dtype=np.float64))[0]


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


def epsilon_linf(wrenches: np.ndarray, cone_edges: int) -> float:
    """Ferrari-Canny L-infinity quality: the Minkowski-sum hull of ``{0} U cone_i``.

    Parameters
    ----------
    wrenches : (c * k, 6) float
        Contact-major primitive wrenches.
    cone_edges : int
        k.
    """
    w = np.asarray(wrenches, dtype=np.float64).reshape(-1, cone_edges, 6)
    return _hull_min_offset(_minkowski_vertices(w))[0]


def _unit(v: np.ndarray) -> FloatArray:
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if not np.isfinite(v).all() or (norm < 1e-12).any():
        raise GraspSpecError("contact normals must be finite and non-zero", reason="invalid_grasp")
    return v / norm


def _check_params(friction: float, cone_edges: int) -> None:
    if not (np.isfinite(friction) and friction >= 0):
        raise GraspSpecError(f"friction must be a finite number >= 0, got {friction!r}")
    if int(cone_edges) != cone_edges or cone_edges < 3:
        raise GraspSpecError(f"cone_edges must be an integer >= 3, got {cone_edges!r}")


def grasp_quality(
    positions: np.ndarray,
    normals: np.ndarray,
    center: np.ndarray,
    torque_scale: float,
    *,
    friction: float = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    linf: bool = True,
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
        w = primitive_wrenches(p, n, c, torque_scale, friction, cone_edges)
        e1, reason = _hull_min_offset(w)
        einf = (epsilon_linf(w, cone_edges) if e1 > 0 else 0.0) if linf else None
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
    )


def evaluate_grasp(
    mesh: Mesh,
    positions: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    friction: float = GRASP.friction,
    cone_edges: int = GRASP.cone_edges,
    linf: bool = True,
) -> QualityResult:
    """Quality of a grasp on ``mesh``; missing normals come from the closest surface point.

    Parameters
    ----------
    mesh : Mesh
    positions : (c, 3) float
    normals : (c, 3) float, optional
        Outward normals; rows of NaN (or ``None`` for all) are taken from the mesh.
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
    )
