"""Pose-free alignment: the rotation that brings a new object into a reference object's frame.

A robot sees an object in its camera's frame, not standing upright in the demo's frame. This
module estimates the rotation ``R`` such that ``R (x - c_new)`` lies on the reference surface
``(y - c_ref)``, for objects of the same kind but not the same shape (a new mug against the
demo mug), with no prior on the pose:

1. **Samples.** Both surfaces are sampled uniformly by area (seeded), centred on their area
   centroids and divided by their RMS radius, so size differences between instances do not
   matter (:func:`normalised_samples`).
2. **Candidates.** The 24 proper rotations that map the new object's principal axes onto the
   reference's with every sign and permutation (the PCA ambiguity), plus a coarse grid of
   SO(3): the 60 rotations of the icosahedral group and the same 60 turned by a fixed seeded
   offset (about 37 degrees to the nearest grid rotation at worst, 120 in all). The identity
   is one of them, so ``as_is`` is always considered.
3. **Score.** Each candidate is scored by the symmetric chamfer distance (mean nearest-
   neighbour distance both ways, in units of the RMS radius) between small samples, all
   candidates in one stacked k-d tree query per direction (``d(R p, Q) = d(p, R^T Q)``).
4. **Refine.** The best few candidates at least 20 degrees apart are refined together by
   rotation-only symmetric ICP (centroids stay matched; a batched Kabsch step per
   iteration) on larger samples, and scored again; so are the best few coarse candidates
   that put the surface somewhere else than the winner does (the upside-down glass that no
   yaw of the upright one can reach), so that there is an alternative to compare with.
5. **Symmetry and confidence.** A refined rotation is *equivalent* to the best when the new
   object turned by it lies on the new object turned by the best one as closely as two
   independent samples of the same surface lie on each other (98th percentile of the
   nearest-neighbour distances, which a handle of a few per cent of the surface moves;
   within :attr:`AlignParams.equivalence` of that floor): then ``R_best^T R_i`` is a
   symmetry of the object and either rotation is right. The object is *symmetric* when an
   equivalent rotation is more than 15 degrees from the best (a can, a bowl).
   ``confidence = 1 - best / runner_up``, where ``runner_up`` is the best score of a refined
   rotation that is *not* equivalent and lies more than ``separation_deg`` from the best (a
   few degrees off is the same answer, not an alternative): 0 when two different poses fit
   equally well, near 1 when one pose fits far better than any other, and 1 when refinement
   from every start converged to equivalent poses (a cup, whose upside-down start turns
   back upright). The pose as given is always refined as well and kept when it scores within
   3 % of the best (``prefer_given``), exactly so when its surface is equivalent to the best:
   an upright object is left as it is.

With ``partial=True`` (a point cloud from one or two views against a complete reference) the
score and ICP only measure the new points' distance to the reference (the unseen side has no
points to match), both are scaled by the reference's radius, and ICP also moves the
translation (the centroid of a partial view is not the object's). This mode is experimental:
against another instance of the family, a single 640 x 480 view is not reliably aligned (the
rotation error of a mug's view ranged from 20 to 180 degrees in a first measurement), so for
point clouds use the camera pose (the robot knows gravity) rather than ``upright="auto"``.

The module is numpy and scipy only; it never looks at descriptors or correspondences, so the
pipeline can call it before either (``upright="auto"``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from graspcore.errors import GraspError
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, readonly


@dataclass(frozen=True)
class AlignParams:
    """Parameters of :func:`align` (see the module docstring).

    Attributes
    ----------
    n_score : int
        Points per object when scoring every candidate.
    n_refine_samples : int
        Points per object during ICP and the final scoring.
    n_refine : int
        How many of the best-scoring candidates are refined.
    separation_deg : float
        Refined candidates are at least this far apart (geodesic angle).
    icp_iterations : int
        ICP iterations on ``n_refine_samples`` points per object, after
        ``icp_coarse_iterations``.
    icp_coarse_iterations : int
        ICP iterations first run on the ``n_score`` scoring samples (coarse to fine: a third
        of the points, so a third of the k-d tree queries per iteration). 0 with
        ``icp_iterations=20`` is the previous alignment (:data:`THOROUGH`).
    n_alternatives : int
        Coarse candidates that put the surface elsewhere than the best refined one, refined
        too, so that the confidence has a non-equivalent alternative to compare with.
    grid : bool
        Add the 120-rotation grid to the 24 principal-axes candidates.
    equivalence : float
        A rotation is equivalent to the best one when the surfaces they produce are within this
        factor of the sampling floor.
    symmetry_deg : float
        Equivalent rotations farther than this from the best make the object symmetric.
    partial : bool
        The new object is a partial view (one-sided score, ICP with translation).
    prefer_given : bool
        Keep the pose as given (the identity) when it is equivalent to the best rotation found,
        so that an object already in the reference's frame is not turned (by a degree of ICP
        noise, or about its own axis of symmetry). The pose as given is always refined too, and
        kept when its refined score is within ``given_tolerance`` (relative) of the best: two
        near-equal fits are no reason to turn the input. Not with ``partial``.
    given_tolerance : float
    consult_on : {"up", "rotation"}
        Which confidence :func:`graspcore.upright.consensus_upright` compares with its
        threshold to decide whether to consult other references: :attr:`Alignment.
        up_confidence` (the up axis is ambiguous) or :attr:`Alignment.confidence` (the whole
        rotation is, e.g. a mug's handle direction: the previous rule, :data:`THOROUGH`).
    seed : int
    """

    n_score: int = 256
    n_refine_samples: int = 768
    n_refine: int = 10
    separation_deg: float = 20.0
    icp_iterations: int = 8
    icp_coarse_iterations: int = 12
    n_alternatives: int = 3
    grid: bool = True
    equivalence: float = 1.3
    symmetry_deg: float = 15.0
    partial: bool = False
    prefer_given: bool = True
    given_tolerance: float = 0.03
    consult_on: str = "up"
    seed: int = 0

    def validate(self) -> None:
        for name in ("n_score", "n_refine_samples", "n_refine"):
            if int(getattr(self, name)) < 1:
                raise GraspError(f"{name} must be a positive integer", reason="invalid_params")
        if self.icp_iterations < 0 or self.icp_coarse_iterations < 0 or self.equivalence <= 0:
            raise GraspError("icp_iterations and icp_coarse_iterations must be >= 0 and "
                             "equivalence > 0",
                             reason="invalid_params")
        if self.consult_on not in ("up", "rotation"):
            raise GraspError("consult_on must be 'up' or 'rotation'", reason="invalid_params")

    def ambiguity(self, alignment: Alignment) -> float:
        """The confidence that ``consult_on`` names: :attr:`Alignment.up_confidence` or
        :attr:`Alignment.confidence`."""
        return alignment.up_confidence if self.consult_on == "up" else alignment.confidence


@dataclass(frozen=True)
class Alignment:
    """The rotation bringing a new object into the reference frame, with its diagnostics.

    Attributes
    ----------
    rotation : (3, 3) float64
        Proper rotation: new-object directions to reference directions.
    transform : (4, 4) float64
        The rotation about the new object's centroid, ``x -> R (x - c_new) + c_new``: the new
        object turned into the reference's orientation where it stands (what ``upright`` uses).
    to_reference : (4, 4) float64
        Rigid map onto the reference's position, ``x -> R (x - c_new) + c_ref`` (+ the refined
        translation when ``partial``).
    score : float
        Chamfer distance after refinement, in units of the RMS radius (the reference's when
        partial); compare with ``floor``.
    floor : float
        The same measure between two independent samples of the new object itself: what a
        perfect fit of the same shape scores.
    runner_up : float
        Best score of a refined rotation not equivalent to the best one and more than
        ``separation_deg`` from it (``inf`` when every
        refined rotation is equivalent: a sphere).
    confidence : float
        ``1 - score / runner_up`` in [0, 1].
    symmetric : bool
        An equivalent rotation lies more than ``symmetry_deg`` from the best one.
    equivalent : (k, 3, 3) float64
        The refined rotations equivalent to the best (the best first): any of them is right.
    candidates : int
        How many rotations were scored.
    seconds : float
    """

    rotation: FloatArray
    transform: FloatArray
    to_reference: FloatArray
    score: float
    floor: float
    runner_up: float
    confidence: float
    symmetric: bool
    equivalent: FloatArray
    candidates: int
    seconds: float
    angle_deg: float = field(default=0.0)
    """Rotation angle of :attr:`rotation` (degrees): how far the input was from the frame."""
    reference: int = field(default=0)
    """Which of several references this alignment is to (0: the first;
    :func:`graspcore.upright.consensus_upright`)."""
    consulted: int = field(default=1)
    """How many references were aligned to before choosing this alignment."""
    up_runner_up: float = field(default=float("inf"))
    """Best score of a refined rotation that is an alternative (as for :attr:`runner_up`) *and*
    puts the up axis more than :data:`UP_SEPARATION_DEG` from the best one's (upside down, on
    its side): a mug's handle turned about +z is no alternative here."""
    up_confidence: float = field(default=1.0)
    """``1 - score / up_runner_up`` in [0, 1], at least :attr:`confidence`: how sure the up axis
    is, which is all ``upright`` uses (the yaw is harmless). :func:`graspcore.upright.
    consensus_upright` consults other references when it is low."""

    @property
    def up(self) -> FloatArray:
        """(3,) the new object's up direction in its own frame: where ``R`` sends +z from."""
        return np.asarray(self.rotation).T @ np.array([0.0, 0.0, 1.0])

    @property
    def tilt_deg(self) -> float:
        """Angle (degrees) between the new object's up direction and its +z: the tilt that
        ``upright`` corrects (the rest of the rotation is a yaw about +z)."""
        return float(np.degrees(np.arccos(np.clip(self.up[2], -1.0, 1.0))))

    def to_json(self) -> dict[str, object]:
        return {
            "rotation": np.asarray(self.rotation).tolist(),
            "up": self.up.tolist(),
            "tilt_deg": self.tilt_deg,
            "transform": np.asarray(self.transform).tolist(),
            "angle_deg": self.angle_deg,
            "score": self.score,
            "floor": self.floor,
            "runner_up": None if not np.isfinite(self.runner_up) else self.runner_up,
            "confidence": self.confidence,
            "symmetric": self.symmetric,
            "equivalent_rotations": int(len(self.equivalent)),
            "candidates": self.candidates,
            "seconds": self.seconds,
            "reference": self.reference,
            "consulted": self.consulted,
            "up_confidence": self.up_confidence,
        }


