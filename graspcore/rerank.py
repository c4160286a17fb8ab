"""Two-stage retrieval: the SH descriptor plus size, proportions, shape distributions and
silhouettes, combined by one documented rule.

The rule
--------
Every signal ``t`` gives a distance ``d_t(q, x)`` between a query ``q`` and a stored demo ``x``
(:data:`TERMS`; :func:`term_distances`). The combined score is a weighted sum of distances, each
divided by a fixed scale ``s_t`` (the median of ``d_t`` over pairs of distinct meshes of the data
the rule was fitted on, so a weight of 1 means "as much as a typical difference in this signal"):

    score(q, x) = d_sh(q, x) / s_sh + sum_t w_t d_t(q, x) / s_t

with the SH weight fixed at 1 (it is the first stage; the other weights are relative to it).
Smaller is more similar.

* **Stage 1** ranks the candidates it is given (all stored demos, or the shortlist a vector index
  returned for the SH vector) by the score without the rule's stage-2 terms
  (:attr:`CombinationRule.stage2`): SH and any weighted shape statistic -- a few hundred numbers
  per demo, one vectorised pass.
* **Stage 2** adds the stage-2 terms -- always the ``silhouette`` term (:mod:`graspcore.silhouette`,
  light-field distance), and in :data:`DEFAULT_RULE` also ``size`` -- for the
  :attr:`CombinationRule.shortlist` best of stage 1 and re-sorts those whose stage-1 score is
  within :attr:`CombinationRule.stage2_ratio` of the best (5 times in :data:`DEFAULT_RULE`); the
  rest keep their stage-1 order after them. The full score of a shortlisted candidate is the
  same sum wherever a term is placed; placing ``size`` in stage 2 only limits which candidates
  it can re-order.

The weights are chosen by leave-one-category-out cross-validation (:func:`fit_weights`,
:func:`leave_one_category_out`): for each category, the weights are the best on the queries of
the other categories only, and that category's queries are scored with them. :data:`DEFAULT_RULE`
holds the weights fitted on all of the development data (bench/retrieval.py prints how they were
chosen); an unseen query is scored with those. Where the size term goes was chosen the same way
(:func:`graspcore.crossval.choose_stage2`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from graspcore.descriptor import DIM, ShapeDescriptor, compute_descriptor
from graspcore.errors import GraspError
from graspcore.mesh import Mesh
from graspcore.shape_stats import BINS, STATS_DIM, compute_shape_stats
from graspcore.silhouette import MOMENTS, VIEWS, compute_silhouettes
from graspcore.silhouette import silhouette_distances as _silhouette_distances
from graspcore.typed import Float32Array, FloatArray, readonly

TERMS: tuple[str, ...] = ("sh", "size", "proportion", "shell", "d2", "a3", "d1", "silhouette")
"""The signals, in order. ``sh``: L2 between SH descriptors. ``size``: mean |log ratio| of the
principal extents (metres). ``proportion``: mean |difference| of the two log aspect ratios.
``shell``: |difference| of log(area / hull area). ``d2``, ``a3``, ``d1``: L1 between Osada's
histograms. ``silhouette``: light-field distance (stage 2)."""

STAGE2_TERMS: tuple[str, ...] = ("silhouette",)
"""Terms that are always computed only for the stage-1 shortlist (a rule may add others to its
:attr:`CombinationRule.stage2`)."""

RETRIEVAL_FEATURE_VERSION = "retr-1"
"""Bumped when the meaning of :class:`RetrievalFeatures` changes (see also the part versions)."""


@dataclass(frozen=True)
class RetrievalFeatures:
    """Everything the combined ranking needs about one mesh (computed once per stored demo).

    Attributes
    ----------
    sh : (512,) float32, read-only
        :attr:`graspcore.descriptor.ShapeDescriptor.vector`.
    stats : (STATS_DIM,) float32, read-only
        :attr:`graspcore.shape_stats.ShapeStats.vector`.
    silhouettes : (VIEWS, MOMENTS) float32, read-only
        :attr:`graspcore.silhouette.Silhouettes.moments`.
    timings : Mapping[str, float]
        Seconds spent on each part (``sh``, ``stats``, ``silhouettes``); 0 for a part given.
    """

    sh: Float32Array
    stats: Float32Array
    silhouettes: Float32Array
    timings: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, shape in (("sh", (DIM,)), ("stats", (STATS_DIM,)),
                            ("silhouettes", (VIEWS, MOMENTS))):
            a = np.array(getattr(self, name), dtype=np.float32).reshape(shape)
            if not np.all(np.isfinite(a)):
                raise GraspError(f"{name} must be finite", reason="invalid_features")
            object.__setattr__(self, name, readonly(a))
        object.__setattr__(self, "timings", MappingProxyType(dict(self.timings)))

    def __reduce__(self) -> tuple:  # picklable across a process pool despite the mapping proxy
        return (type(self), (self.sh, self.stats, self.silhouettes, dict(self.timings)))


def compute_features(mesh: Mesh, *, descriptor: ShapeDescriptor | np.ndarray | None = None
                     ) -> RetrievalFeatures:
    """The :class:`RetrievalFeatures` of ``mesh``.

    Parameters
    ----------
    mesh : Mesh
    descriptor : ShapeDescriptor or (512,) float, optional
        The mesh's SH descriptor when already computed (e.g. stored, or the query's).
    """
    t0 = time.perf_counter()
    sh = (compute_descriptor(mesh).vector if descriptor is None
          else np.asarray(getattr(descriptor, "vector", descriptor), dtype=np.float32))
    t1 = time.perf_counter()
    # silhouettes first: they count their work and may refuse (too_complex) before any is done
    sil = compute_silhouettes(mesh).moments
    t2 = time.perf_counter()
    stats = compute_shape_stats(mesh).vector
    t3 = time.perf_counter()
    return RetrievalFeatures(sh=sh, stats=stats, silhouettes=sil,
                             timings={"sh": (t1 - t0) if descriptor is None else 0.0,
                                      "stats": t3 - t2, "silhouettes": t2 - t1})


def stack_features(features: Sequence[RetrievalFeatures]) -> dict[str, np.ndarray]:
    """Column arrays of many features: ``sh`` (c, 512), ``stats`` (c, STATS_DIM), ``silhouettes``
    (c, VIEWS, MOMENTS), as float32 (what a service keeps in memory per stored demo)."""
    return {"sh": np.stack([f.sh for f in features]) if features else np.zeros((0, DIM)),
            "stats": np.stack([f.stats for f in features]) if features
            else np.zeros((0, STATS_DIM)),
            "silhouettes": np.stack([f.silhouettes for f in features]) if features
            else np.zeros((0, VIEWS, MOMENTS))}


def _stats_terms(q: np.ndarray, x: np.ndarray, terms: Sequence[str]) -> dict[str, FloatArray]:
    """The requested stats terms; only the columns they need are read (stage 1 runs over every
    stored demo)."""
    q = np.asarray(q, dtype=np.float64)
    x = np.asarray(x).reshape(-1, STATS_DIM)
    out: dict[str, FloatArray] = {}
    if "size" in terms or "proportion" in terms:
        lq, lx = np.log(q[:3]), np.log(x[:, :3].astype(np.float64))
        if "size" in terms:
            out["size"] = np.abs(lx - lq).mean(axis=1)
        if "proportion" in terms:
            out["proportion"] = np.abs((lx[:, 1:] - lx[:, :1]) - (lq[1:] - lq[0])).mean(axis=1)
    if "shell" in terms:
        out["shell"] = np.abs(x[:, 3].astype(np.float64) - q[3])
    for i, name in enumerate(("d2", "a3", "d1")):
        if name in terms:
            lo = 4 + i * BINS
            out[name] = np.abs(x[:, lo:lo + BINS].astype(np.float64) - q[lo:lo + BINS]).sum(axis=1)
    return out


EXACT_ROWS = 4096
"""Up to this many rows, :func:`sh_distances` subtracts in float64; above, it uses the expanded
float32 form (one pass, no (c, 512) float64 temporary; error ~1e-3 near 0, irrelevant at the
combined score's scale of ~0.5)."""


def sh_distances(query: np.ndarray, stored: np.ndarray) -> FloatArray:
    """(c,) L2 distances between a (512,) SH vector and (c, 512) stored ones."""
    x = np.asarray(stored)
    q = np.asarray(query, dtype=np.float32)
    if len(x) <= EXACT_ROWS:
        diff = x.astype(np.float64) - q.astype(np.float64)
        return np.sqrt(np.einsum("ij,ij->i", diff, diff))
    x32 = x.astype(np.float32, copy=False)
    # einsum, not BLAS gemv: a multithreaded gemv stalls (~20 ms) on a loaded machine
    d2 = (np.einsum("ij,ij->i", x32, x32) - 2.0 * np.einsum("ij,j->i", x32, q)
          + np.einsum("i,i->", q, q))
    return np.sqrt(np.maximum(d2, 0.0)).astype(np.float64)


def term_distances(query: RetrievalFeatures, stored: Mapping[str, np.ndarray],
                   terms: Sequence[str] = TERMS) -> dict[str, FloatArray]:
    """Each signal's distance from ``query`` to every stored row.

    Parameters
    ----------
    query : RetrievalFeatures
    stored : mapping
        Column arrays as :func:`stack_features` returns (c rows).
    terms : sequence of str
        Which of :data:`TERMS` to compute.

    Returns
    -------
    dict of (c,) float64
    """
    bad = [t for t in terms if t not in TERMS]
    if bad:
        raise GraspError(f"unknown retrieval terms {bad}; allowed: {list(TERMS)}",
                         reason="invalid_terms")
    out: dict[str, FloatArray] = {}
    if "sh" in terms:
        out["sh"] = sh_distances(query.sh, stored["sh"])
    if any(t in terms for t in ("size", "proportion", "shell", "d2", "a3", "d1")):
        out.update(_stats_terms(query.stats, stored["stats"], terms))
    if "silhouette" in terms:
        out["silhouette"] = np.asarray(
            _silhouette_distances(query.silhouettes, stored["silhouettes"]), dtype=np.float64)
    return out


@dataclass(frozen=True)
class CombinationRule:
    """Weights and scales of the combined score (see the module docstring).

    Attributes
    ----------
    weights : Mapping[str, float]
        ``w_t`` for terms other than ``sh`` (missing terms weigh 0; ``sh`` is always 1).
    scales : Mapping[str, float]
        ``s_t`` for every term used (``sh`` included), all > 0.
    shortlist : int
        Candidates re-ranked by stage 2.
    stage2 : tuple of str
        Terms added only in stage 2, for the shortlist (always includes :data:`STAGE2_TERMS`).
        A cheap term placed here (``size`` in :data:`DEFAULT_RULE`) only re-orders the
        candidates stage 1 found alike, instead of ranking every stored demo.
    stage2_ratio : float
        Stage 2 re-orders only the shortlisted candidates whose stage-1 score is at most
        ``stage2_ratio`` times the best stage-1 score; the other shortlisted candidates keep
        their stage-1 order after them (their stage-2 scores are still computed and reported).
        ``inf`` (the default) re-orders the whole shortlist. Where stage 1 is confident -- the
        best candidate far closer in SH than the rest, as between same-shape primitives of
        different sizes -- stage 2 cannot overturn it (:func:`stage2_groups`).
    """

    weights: Mapping[str, float]
    scales: Mapping[str, float]
    shortlist: int = 10
    stage2: tuple[str, ...] = STAGE2_TERMS
    stage2_ratio: float = float("inf")

    def __post_init__(self) -> None:
        w = {k: float(v) for k, v in dict(self.weights).items() if float(v) != 0.0}
        s = {k: float(v) for k, v in dict(self.scales).items()}
        for k in list(w) + list(s):
            if k not in TERMS:
                raise GraspError(f"unknown retrieval term {k!r}", reason="invalid_terms")
        if "sh" in w:
            raise GraspError("the sh weight is fixed at 1", reason="invalid_terms")
        if any(v < 0 or not np.isfinite(v) for v in w.values()):
            raise GraspError("weights must be finite and >= 0", reason="invalid_terms")
        for k in ["sh", *w]:
            if not (s.get(k, 0.0) > 0 and np.isfinite(s[k])):
                raise GraspError(f"scale of {k!r} must be positive", reason="invalid_terms")
        if isinstance(self.shortlist, bool) or int(self.shortlist) != self.shortlist \
                or self.shortlist < 0:
            raise GraspError(f"shortlist must be an int >= 0, got {self.shortlist!r}",
                             reason="invalid_terms")
        st2 = tuple(dict.fromkeys(str(t) for t in self.stage2))
        if any(t not in TERMS or t == "sh" for t in st2) or not set(STAGE2_TERMS) <= set(st2):
            raise GraspError(f"stage2 must name terms of {list(TERMS[1:])} and include "
                             f"{list(STAGE2_TERMS)}, got {list(st2)}", reason="invalid_terms")
        ratio = self.stage2_ratio
        if isinstance(ratio, bool) or not isinstance(ratio, (int, float, np.floating)) \
                or not float(ratio) >= 1.0:
            raise GraspError(f"stage2_ratio must be a number >= 1 (or inf), got {ratio!r}",
                             reason="invalid_terms")
        object.__setattr__(self, "weights", MappingProxyType(w))
        object.__setattr__(self, "scales", MappingProxyType(s))
        object.__setattr__(self, "stage2", st2)
        object.__setattr__(self, "stage2_ratio", float(ratio))

    @property
    def stage1_terms(self) -> tuple[str, ...]:
        return ("sh", *[t for t in TERMS if t in self.weights and t not in self.stage2])

    @property
    def stage2_terms(self) -> tuple[str, ...]:
        return tuple(t for t in TERMS if t in self.weights and t in self.stage2)

    def combine(self, terms: Mapping[str, np.ndarray], *, stage: int = 2) -> FloatArray:
        """The combined score from per-term distances (any array shape, broadcast).

        ``stage=1`` leaves the stage-2 terms out.
        """
        use = self.stage1_terms + (self.stage2_terms if stage == 2 else ())
        total = np.asarray(terms["sh"], dtype=np.float64) / self.scales["sh"]
        for t in use[1:]:
            total = total + self.weights[t] * np.asarray(terms[t], dtype=np.float64) \
                / self.scales[t]
        return total


def stage2_groups(s1_top: np.ndarray, ratio: float) -> np.ndarray:
    """Which shortlisted candidates stage 2 may re-order (:attr:`CombinationRule.stage2_ratio`).

    ``s1_top`` holds the stage-1 scores of the shortlist in stage-1 order (best first; any
    leading shape, the last axis is the shortlist). True where ``s1 <= ratio * best``.
    """
    s = np.asarray(s1_top, dtype=np.float64)
    if not np.isfinite(ratio):
        return np.ones(s.shape, dtype=bool)
    return s <= ratio * s[..., :1]


SH_ONLY = CombinationRule(weights={}, scales={"sh": 1.0}, shortlist=0)
"""The ranking of today: SH distance alone."""

DEFAULT_RULE = CombinationRule(
    weights={"size": 0.5, "silhouette": 2.0},
    scales={"sh": 0.5672, "size": 0.5209, "silhouette": 20.70},
    shortlist=10,
    stage2=("size", "silhouette"),
    stage2_ratio=5.0,
)
"""The default rule. Its weights are the ones :func:`graspcore.crossval.fit_weights` chooses on all
of the development data (the 31 real meshes of ``../shared/meshes`` and 10 household families x 5
of graspcore's generator), searching weights in {0, 0.5, 1, 2} for size, proportion, shell, D2 and
silhouette with every term scored over every candidate: size 0.5, silhouette 2, the rest 0.
Scales are the median pairwise distances of that data. Its full score (both stages) is the one
the novelty check uses (:mod:`graspcore.novelty`).

The size term is applied in stage 2 only, to the ten candidates stage 1 (SH alone) found most
alike in shape. :func:`graspcore.crossval.choose_stage2` made that choice by
leave-one-category-out cross-validation over the real, household *and* generated primitive
families. Scored over every stored demo, absolute size separates same-shape primitives of
different sizes (first tier on the primitive families fell from 96.7 to 72.2 %). In stage 2 it
keeps what size tells apart on real objects, such as a bleach bottle from a chess piece five
times smaller. ``bench/retrieval.py`` re-fits both and reports the cross-validated figures.

Stage 2 re-orders only the shortlisted candidates whose SH score is at most 5 times the best's
(:attr:`CombinationRule.stage2_ratio`): where a same-shape demo is far closer in SH than the rest
(generated primitives of one family at different sizes), size and silhouettes cannot push a
different shape of the query's size above it. Over the whole shortlist (``inf``, the previous
default) they did, and cost 0.6 / 2.4 points of first tier on the upright / rotated primitive
families against SH alone. The ratio was chosen from (inf, 10, 5, 3, 2) by
:func:`graspcore.crossval.choose_stage2` (mean (NN + first tier) / 2 over all four sets; the
first of equal objectives; 5 and 3 tie) -- a menu offered after seeing that loss."""

FULL_SHORTLIST_RULE = CombinationRule(
    weights={"size": 0.5, "silhouette": 2.0},
    scales={"sh": 0.5672, "size": 0.5209, "silhouette": 20.70},
    shortlist=10,
    stage2=("size", "silhouette"),
)
"""The previous default: :data:`DEFAULT_RULE` with stage 2 re-ordering the whole shortlist
(``stage2_ratio`` inf; kept as the benchmark's baseline)."""

SIZE_IN_STAGE1_RULE = CombinationRule(
    weights={"size": 0.5, "silhouette": 2.0},
    scales={"sh": 0.5672, "size": 0.5209, "silhouette": 20.70},
    shortlist=10,
)
"""The previous default: the same weights with the size term over every candidate in stage 1
(kept as the benchmark's baseline)."""


@dataclass(frozen=True)
class RankedCandidate:
    """One stored demo in a combined ranking.

    Attributes
    ----------
    id : int or str
    score : float
        The final combined score (stage 2 for the shortlist, stage 1 for the rest).
    stage1_score : float
    stage2_score : float or None
        None when the candidate was not in the stage-2 shortlist.
    terms : Mapping[str, float]
        Each term's raw distance (``sh`` always; the stage-2 terms for the shortlist only).
    """

    id: int | str
    score: float
    stage1_score: float
    stage2_score: float | None
    terms: Mapping[str, float]

    def __reduce__(self) -> tuple:
        return (type(self), (self.id, self.score, self.stage1_score, self.stage2_score,
                             dict(self.terms)))


@dataclass(frozen=True)
class Ranking:
    """A combined ranking with its costs.

    Attributes
    ----------
    candidates : tuple of RankedCandidate
        Best first.
    timings : Mapping[str, float]
        Seconds of ``stage1`` and ``stage2``.
    """

    candidates: tuple[RankedCandidate, ...]
    timings: Mapping[str, float]

    def __reduce__(self) -> tuple:
        return (type(self), (self.candidates, dict(self.timings)))


def rank(query: RetrievalFeatures, ids: Sequence[int | str], stored: Mapping[str, np.ndarray],
         rule: CombinationRule = DEFAULT_RULE, *, k: int | None = None,
         sh: np.ndarray | None = None) -> Ranking:
    """Rank stored demos for ``query`` by the two-stage combined score.

    Parameters
    ----------
    query : RetrievalFeatures
    ids : sequence of int or str, length c
        The stored demos' ids, row order of ``stored``.
    stored : mapping
        Column arrays of the stored demos' features (:func:`stack_features`).
    rule : CombinationRule
    k : int, optional
        Return only the best ``k`` (all by default).
    sh : (c,) float, optional
        The SH distances of the stored rows when the first-stage index already computed them
        (e.g. :meth:`graspcore.retrieval.DemoIndex.query` or pgvector's shortlist); then
        ``stored["sh"]`` is not read.

    Returns
    -------
    Ranking
    """
    n = len(ids)
    if len(stored["stats"]) != n or (sh is not None and len(sh) != n):
        raise GraspError(f"{n} ids but {len(stored['stats'])} stored rows",
                         reason="invalid_terms")
    t0 = time.perf_counter()
    if n == 0:
        return Ranking((), MappingProxyType({"stage1": 0.0, "stage2": 0.0}))
    if sh is None:
        d1 = term_distances(query, stored, rule.stage1_terms)
    else:
        d1 = term_distances(query, stored, rule.stage1_terms[1:])
        d1["sh"] = np.asarray(sh, dtype=np.float64)
    s1 = rule.combine(d1, stage=1)
    keep = n if k is None else min(n, max(int(k), rule.shortlist))
    if keep < n:  # only the best `keep` need sorting
        part = np.argpartition(s1, keep - 1)[:keep]
        order = part[np.lexsort((part, s1[part]))]
    else:
        order = np.lexsort((np.arange(n), s1))
    t1 = time.perf_counter()
    top = order[: rule.shortlist] if rule.stage2_terms else order[:0]
    s2 = np.full(n, np.nan)
    extra: dict[int, dict[str, float]] = {}
    if len(top):
        d2 = term_distances(query, {k: np.asarray(stored[k])[top]
                                    for k in ("stats", "silhouettes")}, rule.stage2_terms)
        both = {**{t: d1[t][top] for t in d1}, **d2}
        s2[top] = rule.combine(both, stage=2)
        for j, r in enumerate(top):
            extra[int(r)] = {t: float(d2[t][j]) for t in d2}
        inside = stage2_groups(s1[top], rule.stage2_ratio)
        pos = np.arange(len(top), dtype=np.float64)  # the rest keep their stage-1 order
        top = top[np.lexsort((top, np.where(inside, s2[top], pos), ~inside))]
        order = np.concatenate([top, order[len(top):]])
    t2 = time.perf_counter()
    out = []
    for r in order[: n if k is None else k]:
        r = int(r)
        has2 = r in extra
        terms = {**{t: float(d1[t][r]) for t in d1}, **extra.get(r, {})}
        out.append(RankedCandidate(id=ids[r], score=float(s2[r] if has2 else s1[r]),
                                   stage1_score=float(s1[r]),
                                   stage2_score=float(s2[r]) if has2 else None,
                                   terms=MappingProxyType(terms)))
    return Ranking(tuple(out), MappingProxyType({"stage1": t1 - t0, "stage2": t2 - t1}))
