"""The combined two-stage ranking and the novelty check over the stored demos (issue 20).

* :class:`RetrievalTable`: every stored demo's :class:`~graspcore.rerank.RetrievalFeatures`
  (SH descriptor, shape statistics, silhouettes) in memory, in
  :func:`graspcore.rerank.stack_features` column arrays keyed by demo id (10k demos ~ 38 MB),
  kept in step with the database by the catalog version, like
  :class:`~service.catalog.index.MemoryIndex`;
* :func:`retrieve`: rank the stored demos for a query with ``combined`` (stage 1 SH over every
  demo in memory, or over pgvector's SH shortlist of ``prefilter`` demos; stage 2 adds the size
  and silhouette terms for the best 10) or ``sh`` (the descriptor index's order), and assess the
  novelty of the combined ranking's best demo (:class:`graspcore.novelty.LocalNoveltyRule` with
  the library's own conformal threshold, :func:`calibration`);
* :func:`assess_demo`: the novelty of a query against one given demo (``demo_id`` forced);
* :func:`rank_library`: the same ranking and novelty over meshes held in memory (the CLI's
  ``--library``).

See docs/retrieval.md for the rule and how its weights and threshold were chosen.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from graspcore import novelty as gnovelty
from graspcore.errors import GraspError
from graspcore.rerank import (
    DEFAULT_RULE,
    SH_ONLY,
    RankedCandidate,
    RetrievalFeatures,
    rank,
    stack_features,
)
from service.catalog.features import (
    descriptor_version,
    retrieval_features_from_bytes,
    retrieval_version,
)

if TYPE_CHECKING:  # the database parts and the response models are imported where used:
    # rank_library (the CLI's --library ranking) needs neither SQLAlchemy nor pydantic
    from service.catalog.index import VectorIndex
    from service.schemas import CandidatePublic, NoveltyPublic, RetrievalMode
    from service.storage.db import Database

log = logging.getLogger("graspdb.service")


@dataclass(frozen=True)
class _Snapshot:
    """Immutable column arrays of the table at one moment (readers never see a half update)."""

    ids: tuple[int, ...]
    categories: np.ndarray  # (n,) object
    arrays: dict[str, np.ndarray]
    row: dict[int, int]
    memo: dict[Any, Any] = field(default_factory=dict)  # neighbours, calibrations
    lock: threading.Lock = field(default_factory=threading.Lock)
    calibrating: threading.Lock = field(default_factory=threading.Lock)  # one at a time


class RetrievalTable:
    """Every stored demo's retrieval features in memory (see the module docstring).

    Only demos whose descriptor and retrieval features are of the installed graspcore's
    versions are held; :func:`service.catalog.demos.refresh_stale` recomputes the others at
    startup.
    """

    def __init__(self, db: Database) -> None:
        self.db = db
        self._features: dict[int, tuple[str, RetrievalFeatures]] = {}
        self._snapshot: _Snapshot | None = None
        self._lock = threading.Lock()
        self.catalog: str | None = None

    @classmethod
    def load(cls, db: Database) -> RetrievalTable:
        """A table holding every current demo of ``db``."""
        from service.storage import repository as repo

        table = cls(db)
        with db.read_session() as s:
            table.catalog = repo.catalog_version(s)
            table._add_rows(repo.retrieval_rows(s, descriptor_version=descriptor_version(),
                                                retrieval_version=retrieval_version()))
        return table

    def _add_rows(self, rows: list[tuple[int, str, bytes, bytes, bytes]]) -> None:
        for demo_id, category, sh, stats, sil in rows:
            try:
                self.add(demo_id, category, retrieval_features_from_bytes(sh, stats, sil))
            except GraspError as exc:  # a blob of the wrong length: leave the demo out, loudly
                log.warning("demo %d: retrieval features unusable (%s)", demo_id, exc)

    def add(self, demo_id: int, category: str, features: RetrievalFeatures) -> None:
        with self._lock:
            self._features[int(demo_id)] = (category, features)
            self._snapshot = None

    def remove(self, demo_id: int) -> None:
        with self._lock:
            if self._features.pop(int(demo_id), None) is not None:
                self._snapshot = None

    def ids(self) -> set[int]:
        with self._lock:
            return set(self._features)

    def sync(self) -> None:
        """Catch up with demos other processes stored, deleted or recomputed (one
        primary-key read when nothing changed)."""
        from service.storage import repository as repo

        with self.db.read_session() as s:
            version = repo.catalog_version(s)
            if version == self.catalog:
                return
            stored = repo.retrieval_ids(s, descriptor_version=descriptor_version(),
                                        retrieval_version=retrieval_version())
            held = self.ids()
            for demo_id in held - stored:
                self.remove(demo_id)
            missing = sorted(stored - held)
            for start in range(0, len(missing), 500):
                self._add_rows(repo.retrieval_rows(
                    s, descriptor_version=descriptor_version(),
                    retrieval_version=retrieval_version(), ids=missing[start:start + 500]))
        self.catalog = version

    def snapshot(self) -> _Snapshot:
        """The current column arrays (rebuilt after a change, then shared by every query)."""
        with self._lock:
            if self._snapshot is None:
                ids = tuple(sorted(self._features))
                feats = [self._features[i][1] for i in ids]
                self._snapshot = _Snapshot(
                    ids=ids, categories=np.array([self._features[i][0] for i in ids],
                                                 dtype=object),
                    arrays=stack_features(feats), row={i: r for r, i in enumerate(ids)})
            return self._snapshot

    def features(self, demo_id: int) -> RetrievalFeatures | None:
        with self._lock:
            got = self._features.get(int(demo_id))
        return None if got is None else got[1]

    def __len__(self) -> int:
        with self._lock:
            return len(self._features)


def _row_features(snap: _Snapshot, r: int) -> RetrievalFeatures:
    a = snap.arrays
    return RetrievalFeatures(sh=a["sh"][r], stats=a["stats"][r], silhouettes=a["silhouettes"][r])


def _neighbours(snap: _Snapshot) -> gnovelty.Neighbours:
    """Each stored row's best two other rows by the combined ranking, memoised per snapshot
    (a new snapshot after every change: a demo added or deleted)."""
    with snap.lock:
        got = snap.memo.get("neighbours")
        if got is None:
            got = snap.memo["neighbours"] = gnovelty.ranked_neighbours(snap.arrays, DEFAULT_RULE)
    return got


def neighbour_radius(snap: _Snapshot, demo_id: int) -> float:
    """The combined score from a stored demo to its nearest *other* stored demo (cached per
    snapshot; ``inf`` when it is alone): :func:`graspcore.novelty.neighbour_radius` over the
    table."""
    best = _neighbours(snap)(snap.row[demo_id])
    return best[0][1] if best else float("inf")


def calibration(snap: _Snapshot, alpha: float = gnovelty.NOVELTY_ALPHA
                ) -> gnovelty.LibraryCalibration:
    """The library's own novelty threshold (:func:`graspcore.novelty.calibrate_library`):
    conformal at ``alpha`` over the leave-one-out scores of its demos that have a category
    fellow, or the fixed :data:`graspcore.novelty.DEFAULT_LOCAL_NOVELTY` threshold when fewer
    than :func:`graspcore.novelty.min_calibration` of them exist.

    Computed at the first novelty check after the library changed (never by ``POST /demos``)
    and then shared by every query of that snapshot: two rankings for each of at most
    :data:`graspcore.novelty.CALIBRATION_LIMIT` demos (bench/retrieval.py times it).
    """
    key = ("calibration", float(alpha))
    got = snap.memo.get(key)
    if got is not None:
        return got
    with snap.calibrating:  # concurrent first queries wait for one computation
        got = snap.memo.get(key)
        if got is not None:
            return got
        got = gnovelty.calibrate_library(list(snap.categories), _neighbours(snap), alpha=alpha)
        snap.memo[key] = got
        log.info("novelty threshold %.3f (%s, alpha %g, %d of %d demos)", got.threshold,
                 got.method, got.alpha, got.n, got.demos)
    return got


def _novelty(snap: _Snapshot, query: RetrievalFeatures, demo_id: int, score: float,
             alpha: float = gnovelty.NOVELTY_ALPHA) -> NoveltyPublic:
    """The local novelty of ``query`` whose combined score to stored ``demo_id`` is ``score``,
    against the library's calibrated threshold; the global rule (fixed threshold) when the
    demo has no other demo to measure its neighbourhood by."""
    from service.schemas import NoveltyPublic

    return NoveltyPublic(**_novelty_fields(snap, query, demo_id, score, alpha))


def _novelty_fields(snap: _Snapshot, query: RetrievalFeatures, demo_id: int, score: float,
                    alpha: float = gnovelty.NOVELTY_ALPHA) -> dict[str, Any]:
    """:func:`_novelty`'s fields as plain Python values (``NoveltyPublic``'s JSON form)."""
    # the calibration first: it ranks its demos in fixed blocks on a fresh snapshot, so every
    # neighbour score is a function of the snapshot alone (graspcore.novelty.RankedNeighbours)
    cal = calibration(snap, alpha) if len(snap.ids) >= 2 else None
    radius = neighbour_radius(snap, demo_id)
    rule: Literal["local", "global"]
    if np.isfinite(radius) and cal is not None:
        n = gnovelty.LocalNoveltyRule(
            cal.threshold, gnovelty.DEFAULT_LOCAL_NOVELTY.radius_weight).assess(score, radius)
        rule = "local"
    else:
        n = gnovelty.assess(query, _row_features(snap, snap.row[demo_id]),
                            gnovelty.DEFAULT_NOVELTY)
        cal = gnovelty.LibraryCalibration(n.threshold, "fixed", alpha, 0, 0, len(snap.ids))
        rule = "global"
    return {"score": float(n.score), "threshold": float(n.threshold), "novel": bool(n.novel),
            "rule": rule, "demo_id": demo_id,
            "terms": {str(k): float(v) for k, v in n.terms.items()},
            "calibration": cal.to_json()}


@dataclass(frozen=True)
class Retrieval:
    """A ranking of stored demos for one query, with the novelty of its best candidate."""

    mode: RetrievalMode
    candidates: list[CandidatePublic]
    novelty: NoveltyPublic | None

    def to_json(self) -> dict[str, Any]:
        """The members added to an adaptation's result (``retrieval``, ``candidates``,
        ``novelty``)."""
        return {"retrieval": self.mode,
                "candidates": [c.model_dump(mode="json") for c in self.candidates],
                "novelty": None if self.novelty is None else self.novelty.model_dump(mode="json")}


def _combined(snap: _Snapshot, index: VectorIndex, query: RetrievalFeatures, descriptor: bytes,
              k: int, category: str | None, prefilter: int) -> list[RankedCandidate]:
    """The combined ranking: over every held demo when the index is the in-memory one, else
    over the SH shortlist of ``prefilter`` demos the (pgvector) index returns."""
    from service.catalog.index import MemoryIndex

    if isinstance(index, MemoryIndex):
        if category is None:
            rows = None
        else:
            rows = np.flatnonzero(snap.categories == category)
        sh = None
    else:
        hits = [(i, d) for i, d in index.query(descriptor, max(prefilter, k), category=category)
                if i in snap.row]
        rows = np.array([snap.row[i] for i, _ in hits], dtype=np.int64)
        sh = np.array([d for _, d in hits], dtype=np.float64)
    if rows is None:
        ids, arrays = list(snap.ids), snap.arrays
    else:
        ids = [snap.ids[r] for r in rows]
        arrays = {name: a[rows] for name, a in snap.arrays.items()}
    if not ids:
        return []
    return list(rank(query, ids, arrays, DEFAULT_RULE, k=k, sh=sh).candidates)


def _named(db: Database, ids: list[int]) -> dict[int, Any]:
    from sqlalchemy import select

    from service.storage.models import Demo

    if not ids:
        return {}
    with db.read_session() as s:
        rows = s.execute(select(Demo.id, Demo.name, Demo.category).where(Demo.id.in_(ids))).all()
    return {r.id: r for r in rows}


def _public(c: RankedCandidate, info: Any) -> CandidatePublic:
    from service.schemas import CandidatePublic

    return CandidatePublic(demo_id=int(c.id), name=info.name, category=info.category,
                           distance=float(c.terms["sh"]), score=c.score,
                           stage1_score=c.stage1_score, stage2_score=c.stage2_score,
                           terms=dict(c.terms))


def retrieve(db: Database, index: VectorIndex, table: RetrievalTable, *, descriptor: bytes,
             features: RetrievalFeatures | None, k: int, category: str | None = None,
             mode: RetrievalMode = "combined", prefilter: int = 200,
             alpha: float = gnovelty.NOVELTY_ALPHA) -> Retrieval:
    """The ``k`` stored demos most like a query (optionally of one category), ranked by
    ``mode``, with the novelty of the combined ranking's best candidate.

    Parameters
    ----------
    descriptor : bytes
        The query's SH descriptor (float32 bytes; the vector index's query).
    features : RetrievalFeatures or None
        The query's retrieval features; None ranks by ``sh`` and leaves the novelty out.
    mode : ``combined`` or ``sh``
        ``sh`` keeps the descriptor index's order (the novelty is still the combined
        ranking's: its threshold was calibrated for it).
    prefilter : int
        With pgvector, the SH shortlist the combined ranking re-ranks.
    alpha : float
        The false-novel rate of the library's conformal novelty threshold (:func:`calibration`).
    """
    from service.catalog.demos import rank as rank_sh

    index.sync()
    if features is None:
        return Retrieval("sh", _with_sh_scores(rank_sh(db, index, descriptor, k, category)),
                         None)
    table.sync()
    snap = table.snapshot()
    ranked = _combined(snap, index, features, descriptor, k, category, prefilter)
    novelty = (_novelty(snap, features, int(ranked[0].id), ranked[0].score, alpha)
               if ranked else None)
    if mode == "sh":
        return Retrieval("sh", _with_sh_scores(rank_sh(db, index, descriptor, k, category)),
                         novelty)
    info = _named(db, [int(c.id) for c in ranked])
    return Retrieval("combined", [_public(c, info[int(c.id)]) for c in ranked
                                  if int(c.id) in info], novelty)


def _with_sh_scores(found: list[CandidatePublic]) -> list[CandidatePublic]:
    return [c.model_copy(update={"score": c.distance, "stage1_score": c.distance,
                                 "stage2_score": None, "terms": {"sh": c.distance}})
            for c in found]


def assess_demo(table: RetrievalTable, features: RetrievalFeatures, demo_id: int,
                alpha: float = gnovelty.NOVELTY_ALPHA) -> NoveltyPublic | None:
    """The novelty of a query against one stored demo (``POST /adapt`` with ``demo_id``):
    the local rule with the query's combined score to that demo; None when the demo holds no
    current retrieval features."""
    table.sync()
    snap = table.snapshot()
    r = snap.row.get(int(demo_id))
    if r is None:
        return None
    one = {name: a[r:r + 1] for name, a in snap.arrays.items()}
    score = rank(features, [int(demo_id)], one, DEFAULT_RULE).candidates[0].score
    return _novelty(snap, features, int(demo_id), score, alpha)


def library_novelty(query: RetrievalFeatures, ids: list[Any], arrays: dict[str, np.ndarray],
                    best: RankedCandidate, categories: list[str] | None = None
                    ) -> dict[str, Any]:
    """The novelty of ``query`` against a library held in column arrays (``graspdb retrieve /
    adapt --library``), measured as :func:`retrieve` does: ``NoveltyPublic``'s JSON form
    with ``demo_id`` None, as a plain dict (the command line imports no pydantic for it);
    without ``categories`` (one per row) nothing is known to have a category fellow, so the
    threshold is the fixed one."""
    cats = [f"?{i}" for i in range(len(ids))] if categories is None else list(categories)
    snap = _Snapshot(ids=tuple(range(len(ids))), categories=np.array(cats, dtype=object),
                     arrays=arrays, row={i: i for i in range(len(ids))})
    return {**_novelty_fields(snap, query, ids.index(best.id), best.score), "demo_id": None}


def rank_library(query: RetrievalFeatures, features: list[RetrievalFeatures], k: int | None,
                 mode: RetrievalMode = "combined", categories: list[str] | None = None
                 ) -> tuple[list[RankedCandidate], dict[str, Any] | None]:
    """Rank meshes held in memory (a library folder: ``graspdb retrieve / adapt --library``)
    as :func:`retrieve` ranks stored demos; candidate ids are positions in ``features``.

    ``sh`` ranks by SH distance alone (:data:`graspcore.rerank.SH_ONLY`); the novelty is the
    combined ranking's in both modes; its threshold is the library's conformal one when
    ``categories`` are given (:func:`calibration`), else the fixed one.
    """
    if not features:
        return [], None
    ids = list(range(len(features)))
    arrays = stack_features(features)
    combined = list(rank(query, ids, arrays, DEFAULT_RULE, k=k).candidates)
    novelty = library_novelty(query, ids, arrays, combined[0], categories)
    if mode == "sh":
        return list(rank(query, ids, arrays, SH_ONLY, k=k).candidates), novelty
    return combined, novelty
