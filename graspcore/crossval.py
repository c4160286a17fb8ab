"""Choosing the combination rule's weights by leave-one-category-out cross-validation.

Everything here works on precomputed matrices ``terms[t][i, j]`` = distance of signal ``t``
between meshes ``i`` and ``j`` of a labelled development set (:func:`pairwise_terms`), so a grid of
weights costs matrix arithmetic only.

* :func:`ranking` reproduces :func:`graspcore.rerank.rank` on such matrices (stage 1 over every
  candidate, stage 2 over its shortlist).
* :func:`psb_scores`: the Princeton Shape Benchmark measures (nearest neighbour, first tier,
  second tier) of a rule, averaged over queries.
* :func:`fit_weights`: the grid point that maximises the mean of nearest-neighbour and
  first-tier accuracy over the given queries; ties go to the smallest total weight, then to the
  first grid point (so the choice is deterministic).
* :func:`leave_one_category_out`: for each category, fit on the queries of the *other*
  categories (the held-out category's meshes are removed from the database while fitting) and
  score the held-out queries with those weights; the figures reported are only those held-out
  scores.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from graspcore.rerank import (
    STAGE2_TERMS,
    CombinationRule,
    RetrievalFeatures,
    stack_features,
    stage2_groups,
    term_distances,
)
from graspcore.typed import FloatArray, IntArray, readonly

DEFAULT_GRID: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)
"""Weights tried for each signal."""


def pairwise_terms(features: Sequence[RetrievalFeatures], terms: Sequence[str]
                   ) -> dict[str, FloatArray]:
    """(n, n) float64 distance matrix of each signal over ``features``."""
    stored = stack_features(features)
    rows = [term_distances(f, stored, terms) for f in features]
    return {t: readonly(np.stack([r[t] for r in rows])) for t in terms}


def median_scales(terms: Mapping[str, np.ndarray], rows: np.ndarray | None = None
                  ) -> dict[str, float]:
    """Median of each signal over pairs of distinct meshes (restricted to ``rows``)."""
    out = {}
    for t, m in terms.items():
        sub = m if rows is None else m[np.ix_(rows, rows)]
        iu = np.triu_indices(len(sub), 1)
        v = float(np.median(sub[iu])) if len(iu[0]) else 1.0
        out[t] = v if v > 0 else 1.0
    return out


def ranking(terms: Mapping[str, np.ndarray], rule: CombinationRule, query: int,
            database: np.ndarray) -> IntArray:
    """Rows of ``database`` (excluding ``query``) in the order :func:`rerank.rank` gives."""
    db = np.asarray(database)
    db = db[db != query]
    s1 = rule.combine({t: terms[t][query, db] for t in rule.stage1_terms}, stage=1)
    order = np.lexsort((db, s1))
    if rule.stage2_terms and rule.shortlist:
        top = order[: rule.shortlist]
        use = rule.stage1_terms + rule.stage2_terms
        s2 = rule.combine({t: terms[t][query, db[top]] for t in use}, stage=2)
        inside = stage2_groups(s1[top], rule.stage2_ratio)
        key = np.where(inside, s2, np.arange(len(top), dtype=np.float64))
        order = np.concatenate([top[np.lexsort((db[top], key, ~inside))],
                                order[rule.shortlist:]])
    return db[order]


@dataclass(frozen=True)
class Scores:
    """Princeton Shape Benchmark measures, means over queries."""

    nn: float
    first_tier: float
    second_tier: float
    queries: int

    @property
    def objective(self) -> float:
        """What :func:`fit_weights` maximises: mean of nearest neighbour and first tier."""
        return 0.5 * (self.nn + self.first_tier)


def query_hits(terms: Mapping[str, np.ndarray], rule: CombinationRule, labels: Sequence[str],
               queries: Sequence[int], database: np.ndarray | None = None) -> FloatArray:
    """(q, 3) nearest-neighbour, first-tier and second-tier scores of each query.

    Every query is ranked as :func:`ranking` ranks it (the same order, ties by row), all queries
    at once: a weight grid (:func:`fit_weights`) costs a few array passes per grid point.
    """
    lab = np.asarray(labels)
    db = np.arange(len(lab)) if database is None else np.asarray(database, dtype=np.int64)
    q = np.asarray(queries, dtype=np.int64).reshape(-1)
    out = np.zeros((len(q), 3))
    if len(q) == 0:
        return out
    inside = np.isin(q, db)
    if not (inside.all() or not inside.any()):  # mixed: one query at a time
        for i, qi in enumerate(q):
            out[i] = query_hits(terms, rule, labels, [int(qi)], db)[0]
        return out
    s1 = rule.combine({t: np.asarray(terms[t])[np.ix_(q, db)] for t in rule.stage1_terms},
                      stage=1)
    s1 = np.where(db[None, :] == q[:, None], np.inf, s1)  # the query itself sorts last, dropped
    n = len(db) - int(inside.all())
    order = np.lexsort((np.broadcast_to(db, s1.shape), s1), axis=1)[:, :n]
    if rule.stage2_terms and rule.shortlist and n:
        top = order[:, : rule.shortlist]
        use = rule.stage1_terms + rule.stage2_terms
        s2 = rule.combine({t: np.take_along_axis(np.asarray(terms[t])[np.ix_(q, db)], top, 1)
                           for t in use}, stage=2)
        inside = stage2_groups(np.take_along_axis(s1, top, 1), rule.stage2_ratio)
        key = np.where(inside, s2, np.broadcast_to(np.arange(top.shape[1], dtype=np.float64),
                                                   top.shape))
        resort = np.lexsort((db[top], key, ~inside), axis=1)
        order = np.concatenate([np.take_along_axis(top, resort, 1), order[:, rule.shortlist:]],
                               axis=1)
    rel = lab[db[order]] == lab[q][:, None]
    k = rel.sum(axis=1)
    ok = np.flatnonzero(k > 0)
    if len(ok):
        cum = np.cumsum(rel, axis=1)
        out[ok, 0] = rel[ok, 0]
        out[ok, 1] = cum[ok, k[ok] - 1] / k[ok]
        out[ok, 2] = cum[ok, np.minimum(2 * k[ok], n) - 1] / k[ok]
    return out


def _query_hits_one_by_one(terms: Mapping[str, np.ndarray], rule: CombinationRule,
                           labels: Sequence[str], queries: Sequence[int],
                           database: np.ndarray | None = None) -> FloatArray:
    """:func:`query_hits` one :func:`ranking` per query (the reference it is tested against)."""
    lab = np.asarray(labels)
    db = np.arange(len(lab)) if database is None else np.asarray(database)
    out = np.zeros((len(queries), 3))
    for i, q in enumerate(queries):
        order = ranking(terms, rule, int(q), db)
        rel = lab[order] == lab[q]
        k = int(rel.sum())
        if k == 0:
            continue
        out[i] = (float(rel[0]), rel[:k].sum() / k, rel[: 2 * k].sum() / k)
    return out


def psb_scores(terms: Mapping[str, np.ndarray], rule: CombinationRule, labels: Sequence[str],
               queries: Sequence[int], database: np.ndarray | None = None) -> Scores:
    """Mean nearest neighbour, first and second tier of ``queries`` ranked against ``database``
    (every mesh by default); a query's class size is counted within the database."""
    h = query_hits(terms, rule, labels, queries, database)
    m = h.mean(axis=0) if len(h) else np.zeros(3)
    return Scores(float(m[0]), float(m[1]), float(m[2]), len(h))


