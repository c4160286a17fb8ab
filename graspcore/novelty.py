"""Knowing when nothing is similar: a calibrated novelty score for a query's nearest demo.

Retrieval always returns a nearest demo; adapting a grasp from it only makes sense when it is of
the same kind. The novelty score of a query is a weighted sum of scaled distances between the
query and the demo ranked first (:func:`graspcore.rerank.rank`):

    novelty(q) = sum_t v_t d_t(q, best) / s_t

and the query is *novel* when the score exceeds a threshold. The weights ``v_t`` (a grid over
:data:`NOVELTY_SIGNALS`) and the threshold are chosen together by cross-validation on labelled
examples: in-category queries (a mesh whose category has other members in the database; must
not be flagged) and distractors (objects of no stored category; must be flagged). The threshold
is the midpoint of the gap that maximises ``TPR - FPR`` (Youden's J); ties go to the smallest
total weight. :func:`cross_validate` holds out one category (or one distractor) at a time, as
:mod:`graspcore.crossval` does for the ranking, and reports only held-out decisions.

:class:`LocalNoveltyRule` is the better of the two on the real meshes (bench/retrieval.py): the
combined ranking score of the best candidate minus half of that candidate's own distance to its
nearest other demo, with one calibrated threshold (:func:`cross_validate_local` chose both).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from graspcore.errors import GraspError
from graspcore.rerank import (
    DEFAULT_RULE,
    EXACT_ROWS,
    TERMS,
    CombinationRule,
    RetrievalFeatures,
    rank,
    sh_distances,
    stack_features,
    term_distances,
)
from graspcore.typed import BoolArray, FloatArray, readonly

NOVELTY_SIGNALS: tuple[str, ...] = ("sh", "size", "shell", "d2", "silhouette")
"""The signals the novelty score may weigh."""

DEFAULT_GRID: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)


@dataclass(frozen=True)
class NoveltyRule:
    """Weights, scales and threshold of the novelty score.

    Attributes
    ----------
    weights : Mapping[str, float]
        ``v_t`` (terms of :data:`graspcore.rerank.TERMS`), at least one > 0.
    scales : Mapping[str, float]
        ``s_t`` (median pairwise distance of the calibration database) for each weighted term.
    threshold : float
        Scores above it are novel.
    """

    weights: Mapping[str, float]
    scales: Mapping[str, float]
    threshold: float

    def __post_init__(self) -> None:
        w = {k: float(v) for k, v in dict(self.weights).items() if float(v) != 0.0}
        if not w or any(k not in TERMS or v < 0 for k, v in w.items()):
            raise GraspError(f"novelty weights must be >= 0 on terms of {list(TERMS)}, "
                             "at least one positive", reason="invalid_terms")
        s = {k: float(dict(self.scales)[k]) for k in w if k in dict(self.scales)}
        if set(s) != set(w) or any(not v > 0 for v in s.values()):
            raise GraspError("every weighted novelty term needs a positive scale",
                             reason="invalid_terms")
        if not np.isfinite(self.threshold):
            raise GraspError("threshold must be finite", reason="invalid_terms")
        object.__setattr__(self, "weights", MappingProxyType(w))
        object.__setattr__(self, "scales", MappingProxyType(s))
        object.__setattr__(self, "threshold", float(self.threshold))

    def __reduce__(self) -> tuple:
        return (type(self), (dict(self.weights), dict(self.scales), self.threshold))

    def score(self, terms: Mapping[str, np.ndarray | float]) -> FloatArray:
        """Novelty scores from raw term distances (any broadcastable shape)."""
        return sum((self.weights[t] * np.asarray(terms[t], dtype=np.float64) / self.scales[t]
                    for t in self.weights), np.zeros(()))


DEFAULT_NOVELTY = NoveltyRule(weights={"shell": 0.5, "silhouette": 1.0},
                              scales={"shell": 0.2100, "silhouette": 19.95},
                              threshold=0.943)
"""Calibrated by :func:`calibrate` on the real meshes of ``../shared/meshes``: the 17
in-category queries against the 20 non-distractor meshes, and the 11 distractors
(bench/retrieval.py re-calibrates it and reports the cross-validated rates)."""


@dataclass(frozen=True)
class Novelty:
    """Whether a query has a similar demo.

    Attributes
    ----------
    score : float
        Novelty score of the query against its nearest demo.
    threshold : float
    novel : bool
        ``score > threshold``: no stored demo is similar.
    terms : Mapping[str, float]
        The raw distances to the nearest demo that the score weighs.
    """

    score: float
    threshold: float
    novel: bool
    terms: Mapping[str, float]

    def __reduce__(self) -> tuple:
        return (type(self), (self.score, self.threshold, self.novel, dict(self.terms)))


def assess(query: RetrievalFeatures, nearest: RetrievalFeatures,
           rule: NoveltyRule = DEFAULT_NOVELTY) -> Novelty:
    """The novelty of ``query`` given the features of the demo ranked first for it."""
    terms = term_distances(query, stack_features([nearest]), tuple(rule.weights))
    raw = {t: float(v[0]) for t, v in terms.items()}
    s = float(rule.score(raw))
    return Novelty(score=s, threshold=rule.threshold, novel=s > rule.threshold,
                   terms=MappingProxyType(raw))


def _best_threshold(scores: np.ndarray, novel: np.ndarray) -> tuple[float, float]:
    """(threshold, TPR - FPR) maximising Youden's J over gap midpoints of ``scores``."""
    v = np.unique(scores)
    ths = np.concatenate([[v[0] - 1.0], (v[1:] + v[:-1]) / 2]) if len(v) > 1 else v - 1.0
    tpr = (scores[novel][:, None] > ths).mean(axis=0) if novel.any() else np.zeros(len(ths))
    fpr = (scores[~novel][:, None] > ths).mean(axis=0) if (~novel).any() else np.zeros(len(ths))
    j = int(np.argmax(tpr - fpr))
    return float(ths[j]), float(tpr[j] - fpr[j])