UP_SEPARATION_DEG = 20.0
"""Up axes farther apart than this are different answers for :attr:`Alignment.up_confidence`."""


# -- samples --------------------------------------------------------------------------------------
def sample_surface(obj: Mesh | np.ndarray, n: int, rng: np.random.Generator) -> FloatArray:
    """``n`` points uniform by area on a mesh, or a random subset of a point array (n, 3)."""
    if isinstance(obj, Mesh):
        tri = obj.vertices[obj.faces]
        cdf = np.cumsum(obj.face_areas)
        face = np.minimum(np.searchsorted(cdf, rng.random(n) * cdf[-1]), len(cdf) - 1)
        a, b = rng.random(n), rng.random(n)
        flip = a + b > 1
        a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
        t = tri[face]
        return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
    p = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise GraspError("no points to align", reason="empty")
    idx = rng.choice(len(p), size=n, replace=len(p) < n)
    return p[idx]


def _centroid(obj: Mesh | np.ndarray) -> FloatArray:
    if isinstance(obj, Mesh):
        return np.asarray(obj.area_centroid, dtype=np.float64)
    return np.asarray(obj, dtype=np.float64).reshape(-1, 3).mean(axis=0)


def normalised_samples(obj: Mesh | np.ndarray, n: int, rng: np.random.Generator, *,
                       center: np.ndarray | None = None, scale: float | None = None
                       ) -> tuple[FloatArray, FloatArray, float]:
    """Samples centred on the centroid and divided by their RMS radius.

    Returns ``(points (n, 3), centroid (3,), scale)``; ``center`` and ``scale`` override.
    """
    c = _centroid(obj) if center is None else np.asarray(center, dtype=np.float64)
    p = sample_surface(obj, n, rng) - c
    s = float(np.sqrt((p**2).sum(axis=1).mean())) if scale is None else float(scale)
    if not np.isfinite(s) or s <= 0:
        raise GraspError("the object has no extent to align", reason="degenerate")
    return p / s, c, s