@dataclass(frozen=True)
class Fit:
    """A fitted rule and its training objective."""

    rule: CombinationRule
    objective: float


def fit_weights(datasets: Sequence[tuple[Mapping[str, np.ndarray], Sequence[str],
                                         Sequence[int], np.ndarray]],
                signals: Sequence[str], *, grid: Sequence[float] = DEFAULT_GRID,
                shortlist: int = 10, stage2: Sequence[str] = STAGE2_TERMS) -> Fit:
    """The grid point of weights for ``signals`` that ranks the given queries best.

    Parameters
    ----------
    datasets : sequence of (terms, labels, queries, database)
        Each a development set: its distance matrices, labels, the query rows and the database
        rows they are ranked against. The objective is the mean over datasets of each one's
        :attr:`Scores.objective` (so a small real set counts as much as a large generated one).
        Scales are the medians over each set's database pairs, averaged over sets.
    signals : sequence of str
        The non-SH terms whose weights are searched.
    grid : sequence of float
        Values tried for each weight.
    stage2 : sequence of str
        The terms the rules add in stage 2 (:attr:`CombinationRule.stage2`).
    """
    stage2 = tuple(dict.fromkeys((*STAGE2_TERMS, *stage2)))
    scales: dict[str, float] = {}
    for t in ("sh", *signals):
        scales[t] = float(np.mean([median_scales({t: d[0][t]}, d[3])[t] for d in datasets]))
    best: tuple[float, float, int] | None = None
    best_rule = CombinationRule(weights={}, scales={"sh": scales["sh"]}, shortlist=0)
    for n, w in enumerate(itertools.product(grid, repeat=len(signals))):
        weights = {s: float(v) for s, v in zip(signals, w, strict=True) if v}
        has2 = any(s in stage2 for s in weights)
        rule = CombinationRule(weights=weights, scales={k: scales[k] for k in ("sh", *weights)},
                               shortlist=shortlist if has2 else 0, stage2=stage2)
        obj = float(np.mean([psb_scores(d[0], rule, d[1], d[2], d[3]).objective
                             for d in datasets]))
        key = (-obj, sum(w), n)
        if best is None or key < best:
            best, best_rule = key, rule
    assert best is not None
    return Fit(best_rule, -best[0])