def calibrate(terms: Mapping[str, np.ndarray], novel: np.ndarray, scales: Mapping[str, float],
              *, signals: Sequence[str] = NOVELTY_SIGNALS,
              grid: Sequence[float] = DEFAULT_GRID) -> NoveltyRule:
    """Weights and threshold that best separate novel from familiar examples.

    Parameters
    ----------
    terms : mapping of (e,) float
        Raw distance of each signal between every example and its nearest demo.
    novel : (e,) bool
        True for distractors.
    scales : mapping
        Scale of each signal (e.g. :func:`graspcore.crossval.median_scales` of the database).
    """
    y = np.asarray(novel, dtype=bool)
    x = np.stack([np.asarray(terms[t], dtype=np.float64) / scales[t] for t in signals], axis=1)
    best: tuple[float, float, int] | None = None
    chosen: tuple[tuple[float, ...], float] = ((), 0.0)
    for n, w in enumerate(itertools.product(grid, repeat=len(signals))):
        if not any(w):
            continue
        th, j = _best_threshold(x @ np.asarray(w), y)
        key = (-j, float(sum(w)), n)
        if best is None or key < best:
            best, chosen = key, (tuple(float(v) for v in w), th)
    w, th = chosen
    weights = {s: v for s, v in zip(signals, w, strict=True) if v}
    return NoveltyRule(weights=weights, scales={s: float(scales[s]) for s in weights},
                       threshold=th)


@dataclass(frozen=True)
class NoveltyCV:
    """Held-out novelty decisions."""

    flagged: BoolArray  # (e,) decision of each example by the rule fitted without its fold
    novel: BoolArray  # (e,) truth
    rules: tuple[NoveltyRule | LocalNoveltyRule, ...]  # one per fold, sorted fold order

    @property
    def true_positive_rate(self) -> float:
        """Fraction of distractors flagged novel."""
        return float(self.flagged[self.novel].mean()) if self.novel.any() else 0.0

    @property
    def false_positive_rate(self) -> float:
        """Fraction of in-category queries flagged novel."""
        return float(self.flagged[~self.novel].mean()) if (~self.novel).any() else 0.0


def _leave_one_fold_out(
        novel: np.ndarray, folds: Sequence[str],
        decide: Callable[[str, BoolArray], tuple[BoolArray, NoveltyRule | LocalNoveltyRule]],
) -> NoveltyCV:
    """The cross-validation loop every calibration shares: for each fold (in sorted order),
    ``decide(fold, train)`` fits on the examples of the ``train`` mask (every other fold) and
    returns the held-out fold's decisions and the rule it fitted."""
    y = np.asarray(novel, dtype=bool)
    f = np.asarray(folds)
    if f.shape != y.shape:
        raise GraspError(f"{len(f)} folds for {len(y)} examples", reason="invalid_terms")
    flagged = np.zeros(len(y), dtype=bool)
    rules = []
    for c in sorted(set(f.tolist())):
        test = f == c
        flagged[test], rule = decide(c, ~test)
        rules.append(rule)
    return NoveltyCV(readonly(flagged), readonly(y.copy()), tuple(rules))