# -- candidates -----------------------------------------------------------------------------------
def _principal_axes(p: np.ndarray) -> FloatArray:
    _, vecs = np.linalg.eigh(p.T @ p / len(p))
    return vecs


def signed_permutations() -> FloatArray:
    """The 48 signed permutation matrices (24 proper, 24 improper), shape (48, 3, 3)."""
    out = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for signs in np.ndindex(2, 2, 2):
            m = np.zeros((3, 3))
            m[range(3), perm] = [1 - 2 * s for s in signs]
            out.append(m)
    return np.array(out)


def pca_candidates(p: np.ndarray, q: np.ndarray) -> FloatArray:
    """(24, 3, 3) proper rotations mapping the principal axes of ``p`` onto those of ``q``."""
    ep, eq = _principal_axes(p), _principal_axes(q)
    r = np.einsum("ij,kjl,ml->kim", eq, signed_permutations(), ep)
    return r[np.linalg.det(r) > 0]


def grid_rotations(seed: int = 0) -> FloatArray:
    """(120, 3, 3) a coarse cover of SO(3): the icosahedral group and a seeded turn of it."""
    ico = Rotation.create_group("I")
    offset = Rotation.random(random_state=np.random.default_rng([seed, 120]))
    both = Rotation.concatenate([ico, ico * offset])
    return np.asarray(both.as_matrix(), dtype=np.float64)


