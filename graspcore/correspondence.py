"""Point-to-point correspondence by a pairwise Markov network and loopy BP (thesis section 6.2.2).

One variable per demo sample; its labels are the new-mesh samples. Potentials (thesis eqs.
6.3, 6.4, 6.7) are *unnormalised* Gaussians ``exp(-(x - mu)^2 / (2 sigma^2))`` with ``sigma`` a
standard deviation (the thesis writes a normal PDF; its constant factor changes nothing after the
messages are normalised):

* single  psi_s(c_k = i) = exp(-C(k, i)^2 / (2 sigma_s^2)), C = chi^2 shape-context cost in [0, 1];
* pairwise psi_g(c_k = i, c_l = j) = exp(-(g_Y(i, j) - g_X(k, l))^2 / (2 sigma_g^2)), geodesics
  divided by each mesh's mean geodesic distance between samples;
* pairwise psi_c(c_k = i, c_l = j) = exp(-(x_Y(i, j) - x_X(k, l))^2 / (2 sigma_c^2)), cross-product
  relations in [-1, 1].

The pairwise potentials act on every pair of demo variables (a complete graph). Each variable's
labels are pruned to its ``top_k`` best by single potential (``top_k=None`` keeps them all).
Inference is sum-product loopy BP with a synchronous ("flooding") schedule and normalised messages,
with optional damping of the log-messages; it stops when no belief changes by more than
``tolerance`` or after ``max_iterations``. The assignment is the argmax of each belief.

The shape context sees the whole object from a +z pole, so it changes where the object is bent,
and the sharp single potential (sigma_s = 0.03) then outweighs the geodesic potential. So the BP
result is *re-labelled by geodesic consistency* (:func:`landmark_relabel`): the other demo samples
serve as landmarks at their assigned images, and each demo sample takes the new sample (any of
them, not only its pruned labels) whose geodesic distances to those images best match its own
distances to the landmarks (robust Geman-McClure loss, plus a weak cross-product term against
left/right flips), iterated with landmarks down-weighted by their residual. Geodesic distances
change little under near-isometric deformations such as bends. When this moves any sample, BP
runs a second time with the single potential ``0.3 log psi_s - 30 * landmark cost`` (labels pruned
again by it) and a widened cross-product potential (sigma_c = 2; the global left/right fractions
also change under a bend), which keeps BP's pairwise regularisation while letting the landmark
geometry choose the candidates.

With ``new_mesh``, each assignment is *refined* to the full-resolution mesh: a weighted
least-squares affine map from the demo samples near a sample (by demo geodesic distance, weighted
by confidence) to their assigned points is evaluated at the sample and snapped to the nearest
new-mesh vertex among those within 1.5 new-sample spacings, along the mesh, of the assigned one;
further rounds (``refine_rounds``, 5 by default) repeat the fits from the refined points, with
the same candidates, so the smoothing spreads over a wider neighbourhood while no point leaves the
1.5 spacings around its BP image. This averages out the spacing of the new samples (and part of
the BP's local scatter) where the correspondence is locally smooth.

With ``spectral`` (off by default) and both meshes given (``demo_mesh`` and ``new_mesh``), the
refined map then seeds a *spectral refinement* (:mod:`graspcore.spectral`): ZoomOut (Melzi et al.
2019) on Laplace-Beltrami eigenbases of coarse copies of the two meshes (robust-laplacian's
intrinsic cotangent Laplacian, scipy ``eigsh``), growing the basis from 8 to 30 eigenfunctions
while alternating functional and pointwise maps, and its images are snapped to the full mesh by
the same affine refinement. Started from the MRF's map it keeps the MRF's yaw and left/right
choice (no mirror flips on the bench) and straightens the map where the shapes differ smoothly.

Departures from the thesis, each a :class:`CorrespondenceParams` field
(``graspcore.pipeline.method_params`` turns them all off for ``method="thesis"``):
``top_k=32`` label pruning (thesis: all labels); one potential per unordered pair
(``ordered_pairs=False``; the thesis's worked example multiplies both ordered pairs, psi^2, an
effective sigma_g, sigma_c smaller by sqrt 2); the re-labelling and second BP pass
(``relabel_iterations``; ``relabel_guard`` keeps them only when they do not lower the first
model's log-probability, :func:`mrf_log_score`); ``landmark_scale`` (a per-sample scale in the
re-labelling's cost); the refinement (``refine``). Measured effects (``python -m
bench.correspondence --quick --ablation``, (60, 170) samples, change of the mean error in
sqrt(area) on (a) re-meshed / (b) deformed / (c) family / (d) non-isometric pairs, each added to
the thesis in turn; ``bench/results/correspondence.md``): unordered pairs +0.001 / 0.000 /
-0.002 / 0.000; the re-labelling -0.001 / -0.013 / +0.006 / +0.001 (for the bends: (b) share
<= 0.10 0.84 -> 0.93); the second pass -0.001 / +0.001 / -0.003 / -0.002; the refinement
-0.022 / -0.026 / -0.020 / -0.022; ``relabel_guard`` -0.002 / +0.013 / -0.003 / -0.003 (off by
default: it loses the bends); ``landmark_scale=1.25`` -0.001 / +0.005 / -0.001 / -0.001 (off by
default for the same reason; both keep a 1.3x stretched bottle's cap, which the default moves to
the neck). Beyond the thesis, the spectral refinement (``spectral``, added to the refinement;
2026-12-24 run, mean / share <= 0.05): (a) 0.014 -> 0.009 / 1.00 -> 1.00, (b) 0.027 -> 0.021 /
0.89 -> 0.95, (c) 0.025 -> 0.023 / 0.90 -> 0.92, (d) 0.021 -> 0.017 / 0.92 -> 0.97, but (c)'s
share <= 0.10 1.00 -> 0.99 (one family pair, a chess piece, 0.016 -> 0.042), about 0.5 s more a
pair (load ~8), and in the pipeline it moves a cup's rim contact 5 mm and failed a partial
point-cloud mug (the pipeline skips it for point clouds); so it is an option, off by default (it
also keeps the stretched bottle's cap).
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse.csgraph as csgraph

from graspcore.constants import WORK
from graspcore.errors import GraspError, invalid_parameter
from graspcore.features import MeshFeatures, chi2_cost, connected_graph
from graspcore.mesh import Mesh
from graspcore.params import Params
from graspcore.spectral import SpectralBasis, spectral_basis, spectral_refine
from graspcore.typed import FloatArray, IntArray, readonly


@dataclass(frozen=True)
class CorrespondenceParams(Params):
    """Parameters of the Markov network and of loopy BP.

    Valid by construction (:mod:`graspcore.params`).

    Attributes
    ----------
    sigma_s, sigma_g, sigma_c : float
        Standard deviations of the single, geodesic and cross-product potentials (thesis 6.2.3).
    max_iterations : int
        BP stops after this many synchronous iterations (thesis: 30).
    tolerance : float
        Converged when no belief entry changes by more than this in one iteration.
    damping : float
        In [0, 1): new log-message = (1 - damping) * update + damping * old.
    top_k : int or None
        Labels kept per variable (best single potentials); None keeps all new samples.
    refine_neighbors : int
        Demo samples used by the refinement's local affine fit (the sample itself included).
    refine_rounds : int
        Rounds of the refinement, each starting from the previous one's vertices.
    relabel_iterations : int
        Rounds of geodesic-landmark re-labelling after the first BP (0: neither it nor the
        second pass); see :func:`landmark_relabel`.
    landmark_tau : float
        Scale of the robust (Geman-McClure) loss on geodesic residuals, in units of the mean
        geodesic distance between samples (like sigma_g).
    landmark_cross : float
        Weight of the squared cross-product residuals in the landmark cost (keeps the re-labelling
        from flipping a mirror-symmetric object, e.g. a mug, left to right).
    landmark_weight, second_single_weight, second_sigma_c : float
        When the re-labelling moved any sample, BP runs a second time with the single
        log-potential ``second_single_weight * log psi_s - landmark_weight * landmark cost`` (the
        labels pruned again by it) and the cross-product potential widened to ``second_sigma_c``
        (its global left/right fractions change under a bend; the landmark cost keeps a weak
        cross-product term).
    ordered_pairs : bool
        False (the default): one pairwise potential ``psi_g psi_c`` per unordered pair of demo
        samples. True: the thesis's product over *ordered* pairs ``prod_{k,l}`` as in its worked
        example (eqs. 6.8-6.9, 12 factors for 4 vertices): both potentials are symmetric under
        swapping the pair (geodesics are symmetric, cross relations antisymmetric), so every
        unordered pair's potential is squared, ``psi^2`` -- the same as sigma_g and sigma_c
        divided by sqrt(2) (0.3 -> 0.212, 0.4 -> 0.283).
    refine : bool
        Refine each assignment onto the full-resolution ``new_mesh`` (:func:`refine`) when one
        is given to :func:`correspond`; False keeps the BP's new samples (the thesis).
    relabel_guard : bool
        Keep the re-labelled second pass only when it does not lower the first model's
        log-probability (:func:`mrf_log_score`: the first pass's potentials on the full label
        set); else keep the first pass. The re-labelling assumes a near-isometry; a stretch
        along one axis misleads it (a 1.3x taller bottle: the cap's samples move to the neck).
    landmark_scale : float
        S >= 1. With S > 1 the landmark cost of every label for sample k compares the new
        geodesics with k's demo distances multiplied by their weighted least-squares scale at
        k's current image, clipped to [1/S, S] (:func:`landmark_costs`), instead of comparing
        them as they are (a scale fitted per label instead lets wrong labels fit and lost on the
        bends of the bench, refined mean 0.027 -> 0.031): a stretch
        along one axis lengthens the distances from an extremity such as a bottle's cap more
        than the mean geodesic used to normalise them, which pulled the re-labelled cap samples
        inwards (to the neck); 1 (no scale) is the plain re-labelling.
    second_pass : bool
        Run the second BP pass after a re-labelling that moved a sample (True, the default);
        False keeps the re-labelled samples as they are (an ablation row of the bench).
    spectral : bool
        Spectral refinement (:mod:`graspcore.spectral`): when :func:`correspond` is given both
        meshes, ZoomOut (Melzi et al. 2019) on Laplace-Beltrami eigenbases of coarse copies of
        them, started from the map so far (the MRF's, refined), then the affine refinement again
        from its images (with ``refine``). Off by default: it lowers the bench's mean error on
        all four pair kinds (module docstring) but two pipeline cases regress with it (a partial
        point-cloud reconstruction, which the pipeline now never gives it, and a cup's rim
        contact; ``bench/results/correspondence.md``).
    spectral_nodes : int
        Nodes of each coarse copy (at most ``WORK.spectral_nodes``): bounds the eigensolve.
    spectral_k : int
        Eigenpairs ZoomOut ends with (at most ``WORK.spectral_eigenpairs`` and a quarter of
        ``spectral_nodes``).
    spectral_k_start, spectral_step : int
        ZoomOut's first basis size (fitted to the initial point pairs) and its increment.
    """

    sigma_s: float = 0.03
    sigma_g: float = 0.3
    sigma_c: float = 0.4
    max_iterations: int = 30
    tolerance: float = 1e-3
    damping: float = 0.0
    top_k: int | None = 32
    refine_neighbors: int = 30
    refine_rounds: int = 5
    relabel_iterations: int = 5
    landmark_tau: float = 0.15
    landmark_cross: float = 0.1
    landmark_weight: float = 30.0
    second_single_weight: float = 0.3
    second_sigma_c: float = 2.0
    ordered_pairs: bool = False
    refine: bool = True
    relabel_guard: bool = False
    landmark_scale: float = 1.0
    second_pass: bool = True
    spectral: bool = False
    spectral_nodes: int = 2000
    spectral_k: int = 30
    spectral_k_start: int = 8
    spectral_step: int = 4

    def validate(self) -> None:
        """Raise :func:`~graspcore.errors.invalid_parameter` for the first bad field."""
        for name in ("sigma_s", "sigma_g", "sigma_c", "tolerance", "landmark_tau",
                     "second_sigma_c"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise invalid_parameter(name, "a positive number", v)
        for name, least in (("max_iterations", 1), ("refine_neighbors", 4), ("refine_rounds", 1),
                            ("relabel_iterations", 0)):
            if int(getattr(self, name)) < least:
                raise invalid_parameter(name, f">= {least}", getattr(self, name))
        if not 0.0 <= self.damping < 1.0:
            raise invalid_parameter("damping", "in [0, 1)", self.damping)
        if not (np.isfinite(self.landmark_scale) and 1.0 <= self.landmark_scale <= 4.0):
            raise invalid_parameter("landmark_scale", "in [1, 4]", self.landmark_scale)
        if self.top_k is not None and int(self.top_k) < 1:
            raise invalid_parameter("top_k", ">= 1 or None", self.top_k)
        if not 100 <= int(self.spectral_nodes) <= WORK.spectral_nodes:
            raise invalid_parameter("spectral_nodes", f"in [100, {WORK.spectral_nodes}]",
                                    self.spectral_nodes)
        if not 1 <= int(self.spectral_k_start) <= int(self.spectral_k):
            raise invalid_parameter("spectral_k_start", f"in [1, spectral_k = {self.spectral_k}]",
                                    self.spectral_k_start)
        k_cap = min(WORK.spectral_eigenpairs, int(self.spectral_nodes) // 4)
        if not int(self.spectral_k) <= k_cap:
            raise invalid_parameter("spectral_k", f"in [spectral_k_start, {k_cap}]",
                                    self.spectral_k)
        if int(self.spectral_step) < 1:
            raise invalid_parameter("spectral_step", ">= 1", self.spectral_step)
        for name in ("landmark_cross", "landmark_weight", "second_single_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise invalid_parameter(name, "a number >= 0", v)


@dataclass(frozen=True, eq=False)
class Correspondence:
    """Result of :func:`correspond` (arrays read-only).

    Attributes
    ----------
    demo_vertices : (s,) int64
        Demo-mesh vertex of each variable (``demo.sample_vertices``).
    new_vertices : (s,) int64
        Assigned new-mesh vertex (after refinement when a ``new_mesh`` was given).
    confidence : (s,) float64
        Max belief of each variable, in (0, 1].
    iterations : int
        BP iterations run (both passes; ``max_iterations`` bounds each).
    converged : bool
        Whether the beliefs of the last BP pass converged before ``max_iterations``.
    seconds : dict[str, float]
        Time per step (``single``, ``pairwise``, ``bp``, ``relabel``, ``bp2`` when the second
        pass ran, ``refine``, ``total``).
    new_samples : (s,) int64
        Index into ``new.sample_vertices`` of each variable's argmax label (before refinement).
    labels : (s, k) int64
        The candidate labels (indices into the new samples) of each variable in the last BP pass.
    beliefs : (s, k) float64
        Final beliefs over ``labels``; each row sums to 1.
    new_points : (s, 3) float64
        Position of each assigned new-mesh vertex (or new sample when not refined).
    """

    demo_vertices: IntArray
    new_vertices: IntArray
    confidence: FloatArray
    iterations: int
    converged: bool
    seconds: dict[str, float]
    new_samples: IntArray
    labels: IntArray
    beliefs: FloatArray
    new_points: FloatArray


def single_log_potentials(demo: MeshFeatures, new: MeshFeatures, sigma_s: float) -> FloatArray:
    """(s, L) log psi_s = -chi2^2 / (2 sigma_s^2) between demo and new samples (eq. 6.3)."""
    cost = chi2_cost(demo.shape_contexts, new.shape_contexts)
    return -(cost**2) / (2.0 * sigma_s**2)


def pairwise_potentials(
    demo: MeshFeatures,
    new: MeshFeatures,
    labels: np.ndarray,
    sigma_g: float,
    sigma_c: float,
    *,
    ordered_pairs: bool = False,
) -> np.ndarray:
    """(s, s, k, k) float32 psi[i, j, a, b] = psi_g psi_c at c_i = labels[i, a], c_j = labels[j, b].

    The diagonal blocks (i == j) are zero (unused). With ``ordered_pairs`` the potential of each
    pair is squared (the thesis's product over ordered pairs, see :class:`CorrespondenceParams`).
    """
    s, k = labels.shape
    g_new = np.asarray(new.geodesic, dtype=np.float32)
    x_new = np.asarray(new.cross, dtype=np.float32)
    g_demo = np.asarray(demo.geodesic, dtype=np.float32)
    x_demo = np.asarray(demo.cross, dtype=np.float32)
    power = 2.0 if ordered_pairs else 1.0  # psi(k, l) psi(l, k) = psi^2
    cg = np.float32(-0.5 * power / sigma_g**2)
    cc = np.float32(-0.5 * power / sigma_c**2)
    psi = np.empty((s, s, k, k), dtype=np.float32)
    for i in range(s):  # one (s, k, k) slab at a time keeps the gathers in cache
        gi = g_new[labels[i]][:, labels].transpose(1, 0, 2)  # [j, a, b] = g_Y(l_ia, l_jb)
        xi = x_new[labels[i]][:, labels].transpose(1, 0, 2)
        gi -= g_demo[i][:, None, None]
        xi -= x_demo[i][:, None, None]
        gi *= gi
        xi *= xi
        gi *= cg
        xi *= cc
        gi += xi
        np.exp(gi, out=psi[i])
        psi[i, i] = 0.0
    return psi


def loopy_bp(
    log_single: np.ndarray,
    psi: np.ndarray,
    *,
    max_iterations: int = 30,
    tolerance: float = 1e-3,
    damping: float = 0.0,
) -> tuple[FloatArray, int, bool]:
    """Sum-product loopy BP on a complete pairwise network with normalised messages.

    Parameters
    ----------
    log_single : (s, k) float
        Log single potentials.
    psi : (s, s, k, k) float
        ``psi[i, j, a, b]`` = pairwise potential of x_i = a, x_j = b (diagonal blocks ignored).
    max_iterations, tolerance, damping
        See :class:`CorrespondenceParams`.

    Returns
    -------
    beliefs : (s, k) float64
        Normalised beliefs (rows sum to 1).
    iterations : int
    converged : bool
    """
    s, k = log_single.shape
    # log_m[i, j] = log message from j to i, over the labels of i; the diagonal stays 0
    log_m = np.zeros((s, s, k), dtype=np.float32)
    ls = np.asarray(log_single, dtype=np.float32)
    diag = np.arange(s)

    def normalised(lb: np.ndarray) -> np.ndarray:
        e = np.exp(lb - lb.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    log_b = ls + log_m.sum(axis=1)
    belief = normalised(log_b)
    converged = False
    it = 0
    psi2 = psi.reshape(s * s, k, k)
    for it in range(1, max_iterations + 1):  # noqa: B007
        cav = log_b[:, None, :] - log_m  # cav[j, i] = log b_j - log m_{i->j}, over labels of j
        cav -= cav.max(axis=2, keepdims=True)
        np.maximum(cav, np.float32(-80.0), out=cav)  # no float32 denormals (slow) after exp
        np.exp(cav, out=cav)
        e = np.ascontiguousarray(cav.transpose(1, 0, 2))  # e[i, j] = cavity of j towards i
        msg = (psi2 @ e.reshape(s * s, k, 1)).reshape(s, s, k)
        msg /= np.maximum(msg.sum(axis=2, keepdims=True), np.float32(1e-30))
        np.maximum(msg, np.float32(1e-30), out=msg)
        new_log_m = np.log(msg)
        new_log_m[diag, diag] = 0.0
        if damping:
            new_log_m *= np.float32(1.0 - damping)
            new_log_m += np.float32(damping) * log_m
        log_m = new_log_m
        log_b = ls + log_m.sum(axis=1)
        nb = normalised(log_b)
        change = float(np.abs(nb - belief).max())
        belief = nb
        if change < tolerance:
            converged = True
            break
    belief = normalised(log_b.astype(np.float64))
    return belief, it, converged


def landmark_costs(
    demo: MeshFeatures,
    new: MeshFeatures,
    assigned: np.ndarray,
    *,
    tau: float = 0.15,
    cross_weight: float = 0.1,
    weights: np.ndarray | None = None,
    max_scale: float = 1.0,
) -> FloatArray:
    """(s, L) cost of giving demo sample k the new sample j, with the samples as landmarks.

    Every other demo sample l is a landmark whose image is its current assignment
    ``assigned[l]``. The cost of label j for sample k is the weighted mean over l != k of
    ``rho(g_Y(j, a_l) - g_X(k, l)) + cross_weight * (x_Y(j, a_l) - x_X(k, l))^2`` with the robust
    Geman-McClure loss ``rho(r) = r^2 / (r^2 + tau^2)`` (in [0, 1)), geodesics in units of each
    mesh's mean geodesic distance and cross-product relations in [-1, 1]. A sample's distances to
    landmarks spread over the surface change little under a near-isometric deformation such as a
    bend, unlike its shape context; the robust loss limits the pull of wrongly placed landmarks.

    Parameters
    ----------
    demo, new : MeshFeatures
    assigned : (s,) int
        Current label (index into the new samples) of each demo sample.
    tau, cross_weight : float
        See :class:`CorrespondenceParams` (``landmark_tau``, ``landmark_cross``).
    weights : (s,) float, optional
        Landmark weights (default all 1).
    max_scale : float
        S >= 1; with S > 1 each sample's demo distances are first multiplied by their weighted
        least-squares scale against the distances at its current image, ``g_Y(a_k, a_l)``,
        clipped to [1/S, S] (``landmark_scale``).
    """
    a = np.asarray(assigned, dtype=np.int64)
    s = demo.n_samples
    w = np.ones(s) if weights is None else np.asarray(weights, dtype=np.float64)
    ww = np.tile(w, (s, 1))
    np.fill_diagonal(ww, 0.0)  # a sample is not its own landmark
    ww /= np.maximum(ww.sum(axis=1, keepdims=True), 1e-300)
    gy = np.asarray(new.geodesic, dtype=np.float32)[:, a]  # (L, s)
    gx = np.asarray(demo.geodesic, dtype=np.float32)  # (s, s)
    # float32 (s, L, s) slabs; [k, j, l] = residual of label j for sample k at landmark l
    if max_scale > 1.0:
        # each demo sample k its own least-squares scale of its demo distances, fitted at its
        # current image a_k (not per label: a free scale per label lets wrong labels fit), in
        # [1/S, S]
        wx = ww * gx  # (s, s)
        num = (wx * gy[a]).sum(axis=1)
        den = np.maximum((wx * gx).sum(axis=1), 1e-12)
        scale = np.clip(num / den, 1.0 / max_scale, max_scale).astype(np.float32)
        r = gy[None, :, :] - scale[:, None, None] * gx[:, None, :]
    else:
        r = gy[None, :, :] - gx[:, None, :]
    r *= r
    rho = r + np.float32(tau * tau)
    np.divide(r, rho, out=rho)
    if cross_weight:
        rc = np.asarray(new.cross, dtype=np.float32)[:, a][None, :, :] - np.asarray(
            demo.cross, dtype=np.float32
        )[:, None, :]
        rc *= rc
        rc *= np.float32(cross_weight)
        rho += rc
    return np.matmul(rho, ww.astype(np.float32)[:, :, None])[:, :, 0].astype(np.float64)


def landmark_relabel(
    demo: MeshFeatures,
    new: MeshFeatures,
    assigned: np.ndarray,
    *,
    iterations: int = 5,
    tau: float = 0.15,
    cross_weight: float = 0.1,
    max_scale: float = 1.0,
) -> tuple[IntArray, FloatArray]:
    """Re-label every demo sample by geodesic consistency with the others (iterated).

    Each round gives every demo sample the new sample (any of them, not only its pruned labels)
    of least :func:`landmark_costs` against the current assignment, then re-weights the
    landmarks: ``w = 1 / (1 + (res / median res)^2)`` with ``res`` each sample's cost at its new
    label, so samples that fit the others badly count less in the next round. Stops early when
    no label changes.

    Returns
    -------
    labels : (s,) int64
        New label (index into the new samples) of each demo sample.
    weights : (s,) float64
        The final landmark weights, in (0, 1].
    """
    a = np.array(assigned, dtype=np.int64)
    s = len(a)
    w = np.ones(s)
    rows = np.arange(s)
    for _ in range(int(iterations)):
        cost = landmark_costs(demo, new, a, tau=tau, cross_weight=cross_weight, weights=w,
                              max_scale=max_scale)
        a_new = np.argmin(cost, axis=1)
        res = cost[rows, a_new]
        w = 1.0 / (1.0 + (res / max(float(np.median(res)), 1e-12)) ** 2)
        done = bool(np.array_equal(a_new, a))
        a = a_new
        if done:
            break
    return a, w


def mrf_log_score(demo: MeshFeatures, new: MeshFeatures, assigned: np.ndarray,
                  params: CorrespondenceParams) -> float:
    """log P(C) + log Z of an assignment under the first-pass model (eqs. 6.3, 6.4, 6.7).

    ``assigned`` : (s,) int, new-sample index of each demo sample. Sums the single
    log-potentials and the pairwise log-potentials of every unordered pair (doubled with
    ``ordered_pairs``), with ``sigma_s``, ``sigma_g`` and ``sigma_c``.
    """
    a = np.asarray(assigned, dtype=np.int64)
    s = len(a)
    cost = chi2_cost(demo.shape_contexts, new.shape_contexts[a])[np.arange(s), np.arange(s)]
    single = -float((cost**2).sum()) / (2.0 * params.sigma_s**2)
    g = (np.asarray(new.geodesic)[a][:, a] - demo.geodesic) ** 2 / (2 * params.sigma_g**2)
    x = (np.asarray(new.cross)[a][:, a] - demo.cross) ** 2 / (2 * params.sigma_c**2)
    iu = np.triu_indices(s, 1)
    power = 2.0 if params.ordered_pairs else 1.0
    return single - power * float((g + x)[iu].sum())


def _prune(log_single_full: np.ndarray, top_k: int | None) -> IntArray:
    s, L = log_single_full.shape
    k = L if top_k is None else min(int(top_k), L)
    if k < L:
        labels = np.argpartition(-log_single_full, k - 1, axis=1)[:, :k]
    else:
        labels = np.tile(np.arange(L), (s, 1))
    return np.ascontiguousarray(labels, dtype=np.int64)


def correspond(
    demo: MeshFeatures,
    new: MeshFeatures,
    *,
    params: CorrespondenceParams = CorrespondenceParams(),
    new_mesh: Mesh | None = None,
    demo_mesh: Mesh | None = None,
    demo_spectral: SpectralBasis | None = None,
) -> Correspondence:
    """Correspondence from the demo samples to new-mesh vertices (thesis section 6.2).

    Parameters
    ----------
    demo, new : MeshFeatures
        Features of the demo mesh (variables) and the new mesh (labels), same feature version.
    params : CorrespondenceParams
        Potentials and BP settings.
    new_mesh : Mesh, optional
        The full-resolution new mesh: when given (and ``params.refine``), each assignment is
        refined onto its vertices.
    demo_mesh : Mesh, optional
        The demo mesh ``demo`` was computed on: with ``new_mesh`` and ``params.spectral``, the
        spectral refinement runs (:mod:`graspcore.spectral`); without it, it is skipped.
    demo_spectral : SpectralBasis, optional
        The demo's precomputed :func:`demo_spectral_basis` (computed when None).

    Returns
    -------
    Correspondence
    """
    if demo.version != new.version:
        raise GraspError(
            f"feature versions differ: demo {demo.version!r}, new {new.version!r}",
            reason="feature_version",
        )
    if demo.n_samples < 2 or new.n_samples < 2:
        raise GraspError("both meshes need at least 2 samples", reason="too_few_samples")
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    log_single_full, bp = _first_pass(demo, new, params, seconds)
    if params.relabel_iterations > 0:
        first = bp
        bp = _relabelled_pass(demo, new, params, log_single_full, bp, seconds)
        if params.relabel_guard and bp is not first and (
                mrf_log_score(demo, new, bp.new_samples, params)
                < mrf_log_score(demo, new, first.new_samples, params)):
            bp = first
            seconds["relabel_rejected"] = 1.0
    rows = np.arange(len(bp.labels))
    confidence = bp.belief[rows, np.argmax(bp.belief, axis=1)]

    new_vertices = np.array(new.sample_vertices[bp.new_samples], dtype=np.int64)
    new_points = np.array(new.points[bp.new_samples])
    if new_mesh is not None and params.refine:
        t = time.perf_counter()
        spacing = float(np.sqrt(new_mesh.area / new.n_samples))
        new_vertices, new_points = refine(
            demo, new_points, confidence, new_mesh, neighbors=int(params.refine_neighbors),
            search_radius=1.5 * spacing, rounds=int(params.refine_rounds),
        )
        seconds["refine"] = time.perf_counter() - t
    if new_mesh is not None and demo_mesh is not None and params.spectral:
        t = time.perf_counter()
        new_vertices, new_points = _spectral(demo, new, demo_mesh, new_mesh, new_vertices,
                                             new_points, confidence, params, demo_spectral,
                                             seconds)
        seconds["spectral"] = time.perf_counter() - t
    seconds["total"] = time.perf_counter() - t0
    return Correspondence(
        demo_vertices=readonly(np.array(demo.sample_vertices, dtype=np.int64)),
        new_vertices=readonly(new_vertices),
        confidence=readonly(np.asarray(confidence, dtype=np.float64)),
        iterations=int(bp.iterations),
        converged=bool(bp.converged),
        seconds=seconds,
        new_samples=readonly(np.asarray(bp.new_samples, dtype=np.int64)),
        labels=readonly(bp.labels),
        beliefs=readonly(bp.belief),
        new_points=readonly(new_points),
    )


_DEMO_BASES: OrderedDict[tuple, SpectralBasis] = OrderedDict()
_DEMO_BASES_KEPT = 8
"""Demo eigenbases kept per process (a service adapts to the same few demos again and again)."""


def demo_spectral_basis(demo: MeshFeatures, demo_mesh: Mesh,
                        params: CorrespondenceParams = CorrespondenceParams()) -> SpectralBasis:
    """The demo's eigenbasis for the spectral refinement.

    A pure function of the demo mesh, its samples and ``spectral_nodes`` / ``spectral_k``; the
    last few are kept per process, keyed by the mesh's content hash and those.
    """
    samples = np.asarray(demo.sample_vertices, dtype=np.int64)
    key = (demo_mesh.content_hash, hashlib.sha256(samples.tobytes()).hexdigest(),
           int(params.spectral_nodes), int(params.spectral_k))
    hit = _DEMO_BASES.get(key)
    if hit is not None:
        _DEMO_BASES.move_to_end(key)
        return hit
    basis = spectral_basis(demo_mesh, nodes=int(params.spectral_nodes), k=int(params.spectral_k),
                           include=samples, seed=0)
    _DEMO_BASES[key] = basis
    while len(_DEMO_BASES) > _DEMO_BASES_KEPT:
        _DEMO_BASES.popitem(last=False)
    return basis


def _spectral(demo: MeshFeatures, new: MeshFeatures, demo_mesh: Mesh, new_mesh: Mesh,
              vertices: np.ndarray, points: np.ndarray, confidence: np.ndarray,
              params: CorrespondenceParams, demo_basis: SpectralBasis | None,
              seconds: dict[str, float]) -> tuple[IntArray, FloatArray]:
    """ZoomOut from the map so far, then (with ``refine``) the affine snap from its images.

    A mesh too small for the eigenbasis keeps the map so far (``seconds["spectral_failed"]``).
    """
    try:
        if demo_basis is None:
            demo_basis = demo_spectral_basis(demo, demo_mesh, params)
        image = spectral_refine(
            demo_mesh, new_mesh, demo.sample_vertices, vertices, nodes=int(params.spectral_nodes),
            k_start=int(params.spectral_k_start), k_end=int(params.spectral_k),
            step=int(params.spectral_step), demo_basis=demo_basis, seconds=seconds)
    except GraspError as exc:
        if exc.reason != "spectral_failed":
            raise
        seconds["spectral_failed"] = 1.0
        return np.asarray(vertices, dtype=np.int64), np.asarray(points, dtype=np.float64)
    if not params.refine:
        return np.array(image, dtype=np.int64), np.array(new_mesh.vertices[image])
    spacing = float(np.sqrt(new_mesh.area / new.n_samples))
    return refine(demo, np.asarray(new_mesh.vertices[image]), confidence, new_mesh,
                  neighbors=int(params.refine_neighbors), search_radius=1.5 * spacing,
                  rounds=int(params.refine_rounds))


@dataclass(frozen=True, eq=False)
class _BP:
    """One BP pass: the labels it ran over, its beliefs, and the argmax label of each sample."""

    labels: IntArray
    belief: FloatArray
    new_samples: IntArray
    iterations: int
    converged: bool


def _run_bp(log_single: np.ndarray, labels: IntArray, psi: np.ndarray,
            params: CorrespondenceParams, iterations_before: int = 0) -> _BP:
    belief, iterations, converged = loopy_bp(
        log_single, psi, max_iterations=int(params.max_iterations),
        tolerance=params.tolerance, damping=params.damping,
    )
    rows = np.arange(len(labels))
    return _BP(labels, belief, labels[rows, np.argmax(belief, axis=1)],
               iterations_before + iterations, converged)


def _first_pass(demo: MeshFeatures, new: MeshFeatures, params: CorrespondenceParams,
                seconds: dict[str, float]) -> tuple[FloatArray, _BP]:
    """Single potentials (pruned labels), pairwise potentials and BP (thesis 6.2.2)."""
    t = time.perf_counter()
    log_single_full = single_log_potentials(demo, new, params.sigma_s)
    labels = _prune(log_single_full, params.top_k)
    log_single = np.take_along_axis(log_single_full, labels, axis=1)
    seconds["single"] = time.perf_counter() - t

    t = time.perf_counter()
    psi = pairwise_potentials(demo, new, labels, params.sigma_g, params.sigma_c,
                              ordered_pairs=params.ordered_pairs)
    seconds["pairwise"] = time.perf_counter() - t

    t = time.perf_counter()
    bp = _run_bp(log_single, labels, psi, params)
    seconds["bp"] = time.perf_counter() - t
    return log_single_full, bp


def _relabelled_pass(demo: MeshFeatures, new: MeshFeatures, params: CorrespondenceParams,
                     log_single_full: np.ndarray, first: _BP, seconds: dict[str, float]) -> _BP:
    """Geodesic-landmark re-labelling, and when it moved a sample the second BP pass.

    Returns ``first`` unchanged when the re-labelling agrees with it.
    """
    t = time.perf_counter()
    relabelled, _ = landmark_relabel(
        demo, new, first.new_samples, iterations=int(params.relabel_iterations),
        tau=params.landmark_tau, cross_weight=params.landmark_cross,
        max_scale=params.landmark_scale,
    )
    seconds["relabel"] = time.perf_counter() - t
    if np.array_equal(relabelled, first.new_samples):
        return first
    if not params.second_pass:  # the re-labelled samples as they are (first pass's beliefs)
        return _BP(first.labels, first.belief, relabelled, first.iterations, first.converged)
    t = time.perf_counter()
    cost = landmark_costs(
        demo, new, relabelled, tau=params.landmark_tau, cross_weight=params.landmark_cross,
        max_scale=params.landmark_scale,
    )
    log2 = params.second_single_weight * log_single_full - params.landmark_weight * cost
    labels = _prune(log2, params.top_k)
    psi = pairwise_potentials(demo, new, labels, params.sigma_g, params.second_sigma_c,
                              ordered_pairs=params.ordered_pairs)
    bp = _run_bp(np.take_along_axis(log2, labels, axis=1), labels, psi, params,
                 iterations_before=first.iterations)
    seconds["bp2"] = time.perf_counter() - t
    return bp


def refine(
    demo: MeshFeatures,
    assigned: np.ndarray,
    confidence: np.ndarray,
    new_mesh: Mesh,
    *,
    neighbors: int = 30,
    search_radius: float,
    rounds: int = 1,
) -> tuple[IntArray, FloatArray]:
    """Refine assigned points to new-mesh vertices by local affine least squares.

    For each demo sample i, take its ``neighbors`` nearest demo samples by demo geodesic distance
    (i included), fit the affine map x -> A x + b that sends their demo positions to their assigned
    points (weights: confidence times a Gaussian of the geodesic distance), evaluate it at sample i,
    and take the new-mesh vertex nearest to that point among those within ``search_radius`` (along
    the mesh edges) of the assigned vertex. With ``rounds`` > 1 the fits repeat from the refined
    points (averaging already smoothed neighbours), with the same candidates (no drift beyond
    ``search_radius`` of the assigned vertex).

    Parameters
    ----------
    demo : MeshFeatures
    assigned : (s, 3) float
        Assigned new-mesh points (the BP result).
    confidence : (s,) float
    new_mesh : Mesh
    neighbors : int
        Demo samples in each local fit.
    search_radius : float
        Metres; :func:`correspond` uses 1.5 times the new samples' spacing sqrt(area / L).
    rounds : int
        How many times to fit and snap.

    Returns
    -------
    vertices : (s,) int64
    points : (s, 3) float64
        The refined vertices and their positions.
    """
    x = np.asarray(demo.points, dtype=np.float64)
    y = np.asarray(assigned, dtype=np.float64)
    s = len(x)
    nb = min(neighbors, s)
    current = np.array(new_mesh.nearest_vertices(y), dtype=np.int64)
    if nb < 4:
        return current, np.array(new_mesh.vertices[current])
    g = demo.geodesic
    order = np.argsort(g, axis=1)[:, :nb]  # (s, nb), includes i itself first
    gd = np.take_along_axis(g, order, axis=1)
    h = np.maximum(gd[:, -1:], 1e-12)
    w = np.exp(-((gd / h) ** 2)) * np.maximum(confidence[order], 1e-3)
    xs = x[order] - x[:, None, :]  # local coordinates around sample i
    xa = np.concatenate([xs, np.ones((s, nb, 1))], axis=2)  # (s, nb, 4)
    sw = np.sqrt(w)[..., None]
    lhs = xa * sw
    # ridge keeps rank-deficient neighbourhoods (flat or collinear) solvable; at x_i the map's
    # value is the translation part
    reg = 1e-6 * np.eye(4)[None] * np.maximum((xs**2).sum(axis=(1, 2)), 1e-12)[:, None, None]
    reg[:, 3, 3] = 0.0
    ata = np.einsum("sni,snj->sij", lhs, lhs) + reg
    # stay on the sheet of the surface the BP put each sample on: only new-mesh vertices within
    # ``search_radius`` along the mesh of the assigned vertex are candidates, in every round (a
    # thin wall's other side is close in space but far on the surface)
    uniq, inv = np.unique(current, return_inverse=True)
    graph = connected_graph(new_mesh)
    within: list[IntArray] = []  # candidates of each assigned vertex; a few sources at a time,
    for lo in range(0, len(uniq), 8):  # not a dense (sources, vertices) matrix
        dist = csgraph.dijkstra(graph, directed=False, indices=uniq[lo : lo + 8],
                                limit=float(search_radius))
        within += [np.flatnonzero(np.isfinite(row)) for row in dist]
    del dist
    for _ in range(max(int(rounds), 1)):
        atb = np.einsum("sni,snj->sij", lhs, y[order] * sw)
        pred = np.linalg.solve(ata, atb)[:, 3, :]  # (s, 3)
        out = np.empty(s, dtype=np.int64)
        for i in range(s):
            cand = within[inv[i]]
            d = np.linalg.norm(new_mesh.vertices[cand] - pred[i], axis=1)
            out[i] = cand[int(np.argmin(d))]
        current = out
        y = np.array(new_mesh.vertices[current])
    return current, y