def cross_validate(terms: Mapping[str, np.ndarray], novel: np.ndarray, folds: Sequence[str],
                   scales: Mapping[str, float], *, signals: Sequence[str] = NOVELTY_SIGNALS,
                   grid: Sequence[float] = DEFAULT_GRID) -> NoveltyCV:
    """Leave-one-fold-out novelty decisions (a fold = a category, or one distractor)."""
    y = np.asarray(novel, dtype=bool)
    t = {k: np.asarray(v) for k, v in terms.items()}

    def decide(_: str, train: BoolArray) -> tuple[BoolArray, NoveltyRule | LocalNoveltyRule]:
        rule = calibrate({k: v[train] for k, v in t.items()}, y[train], scales,
                         signals=signals, grid=grid)
        return rule.score({k: v[~train] for k, v in t.items()}) > rule.threshold, rule

    return _leave_one_fold_out(y, folds, decide)


# -- local novelty: the nearest demo's own neighbourhood as the yardstick ------------------------
@dataclass(frozen=True)
class LocalNoveltyRule:
    """Novelty relative to the nearest demo's own neighbourhood.

    ``local(q) = score(q, best) - lambda * radius(best)``, where ``score`` is the combined
    ranking score (:func:`graspcore.rerank.rank`, stage 2) and ``radius(b)`` is the same score
    from demo ``b`` to its nearest *other* stored demo (:func:`neighbour_radius`; computed when
    demos are stored, like the descriptor). A query much farther from its nearest demo than that
    demo's own neighbours are is novel: this adapts the threshold to how densely each region of
    the library is populated (a library with two very different bowls accepts a third bowl that
    is far from both, but not a sugar box near a tight cluster of bottles).

    ``lambda`` (:attr:`radius_weight`) weighs how much of the demo's own radius is forgiven. At 1
    the yardstick is the library's own spacing entirely; a generated library's demos are spaced
    unlike real objects (its radii say little about how far a real query of that kind falls), so
    :data:`DEFAULT_LOCAL_NOVELTY` keeps half (chosen by :func:`cross_validate_local`).

    Attributes
    ----------
    threshold : float
        ``local > threshold`` is novel.
    radius_weight : float
        ``lambda`` >= 0 (1: the score of the first sessions, ``score - radius``).
    """

    threshold: float
    radius_weight: float = 1.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.threshold):
            raise GraspError("threshold must be finite", reason="invalid_terms")
        if not (np.isfinite(self.radius_weight) and self.radius_weight >= 0):
            raise GraspError("radius_weight must be finite and >= 0", reason="invalid_terms")
        object.__setattr__(self, "threshold", float(self.threshold))
        object.__setattr__(self, "radius_weight", float(self.radius_weight))

    def local(self, score: np.ndarray | float, radius: np.ndarray | float) -> FloatArray:
        """``score - radius_weight * radius`` (broadcast)."""
        return np.asarray(score, dtype=np.float64) - self.radius_weight * np.asarray(
            radius, dtype=np.float64)

    def assess(self, score: float, radius: float) -> Novelty:
        """The novelty of a query whose best candidate scored ``score`` and has ``radius``."""
        s = float(self.local(score, radius))
        return Novelty(score=s, threshold=self.threshold, novel=s > self.threshold,
                       terms=MappingProxyType({"score": float(score), "radius": float(radius)}))


DEFAULT_LOCAL_NOVELTY = LocalNoveltyRule(threshold=1.517, radius_weight=0.5)
"""Chosen by :func:`cross_validate_local` with :data:`graspcore.rerank.DEFAULT_RULE`, fitted on all
folds: the real in-category queries and the 11 real distractors of ``../shared/meshes``, each
scored against four libraries -- the 20 non-distractor real meshes, the shipped seed library
(30 generated demos), those 20 plus 50 household-family instances, and the 50 instances alone
-- with every library and class weighing the same; ``radius_weight`` from (1, 0.75, 0.5, 0.25, 0),
the first of equal Youden J (0.5 and 0.25 tie). Held out by category / distractor, every fold
chose 0.5 (bench/retrieval.py reports the held-out rates). The previous default,
``LocalNoveltyRule(0.748)`` (radius weight 1, calibrated on the real-only library), is kept as
:data:`PREVIOUS_LOCAL_NOVELTY`."""