@dataclass(frozen=True)
class FoldResult:
    """One held-out category: the rule fitted without it and its queries' scores."""

    category: str
    rule: CombinationRule
    hits: FloatArray  # (q, 3) per held-out query, over every dataset holding the category


def leave_one_category_out(datasets: Sequence[tuple[Mapping[str, np.ndarray], Sequence[str],
                                                    Sequence[int]]],
                           signals: Sequence[str], *, grid: Sequence[float] = DEFAULT_GRID,
                           shortlist: int = 10, score_on: int = 0,
                           stage2: Sequence[str] = STAGE2_TERMS
                           ) -> tuple[Scores, list[FoldResult]]:
    """Cross-validated scores of the rule over ``signals``.

    Parameters
    ----------
    datasets : sequence of (terms, labels, queries)
        Development sets (every mesh of a set is in its database).
    signals : sequence of str
    score_on : int
        Index of the dataset whose held-out queries are reported.
    stage2 : sequence of str
        As for :func:`fit_weights`.

    Returns
    -------
    Scores over the held-out queries of ``datasets[score_on]``, and the per-fold results.
    """
    cats = sorted({str(datasets[score_on][1][q]) for q in datasets[score_on][2]})
    folds, all_hits = [], []
    for c in cats:
        train = []
        for terms, labels, queries in datasets:
            lab = np.asarray(labels)
            keep = np.flatnonzero(lab != c)
            train.append((terms, labels, [q for q in queries if lab[q] != c], keep))
        fit = fit_weights([d for d in train if len(d[2])], signals, grid=grid,
                          shortlist=shortlist, stage2=stage2)
        terms, labels, queries = datasets[score_on]
        lab = np.asarray(labels)
        held = [q for q in queries if lab[q] == c]
        hits = query_hits(terms, fit.rule, labels, held)
        folds.append(FoldResult(c, fit.rule, readonly(hits)))
        all_hits.append(hits)
    h = np.concatenate(all_hits) if all_hits else np.zeros((0, 3))
    m = h.mean(axis=0) if len(h) else np.zeros(3)
    return Scores(float(m[0]), float(m[1]), float(m[2]), len(h)), folds


@dataclass(frozen=True)
class PlacementFold:
    """One held-out category of :func:`choose_stage2`: the rule chosen without it (weights and
    stage-2 placement) and its queries' scores."""

    category: str
    rule: CombinationRule
    objectives: tuple[float, ...]  # per (placement, ratio), on the other categories of every set
    hits: FloatArray