def geodesic_deg(a: np.ndarray, b: np.ndarray) -> FloatArray:
    """Angle (degrees) of ``a_k^T b_k`` for stacks (k, 3, 3), broadcasting."""
    tr = np.einsum("...ji,...ji->...", a, b)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0)))


# -- scoring and refinement -----------------------------------------------------------------------
def _rotate(r: np.ndarray, p: np.ndarray) -> FloatArray:
    """(k, n, 3): every point of ``p (n, 3)`` turned by every rotation of ``r (k, 3, 3)``."""
    return np.einsum("kij,nj->kni", r, p)


def _nn(tree: cKDTree, x: np.ndarray) -> tuple[FloatArray, np.ndarray]:
    k, n, _ = x.shape
    d, i = tree.query(x.reshape(-1, 3), workers=1)
    return d.reshape(k, n), i.reshape(k, n)


def chamfer_scores(r: np.ndarray, p: np.ndarray, q: np.ndarray, tp: cKDTree, tq: cKDTree,
                   *, partial: bool = False, t: np.ndarray | None = None) -> FloatArray:
    """(k,) mean nearest-neighbour distance of ``R p + t`` to ``q`` (and of ``q`` back).

    ``tp``, ``tq`` are k-d trees of ``p`` and ``q``; with ``partial`` only ``p -> q`` counts.
    """
    tt = np.zeros((len(r), 3)) if t is None else t
    fwd, _ = _nn(tq, _rotate(r, p) + tt[:, None, :])
    if partial:
        return fwd.mean(axis=1)
    back, _ = _nn(tp, np.einsum("kji,knj->kni", r, q[None, :, :] - tt[:, None, :]))
    return 0.5 * (fwd.mean(axis=1) + back.mean(axis=1))