PREVIOUS_LOCAL_NOVELTY = LocalNoveltyRule(threshold=0.748, radius_weight=1.0)
"""The default before the radius weight: ``score - radius`` above 0.748."""


def neighbour_radius(demo: RetrievalFeatures, others: Mapping[str, np.ndarray],
                     rule: CombinationRule = DEFAULT_RULE) -> float:
    """Combined score from ``demo`` to its nearest demo among ``others`` (column arrays of the
    *other* stored demos, :func:`graspcore.rerank.stack_features`); ``inf`` when there is none."""
    n = len(others["stats"])
    if n == 0:
        return float("inf")
    got = rank(demo, list(range(n)), others, rule, k=1)
    return got.candidates[0].score


def calibrate_threshold(scores: np.ndarray, novel: np.ndarray) -> float:
    """Youden-optimal threshold (gap midpoint) of a one-dimensional novelty score."""
    return _best_threshold(np.asarray(scores, dtype=np.float64), np.asarray(novel, dtype=bool))[0]


def cross_validate_threshold(scores: np.ndarray, novel: np.ndarray, folds: Sequence[str]
                             ) -> NoveltyCV:
    """Leave-one-fold-out decisions of a one-dimensional score with a Youden threshold (fitted
    on labelled novel and familiar examples of the other folds)."""
    s = np.asarray(scores, dtype=np.float64)
    y = np.asarray(novel, dtype=bool)

    def decide(_: str, train: BoolArray) -> tuple[BoolArray, NoveltyRule | LocalNoveltyRule]:
        rule = LocalNoveltyRule(calibrate_threshold(s[train], y[train]))
        return s[~train] > rule.threshold, rule

    return _leave_one_fold_out(y, folds, decide)


def _weighted_youden(scores: np.ndarray, novel: np.ndarray, weights: np.ndarray
                     ) -> tuple[float, float]:
    """(threshold, J) maximising the weighted ``TPR - FPR`` over gap midpoints of ``scores``
    (each class's rates weighted by ``weights``; equal weights give :func:`_best_threshold`)."""
    s, y, w = (np.asarray(scores, dtype=np.float64), np.asarray(novel, dtype=bool),
               np.asarray(weights, dtype=np.float64))
    v = np.unique(s)
    ths = np.concatenate([[v[0] - 1.0], (v[1:] + v[:-1]) / 2]) if len(v) > 1 else v - 1.0

    def rate(mask: np.ndarray) -> np.ndarray:
        if not mask.any() or w[mask].sum() <= 0:
            return np.zeros(len(ths))
        return ((s[mask][:, None] > ths) * w[mask][:, None]).sum(axis=0) / w[mask].sum()

    j = rate(y) - rate(~y)
    k = int(np.argmax(j))
    return float(ths[k]), float(j[k])


def group_weights(novel: np.ndarray, groups: Sequence[str]) -> FloatArray:
    """Weights that make every (group, class) cell weigh the same in :func:`_weighted_youden`:
    ``1 / size`` of the example's cell."""
    y = np.asarray(novel, dtype=bool)
    g = np.asarray(groups).astype(str)
    w = np.zeros(len(y))
    for key in set(zip(g.tolist(), y.tolist(), strict=True)):
        cell = (g == key[0]) & (y == key[1])
        w[cell] = 1.0 / cell.sum()
    return readonly(w)


LOCAL_RADIUS_WEIGHTS: tuple[float, ...] = (1.0, 0.75, 0.5, 0.25, 0.0)
"""The radius weights :func:`cross_validate_local` tries (first: the original local score)."""