def choose_stage2(fit_sets: Sequence[tuple[Mapping[str, np.ndarray], Sequence[str],
                                           Sequence[int]]],
                  select_sets: Sequence[tuple[Mapping[str, np.ndarray], Sequence[str],
                                              Sequence[int]]],
                  signals: Sequence[str], placements: Sequence[Sequence[str]], *,
                  grid: Sequence[float] = DEFAULT_GRID, shortlist: int = 10, score_on: int = 0,
                  fits: dict[str, Fit] | None = None,
                  ratios: Sequence[float] = (float("inf"),)
                  ) -> tuple[Scores, list[PlacementFold]]:
    """Cross-validated scores of the rule whose stage-2 terms are chosen among ``placements``.

    For each category ``c`` of ``select_sets[score_on]``'s queries, with every mesh of ``c``
    left out of every set: the weights are :func:`fit_weights` on ``fit_sets`` (every term
    scored over every candidate, i.e. the full score), then each placement keeps those weights
    and scales and is scored by the mean :attr:`Scores.objective` over ``select_sets`` (which
    may hold sets the weights are not fitted on, e.g. generated families where size carries no
    class information); the best placement (ties: the first listed) scores ``c``'s queries.

    Parameters
    ----------
    fit_sets, select_sets : sequence of (terms, labels, queries)
    signals : sequence of str
        The non-SH terms whose weights are searched.
    placements : sequence of sequence of str
        Candidate :attr:`CombinationRule.stage2` values.
    fits : dict, optional
        A memo of the fitted weights by held-out category, shared between calls that differ
        only in ``score_on``.
    ratios : sequence of float
        Candidate :attr:`CombinationRule.stage2_ratio` values, each tried with every placement
        (placements outer, ratios inner; ties: the first listed). The default, ``inf`` alone,
        re-orders the whole shortlist.
    """
    memo: dict[str, Fit] = {} if fits is None else fits
    terms0, labels0, queries0 = select_sets[score_on]
    lab0 = np.asarray(labels0)
    cats = sorted({str(lab0[q]) for q in queries0})
    folds, all_hits = [], []
    in_fit = {str(v) for _, labels, _ in fit_sets for v in labels}
    for c in cats:
        key = c if c in in_fit else ""  # a category the fit sets lack: the fit on all of them
        if key not in memo:
            train = []
            for terms, labels, queries in fit_sets:
                lab = np.asarray(labels)
                train.append((terms, labels, [q for q in queries if lab[q] != c],
                              np.flatnonzero(lab != c)))
            memo[key] = fit_weights([d for d in train if len(d[2])], signals, grid=grid,
                                    shortlist=shortlist)
        base = memo[key].rule
        objectives = []
        rules = []
        for p, ratio in itertools.product(placements, ratios):
            st2 = tuple(dict.fromkeys((*STAGE2_TERMS, *p)))
            has2 = any(t in st2 for t in base.weights)
            rule = CombinationRule(weights=dict(base.weights), scales=dict(base.scales),
                                   shortlist=shortlist if has2 else 0, stage2=st2,
                                   stage2_ratio=ratio)
            obj = []
            for terms, labels, queries in select_sets:
                lab = np.asarray(labels)
                qs = [q for q in queries if lab[q] != c]
                if qs:
                    obj.append(psb_scores(terms, rule, labels, qs,
                                          np.flatnonzero(lab != c)).objective)
            objectives.append(float(np.mean(obj)) if obj else 0.0)
            rules.append(rule)
        best = int(np.argmax(objectives))  # the first of equal objectives
        held = [q for q in queries0 if lab0[q] == c]
        hits = query_hits(terms0, rules[best], labels0, held)
        folds.append(PlacementFold(c, rules[best], tuple(objectives), readonly(hits)))
        all_hits.append(hits)
    h = np.concatenate(all_hits) if all_hits else np.zeros((0, 3))
    m = h.mean(axis=0) if len(h) else np.zeros(3)
    return Scores(float(m[0]), float(m[1]), float(m[2]), len(h)), folds