def _kabsch(h: np.ndarray) -> FloatArray:
    """(k, 3, 3) rotations maximising trace(R H) for cross-covariances ``h = sum p q^T``."""
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("kij,kjl->kil", u, vt)))
    s = np.broadcast_to(np.eye(3), h.shape).copy()
    s[:, 2, 2] = d
    return np.einsum("kji,kjl,kml->kim", vt, s, u)


def icp_rotations(r: np.ndarray, p: np.ndarray, q: np.ndarray, tp: cKDTree, tq: cKDTree,
                  iterations: int, *, partial: bool = False, t: np.ndarray | None = None
                  ) -> tuple[FloatArray, FloatArray]:
    """Refine rotations ``r (k, 3, 3)`` by symmetric ICP (rotation only about the origin), or
    one-sided ICP with translation when ``partial`` (starting from translations ``t``).
    Returns ``(rotations, translations)``."""
    r = np.array(r, dtype=np.float64)
    t = np.zeros((len(r), 3)) if t is None else np.array(t, dtype=np.float64)
    for _ in range(iterations):
        _, i_fwd = _nn(tq, _rotate(r, p) + t[:, None, :])
        qa = q[i_fwd]                                   # (k, n, 3) partner of each p
        if partial:
            pc = p.mean(axis=0)
            qc = qa.mean(axis=1)
            h = np.einsum("nj,kni->kji", p - pc, qa - qc[:, None, :])
            r = _kabsch(h)
            t = qc - np.einsum("kij,j->ki", r, pc)
            continue
        _, i_back = _nn(tp, np.einsum("kji,nj->kni", r, q))
        pb = p[i_back]                                  # (k, m, 3) partner of each q
        h = np.einsum("nj,kni->kji", p, qa) + np.einsum("knj,ni->kji", pb, q)
        r = _kabsch(h)
    return r, t


def refine_rotations(r: np.ndarray, params: AlignParams,
                     small: tuple[np.ndarray, np.ndarray, cKDTree, cKDTree],
                     big: tuple[np.ndarray, np.ndarray, cKDTree, cKDTree]
                     ) -> tuple[FloatArray, FloatArray]:
    """:func:`icp_rotations` coarse to fine: ``params.icp_coarse_iterations`` on the scoring
    samples ``small = (p, q, tree of p, tree of q)``, then ``params.icp_iterations`` on ``big``."""
    t = None
    if params.icp_coarse_iterations:
        r, t = icp_rotations(r, *small, params.icp_coarse_iterations, partial=params.partial)
    return icp_rotations(r, *big, params.icp_iterations, partial=params.partial, t=t)


def surface_p98(r: np.ndarray, p: np.ndarray, tp: cKDTree, b: np.ndarray, tb: cKDTree,
                t: np.ndarray | None = None) -> FloatArray:
    """(k,) 98th percentile of the symmetric nearest-neighbour distances between ``R_k p + t_k``
    and ``b``: how closely the surface turned by each rotation lies on ``b``.

    ``tp`` and ``tb`` are k-d trees of ``p`` and ``b``; one stacked query per direction.
    """
    tt = np.zeros((len(r), 3)) if t is None else t
    fwd, _ = _nn(tb, _rotate(r, p) + tt[:, None, :])
    back, _ = _nn(tp, np.einsum("kji,knj->kni", r, b[None, :, :] - tt[:, None, :]))
    return np.percentile(np.concatenate([fwd, back], axis=1), 98, axis=1)


def _pick_diverse(r: np.ndarray, order: np.ndarray, n: int, separation: float) -> list[int]:
    chosen: list[int] = []
    for i in order:
        if not chosen or (geodesic_deg(r[chosen], r[i][None]) >= separation).all():
            chosen.append(int(i))
        if len(chosen) == n:
            break
    return chosen