def fit_local(score: np.ndarray, radius: np.ndarray, novel: np.ndarray,
              groups: Sequence[str] | None = None,
              radius_weights: Sequence[float] = LOCAL_RADIUS_WEIGHTS) -> LocalNoveltyRule:
    """The :class:`LocalNoveltyRule` (radius weight and threshold) with the best weighted Youden
    J on the given examples.

    Parameters
    ----------
    score, radius : (e,) float
        Each example's combined score to its best demo and that demo's radius (in the library
        the example was scored against).
    novel : (e,) bool
    groups : (e,) str, optional
        Which library each example was scored against: every (library, class) weighs the same,
        so a small library counts as much as a large one (default: one group).
    radius_weights : sequence of float
        Tried in order; ties go to the first.
    """
    sc, rd = np.asarray(score, dtype=np.float64), np.asarray(radius, dtype=np.float64)
    y = np.asarray(novel, dtype=bool)
    w = group_weights(y, ["" for _ in y] if groups is None else groups)
    best: tuple[float, float, float] | None = None
    for lam in radius_weights:
        th, j = _weighted_youden(sc - float(lam) * rd, y, w)
        if best is None or j > best[0] + 1e-12:
            best = (j, float(lam), th)
    assert best is not None
    return LocalNoveltyRule(threshold=best[2], radius_weight=best[1])


def cross_validate_local(score: np.ndarray, radius: np.ndarray, novel: np.ndarray,
                         folds: Sequence[str], groups: Sequence[str] | None = None,
                         radius_weights: Sequence[float] = LOCAL_RADIUS_WEIGHTS) -> NoveltyCV:
    """Leave-one-fold-out decisions of :func:`fit_local`: for each fold (a category, or one
    distractor -- in every library at once), the radius weight *and* the threshold are fitted
    on the other folds only. ``NoveltyCV.rules`` holds each fold's rule."""
    sc, rd = np.asarray(score, dtype=np.float64), np.asarray(radius, dtype=np.float64)
    y = np.asarray(novel, dtype=bool)
    g = np.asarray(["" for _ in y] if groups is None else groups).astype(str)

    def decide(_: str, train: BoolArray) -> tuple[BoolArray, NoveltyRule | LocalNoveltyRule]:
        rule = fit_local(sc[train], rd[train], y[train], g[train], radius_weights)
        return rule.local(sc[~train], rd[~train]) > rule.threshold, rule

    return _leave_one_fold_out(y, folds, decide)


# -- conformal calibration: the library's own in-category scores as the yardstick ----------------
def conformal_threshold(calibration: np.ndarray, alpha: float = 0.05) -> float:
    """Split-conformal threshold of a novelty score at false-novel rate ``alpha``.

    ``calibration`` holds the scores of familiar examples -- e.g. every stored demo whose
    category has another member, scored leave-one-out against the rest of the library
    (:func:`leave_one_out_scores`). With ``n`` of them, the threshold is the
    ``k = ceil((n + 1)(1 - alpha))``-th smallest: a new familiar query exchangeable with them
    then scores above it with probability at most ``alpha`` (Vovk et al. 2005; Angelopoulos &
    Bates 2021). No novel example is needed. ``inf`` when ``k > n`` (too few scores to promise
    ``alpha``: nothing is flagged).
    """
    c = np.sort(np.asarray(calibration, dtype=np.float64).reshape(-1))
    if not 0.0 < alpha < 1.0:
        raise GraspError(f"alpha must be in (0, 1), got {alpha!r}", reason="invalid_terms")
    if not np.all(np.isfinite(c)):
        raise GraspError("calibration scores must be finite", reason="invalid_terms")
    k = _conformal_rank(len(c), alpha)
    return float(c[k - 1]) if 1 <= k <= len(c) else float("inf")


def local_score(combined: np.ndarray, query: int, library: np.ndarray,
                radius_weight: float | None = None) -> float:
    """:class:`LocalNoveltyRule`'s score of row ``query`` against the rows ``library`` of a
    pairwise combined-score matrix (``query`` itself is left out of the library):
    ``score(q, b) - radius_weight * radius(b)``, ``b`` the best library row and ``radius(b)`` its
    score to its nearest other library row; ``inf`` with fewer than two library rows.
    ``radius_weight`` defaults to :data:`DEFAULT_LOCAL_NOVELTY`'s."""
    lam = DEFAULT_LOCAL_NOVELTY.radius_weight if radius_weight is None else float(radius_weight)
    m = np.asarray(combined)
    lib = np.asarray(library, dtype=np.int64)
    lib = lib[lib != query]
    if len(lib) < 2:
        return float("inf")
    b = lib[np.argmin(m[query, lib])]
    return float(m[query, b] - lam * m[b, lib[lib != b]].min())