# -- the entry point ------------------------------------------------------------------------------
def align(new: Mesh | np.ndarray, reference: Mesh | np.ndarray,
          params: AlignParams | None = None) -> Alignment:
    """Estimate the rotation bringing ``new`` into the frame of ``reference``.

    Parameters
    ----------
    new : Mesh or (n, 3) float
        The object in an unknown pose: a mesh, or points (a cloud, possibly partial).
    reference : Mesh or (m, 3) float
        The object whose frame is wanted (the demo, upright).
    params : AlignParams, optional

    Returns
    -------
    Alignment
        Deterministic for the same inputs and ``params.seed``.
    """
    params = params or AlignParams()
    params.validate()
    t0 = time.perf_counter()
    rng = np.random.default_rng([params.seed, 18])
    partial = params.partial
    q_big, c_ref, s_ref = normalised_samples(reference, params.n_refine_samples, rng)
    q_small = q_big[: params.n_score]
    if partial:
        p_big, c_new, s_new = normalised_samples(new, params.n_refine_samples, rng, scale=s_ref)
        p_two, _, _ = normalised_samples(new, params.n_refine_samples, rng, center=c_new,
                                         scale=s_ref)
    else:
        p_big, c_new, s_new = normalised_samples(new, params.n_refine_samples, rng)
        p_two, _, _ = normalised_samples(new, params.n_refine_samples, rng, center=c_new,
                                         scale=s_new)
    p_small = p_big[: params.n_score]

    cands = [np.eye(3)[None], pca_candidates(p_big, q_big)]  # index 0: the pose as given
    if params.grid:
        cands.append(grid_rotations(params.seed))
    r_all = np.concatenate(cands)
    tp_s, tq_s = cKDTree(p_small), cKDTree(q_small)
    coarse = chamfer_scores(r_all, p_small, q_small, tp_s, tq_s, partial=partial)
    pick = _pick_diverse(r_all, np.argsort(coarse, kind="stable"), params.n_refine,
                         params.separation_deg)
    keep_given = params.prefer_given and not partial
    if keep_given and 0 not in pick:
        pick = [0, *pick]  # always refine the pose as given

    tp, tq = cKDTree(p_big), cKDTree(q_big)
    small, big = (p_small, q_small, tp_s, tq_s), (p_big, q_big, tp, tq)
    r_ref, t_ref = refine_rotations(r_all[pick], params, small, big)
    fine = chamfer_scores(r_ref, p_big, q_big, tp, tq, partial=partial, t=t_ref)
    best = int(np.argmin(fine))
    r_best = r_ref[best]

    # alternatives: when every refined rotation is equivalent to the best (all yaws of a can),
    # refine the best-scoring coarse candidates that put the surface elsewhere (upside down)
    p2_small = p_two[: params.n_score]
    small_floor = float(surface_p98(np.eye(3)[None], p_small, tp_s, p2_small,
                                    cKDTree(p2_small))[0])
    b_small = p2_small @ r_best.T
    elsewhere = surface_p98(r_all, p_small, tp_s, b_small, cKDTree(b_small))
    far = elsewhere > 2 * params.equivalence * small_floor
    far[pick] = False
    alts = [int(i) for i in np.argsort(coarse, kind="stable") if far[i]][: params.n_alternatives]
    if alts:
        r_alt, t_alt = refine_rotations(r_all[alts], params, small, big)
        r_ref, t_ref = np.concatenate([r_ref, r_alt]), np.concatenate([t_ref, t_alt])
        fine = np.concatenate([fine, chamfer_scores(r_alt, p_big, q_big, tp, tq,
                                                    partial=partial, t=t_alt)])
        best = int(np.argmin(fine))
        r_best = r_ref[best]

    if keep_given:
        # the pose as given, refined, when it scores within given_tolerance of the best: two
        # near-equal fits (a goblet either way up) are no reason to turn an upright object
        i0 = pick.index(0)
        if fine[i0] <= (1 + params.given_tolerance) * fine[best]:
            best = i0
            r_best = r_ref[best]

    # equivalence: the object turned by r_i against the object turned by r_best
    tp2 = cKDTree(p_two)
    floor_p98 = float(surface_p98(np.eye(3)[None], p_big, tp, p_two, tp2)[0])
    best_two = p_two @ r_best.T + t_ref[best]
    equiv = surface_p98(r_ref, p_big, tp, best_two, cKDTree(best_two), t_ref) \
        <= params.equivalence * floor_p98
    equiv[best] = True
    if keep_given:
        # the pose as given itself, when it is equivalent to the best (a can keeps its yaw)
        given = surface_p98(np.eye(3)[None], p_big, tp, best_two, cKDTree(best_two))[0]
        if given <= params.equivalence * floor_p98:
            r_ref = np.concatenate([np.eye(3)[None], r_ref])
            t_ref = np.concatenate([np.zeros((1, 3)), t_ref])
            fine = np.concatenate([chamfer_scores(np.eye(3)[None], p_big, q_big, tp, tq), fine])
            equiv = np.concatenate([[True], equiv])
            best = 0
            r_best = r_ref[0]
    alternative = ~equiv & (geodesic_deg(r_ref, r_best[None]) > params.separation_deg)
    others = fine[alternative]
    runner_up = float(others.min()) if len(others) else float("inf")
    score = float(fine[best])
    confidence = 0.0 if not np.isfinite(score) else (
        1.0 if not np.isfinite(runner_up) else float(np.clip(1 - score / runner_up, 0, 1)))
    # the same, among alternatives that stand the object another way up
    up_apart = r_ref[:, 2, :] @ r_best[2] < np.cos(np.radians(UP_SEPARATION_DEG))
    up_others = fine[alternative & up_apart]
    up_runner_up = float(up_others.min()) if len(up_others) else float("inf")
    up_confidence = confidence if not np.isfinite(score) else (
        1.0 if not np.isfinite(up_runner_up) else float(np.clip(1 - score / up_runner_up, 0, 1)))
    order = [best] + [int(i) for i in np.flatnonzero(equiv) if i != best]
    eq_r = r_ref[order]
    symmetric = bool((geodesic_deg(eq_r, r_best[None]) > params.symmetry_deg).any())
    floor = float(chamfer_scores(np.eye(3)[None], p_big, p_two, tp, tp2,
                                 partial=partial)[0])

    transform = np.eye(4)
    transform[:3, :3] = r_best
    transform[:3, 3] = c_new - r_best @ c_new
    to_ref = np.eye(4)
    to_ref[:3, :3] = r_best
    to_ref[:3, 3] = c_ref - r_best @ c_new + t_ref[best] * s_ref
    return Alignment(
        rotation=readonly(np.array(r_best)),
        transform=readonly(transform),
        to_reference=readonly(to_ref),
        score=score,
        floor=floor,
        runner_up=runner_up,
        confidence=confidence,
        symmetric=symmetric,
        equivalent=readonly(np.array(eq_r)),
        candidates=len(r_all),
        seconds=time.perf_counter() - t0,
        angle_deg=float(geodesic_deg(r_best, np.eye(3))),
        up_runner_up=up_runner_up,
        up_confidence=up_confidence,
    )


THOROUGH = {"icp_iterations": 20, "icp_coarse_iterations": 0, "consult_on": "rotation"}
"""The :class:`AlignParams` fields of the previous, slower ``upright="auto"`` (every ICP
iteration on all refinement samples; other references consulted when the whole rotation is
ambiguous): ``AlignParams(**THOROUGH)``, for side-by-side benches."""


def aligned_mesh(mesh: Mesh, alignment: Alignment) -> Mesh:
    """``mesh`` turned by ``alignment.transform`` (about its own centroid)."""
    return mesh.transformed(np.asarray(alignment.transform))