def leave_one_out_scores(combined: np.ndarray, categories: Sequence[str],
                         rows: np.ndarray | None = None, radius_weight: float | None = None
                         ) -> FloatArray:
    """Local novelty scores of a library's own demos, each left out in turn.

    Parameters
    ----------
    combined : (n, n) float
        Combined ranking score between every pair of stored demos (row = query).
    categories : (n,) str
    rows : (r,) int, optional
        The library (default: every row).

    Returns
    -------
    (m,) float64
        :func:`local_score` of every demo ``d`` of ``rows`` whose category has another member
        in ``rows``, against ``rows`` without ``d``: the score ``d`` would get as a query of the
        library without it. The calibration set of :func:`conformal_threshold`.

    Notes
    -----
    Uses the full combined score for every pair and takes its argmin as the best demo;
    :func:`graspcore.rerank.rank` computes stage 2 for its shortlist only, and with a finite
    :attr:`~graspcore.rerank.CombinationRule.stage2_ratio` (:data:`~graspcore.rerank.DEFAULT_RULE`)
    re-orders only the part of it within that ratio of the best SH score, so its first
    candidate can differ (:func:`library_scores` follows the ranking, as the service does).
    """
    cat = np.asarray(categories)
    r = np.arange(len(cat)) if rows is None else np.asarray(rows, dtype=np.int64)
    out = [local_score(combined, int(d), r, radius_weight) for d in r
           if np.sum(cat[r] == cat[d]) >= 2]
    return readonly(np.asarray([v for v in out if np.isfinite(v)], dtype=np.float64))


def cross_validate_conformal(scores: np.ndarray, novel: np.ndarray, folds: Sequence[str],
                             calibration: Callable[[str], np.ndarray], alpha: float = 0.05
                             ) -> NoveltyCV:
    """Leave-one-fold-out decisions with :func:`conformal_threshold`: the held-out fold's
    threshold comes from ``calibration(fold)`` (familiar scores computed without that fold,
    e.g. :func:`leave_one_out_scores` over the library without the held-out category) and never
    looks at a novel example or at the held-out fold's scores."""
    s = np.asarray(scores, dtype=np.float64)

    def decide(c: str, train: BoolArray) -> tuple[BoolArray, NoveltyRule | LocalNoveltyRule]:
        th = conformal_threshold(calibration(c), alpha)
        rule = LocalNoveltyRule(th if np.isfinite(th) else float(np.finfo(float).max))
        return s[~train] > rule.threshold, rule

    return _leave_one_fold_out(np.asarray(novel, dtype=bool), folds, decide)


# -- per-library calibration: the conformal threshold of the stored demos themselves -------------
NOVELTY_ALPHA = 0.05
"""False-novel rate the per-library conformal threshold promises by default (the issue's goal:
at most 5 % of in-category queries flagged)."""

CALIBRATION_LIMIT = 200
"""At most this many stored demos are scored leave-one-out for a library's threshold (a seeded
sample of those with a category fellow): two rankings each, so the calibration's cost is bounded
(a conformal quantile of 200 exchangeable scores) however large the library."""


def min_calibration(alpha: float) -> int:
    """Fewest calibration scores a library needs for its own conformal threshold
    (:func:`calibrate_library`): ``ceil((n + 1)(1 - alpha)) <= n - 1`` (39 at 0.05).

    :func:`conformal_threshold` can promise ``alpha`` from ``ceil((n + 1)(1 - alpha)) <= n``
    (19 at 0.05), but up to ``n - 1`` that threshold is the *largest* calibration score, set by
    the single most atypical demo: on the shipped seed library (30 demos, 3 per category) it is
    1.475 against 0.675 for the 28th score, and lets 4 of the 11 real distractors through
    (bench/results/retrieval.md). Requiring at least one calibration score above the threshold
    keeps one outlier from setting it; below, the fixed threshold is used.
    """
    if not 0.0 < alpha < 1.0:
        raise GraspError(f"alpha must be in (0, 1), got {alpha!r}", reason="invalid_terms")
    n = 2
    while _conformal_rank(n, alpha) > n - 1:
        n += 1
    return n


def _conformal_rank(n: int, alpha: float) -> int:
    """``k = ceil((n + 1)(1 - alpha))``: the calibration score that is the threshold."""
    return int(np.ceil((n + 1) * (1.0 - alpha)))


@dataclass(frozen=True)
class LibraryCalibration:
    """How a library's novelty threshold was chosen.

    Attributes
    ----------
    threshold : float
        ``local > threshold`` is novel (:class:`LocalNoveltyRule`).
    method : ``"conformal"`` or ``"fixed"``
        conformal: :func:`conformal_threshold` at ``alpha`` over the leave-one-out local scores
        of the library's own demos (:func:`library_scores`); fixed: too few of them
        (``n < min_calibration(alpha)``), so :data:`DEFAULT_LOCAL_NOVELTY`'s threshold.
    alpha : float
    n : int
        Calibration scores used.
    eligible : int
        Stored demos whose category has another member (the calibration population; ``n`` is
        all of them up to :data:`CALIBRATION_LIMIT`).
    demos : int
        Stored demos in the library.
    """

    threshold: float
    method: str
    alpha: float
    n: int
    eligible: int
    demos: int

    def to_json(self) -> dict[str, float | int | str]:
        return {"threshold": self.threshold, "method": self.method, "alpha": self.alpha,
                "n": self.n, "eligible": self.eligible, "demos": self.demos,
                "min_n": min_calibration(self.alpha)}


Neighbours = Callable[[int], Sequence[tuple[int, float]]]
"""``neighbours(row)``: the best rows for stored row ``row`` as a query of the library (row,
combined score), best first, ``row`` itself left out; at least the best two."""


class RankedNeighbours:
    """:data:`Neighbours` by the two-stage ranking (:func:`graspcore.rerank.rank`) over the
    library's column arrays, memoised.

    :meth:`prefetch` ranks many stored rows at once: their SH distances to every row come from
    one matrix product per block (row norms computed once) instead of one pass over the library
    per row, then each row's stage-1 shortlist goes through :func:`~graspcore.rerank.rank` as a
    query would (``sh=`` the precomputed distances). Up to
    :data:`~graspcore.rerank.EXACT_ROWS` rows the distances are
    :func:`~graspcore.rerank.sh_distances`'s exact ones, and a single row is always ranked
    as a query is; above, a block's float32 matrix product may differ from that in the last
    digits, so which rows are computed together is fixed by the caller's order
    (:func:`library_scores` first, on a fresh memo).
    """

    BLOCK = 64

    def __init__(self, arrays: Mapping[str, np.ndarray], rule: CombinationRule = DEFAULT_RULE,
                 k: int = 2) -> None:
        self.arrays, self.rule, self.k = arrays, rule, int(k)
        self.n = len(arrays["stats"])
        self.memo: dict[int, list[tuple[int, float]]] = {}
        self._norms: np.ndarray | None = None
        self._log_extents: np.ndarray | None = None  # the size term's logs, computed once

    def _query(self, r: int) -> RetrievalFeatures:
        a = self.arrays
        return RetrievalFeatures(sh=a["sh"][r], stats=a["stats"][r],
                                 silhouettes=a["silhouettes"][r])

    def _finish(self, r: int, sh: np.ndarray) -> None:
        """Rank for row ``r`` given its SH distances to every row (stage 1 here, stage 2 by
        :func:`rank` over the stage-1 shortlist), row ``r`` itself left out of the candidates
        (as a query of the library without it: the shortlist holds ``shortlist`` other rows,
        and a finite :attr:`~graspcore.rerank.CombinationRule.stage2_ratio` is relative to the
        best *other* row, not to the row's zero distance to itself)."""
        keep = min(self.n - 1, max(self.k, self.rule.shortlist))
        if keep < self.n - 1:
            extra = self.rule.stage1_terms[1:]
            if extra == ("size",):  # as graspcore.rerank computes it, the logs kept
                if self._log_extents is None:
                    self._log_extents = np.log(
                        np.asarray(self.arrays["stats"])[:, :3].astype(np.float64))
                lx = self._log_extents
                d1 = {"size": np.abs(lx - lx[r]).mean(axis=1)}
            else:
                d1 = term_distances(self._query(r), self.arrays, extra)
            d1["sh"] = sh
            s1 = np.array(self.rule.combine(d1, stage=1), dtype=np.float64)
            s1[r] = np.inf
            part = np.argpartition(s1, keep - 1)[:keep]
            rows = np.sort(part)
        else:
            rows = np.flatnonzero(np.arange(self.n) != r)
        sub = {name: np.asarray(v)[rows] for name, v in self.arrays.items()}
        got = rank(self._query(r), [int(i) for i in rows], sub, self.rule, k=self.k,
                   sh=sh[rows]).candidates
        self.memo[r] = [(int(c.id), float(c.score)) for c in got][:self.k]

    def prefetch(self, rows: Sequence[int]) -> None:
        """Rank every row of ``rows`` not yet memoised."""
        todo = [int(r) for r in dict.fromkeys(rows) if int(r) not in self.memo]
        if not todo:
            return
        x = np.asarray(self.arrays["sh"])
        if self.n <= EXACT_ROWS or len(todo) == 1:  # as a query is ranked
            for r in todo:
                self._finish(r, sh_distances(x[r], x))
            return
        x32 = x.astype(np.float32, copy=False)
        if self._norms is None:
            self._norms = np.einsum("ij,ij->i", x32, x32)
        for start in range(0, len(todo), self.BLOCK):
            block = todo[start:start + self.BLOCK]
            gram = x32 @ x32[block].T  # (n, b)
            d2 = self._norms[:, None] - 2.0 * gram + self._norms[block][None, :]
            sh = np.sqrt(np.maximum(d2, 0.0)).astype(np.float64)
            for j, r in enumerate(block):
                self._finish(r, sh[:, j])

    def __call__(self, r: int) -> list[tuple[int, float]]:
        if int(r) not in self.memo:
            self.prefetch([r])
        return self.memo[int(r)]


def ranked_neighbours(arrays: Mapping[str, np.ndarray], rule: CombinationRule = DEFAULT_RULE,
                      k: int = 2) -> RankedNeighbours:
    """:data:`Neighbours` by the two-stage ranking over the library's column arrays
    (:class:`RankedNeighbours`)."""
    return RankedNeighbours(arrays, rule, k)


def library_scores(categories: Sequence[str], neighbours: Neighbours, *,
                   limit: int = CALIBRATION_LIMIT, seed: int = 0,
                   radius_weight: float | None = None) -> tuple[FloatArray, int]:
    """Leave-one-out local novelty scores of a library's own demos (the service's calibration).

    Every demo ``d`` whose category has another member (or a seeded sample of ``limit`` of
    them) is scored as a query of the library without it: its best other demo ``b`` and
    ``score(d, b) - radius_weight * radius(b)``, ``radius(b)`` the score from ``b`` to its nearest
    demo other than ``b`` and ``d`` (``radius_weight``: :data:`DEFAULT_LOCAL_NOVELTY`'s by
    default) -- :func:`leave_one_out_scores` computed with the two-stage ranking
    instead of a full pairwise matrix (two rankings per scored demo).

    Returns
    -------
    scores : (m,) float64
    eligible : int
        Demos with a category fellow.
    """
    cat = np.asarray(categories, dtype=object)
    _, inv, counts = np.unique(cat.astype(str), return_inverse=True, return_counts=True)
    eligible = np.flatnonzero(counts[inv] >= 2)
    chosen = eligible
    if len(eligible) > limit:
        chosen = np.sort(np.random.default_rng(seed).choice(eligible, limit, replace=False))
    prefetch = getattr(neighbours, "prefetch", None)
    if prefetch is not None:  # batch the rankings (RankedNeighbours)
        prefetch(chosen.tolist())
        prefetch([nb[0][0] for d in chosen.tolist() if (nb := neighbours(d))])
    lam = DEFAULT_LOCAL_NOVELTY.radius_weight if radius_weight is None else float(radius_weight)
    out = []
    for d in chosen.tolist():
        best = neighbours(d)
        if not best:
            continue
        b, s = best[0]
        radius = next((v for r, v in neighbours(b) if r != d), None)
        if radius is not None:
            out.append(s - lam * radius)
    return readonly(np.asarray(out, dtype=np.float64)), int(len(eligible))


def calibrate_library(categories: Sequence[str], neighbours: Neighbours, *,
                      alpha: float = NOVELTY_ALPHA, limit: int = CALIBRATION_LIMIT,
                      fallback: float | None = None) -> LibraryCalibration:
    """The library's own novelty threshold: conformal at ``alpha`` over
    :func:`library_scores`, or ``fallback`` (default :data:`DEFAULT_LOCAL_NOVELTY`'s threshold)
    when fewer than :func:`min_calibration` scores exist."""
    scores, eligible = library_scores(categories, neighbours, limit=limit)
    demos = len(categories)
    if len(scores) >= min_calibration(alpha):
        return LibraryCalibration(conformal_threshold(scores, alpha), "conformal", alpha,
                                  len(scores), eligible, demos)
    th = DEFAULT_LOCAL_NOVELTY.threshold if fallback is None else float(fallback)
    return LibraryCalibration(th, "fixed", alpha, len(scores), eligible, demos)
