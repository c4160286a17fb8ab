"""What the lifespan owns: settings, database, worker pool, descriptor index, background jobs."""

from __future__ import annotations

import asyncio
import logging
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service import repository as repo
from service import tasks
from service.db import Database
from service.settings import Settings
from service.vector_index import PgVectorIndex, pg_index
from service.workers import WorkerPool

log = logging.getLogger("graspdb.service")


class Index:
    """The in-memory descriptor index (graspcore.retrieval.DemoIndex) behind a lock."""

    def __init__(self) -> None:
        from graspcore.retrieval import DemoIndex

        self._index = DemoIndex()
        self._lock = threading.Lock()
        self.catalog: str | None = None  # repository.catalog_version this index reflects

    def ids(self) -> set[int]:
        with self._lock:
            return {int(i) for i in self._index.ids}

    def add(self, demo_id: int, vector: bytes) -> None:
        with self._lock:
            self._index.add(demo_id, np.frombuffer(vector, dtype="<f4"), replace=True)

    def remove(self, demo_id: int) -> None:
        with self._lock:
            if demo_id in self._index:
                self._index.remove(demo_id)

    def query(self, vector: bytes, k: int) -> list[tuple[int, float]]:
        with self._lock:
            if len(self._index) == 0:
                return []
            return [(int(i), float(d)) for i, d in
                    self._index.query(np.frombuffer(vector, dtype="<f4"), k)]

    def __len__(self) -> int:
        return len(self._index)


def retrieval_available() -> bool:
    try:
        import graspcore.descriptor  # noqa: F401
        import graspcore.retrieval  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass
class Runtime:
    settings: Settings
    db: Database
    pool: WorkerPool
    index: Index | PgVectorIndex | None = None
    ready: bool = False
    broker: Any = None  # a Celery app when settings.broker_url is set (service.distributed)
    jobs: set[asyncio.Task[Any]] = field(default_factory=set)
    metrics: Any = None  # service.observability.Metrics when installed

    @property
    def limits(self) -> dict[str, int]:
        s = self.settings
        return {"max_faces": s.max_faces, "max_vertices": s.max_vertices,
                "max_bytes": s.max_upload_bytes}

    def load_index(self) -> None:
        if not retrieval_available():
            log.warning("graspcore.descriptor/retrieval missing: POST /retrieve and /adapt are off")
            self.index = None
            return
        if self.settings.vector_index == "auto":  # pgvector's HNSW on PostgreSQL when present
            pg = pg_index(self.db, tasks.descriptor_version(),
                          ef_search=self.settings.hnsw_ef_search)
            if pg is not None:
                self.index = pg
                return
        index = Index()
        with self.db.read_session() as s:
            index.catalog = repo.catalog_version(s)  # first: a change after it syncs again
            for demo_id, vector in repo.descriptors(s, version=tasks.descriptor_version()):
                index.add(demo_id, vector)
        self.index = index

    def sync_index(self) -> None:
        """Bring the in-memory index up to date with the database when another process (a
        sibling ``--workers`` process, ``graspdb demo add --db``) changed the stored demos.

        One primary-key read when nothing changed; otherwise only the demos added or removed
        since are read. (pgvector's index lives in the database and needs nothing.)
        """
        index = self.index
        if not isinstance(index, Index):
            return
        with self.db.read_session() as s:
            version = repo.catalog_version(s)
            if version == index.catalog:
                return
            stored = repo.descriptor_ids(s, version=tasks.descriptor_version())
            held = index.ids()
            for demo_id in held - stored:
                index.remove(demo_id)
            missing = sorted(stored - held)
            for start in range(0, len(missing), 500):
                for demo_id, vector in repo.descriptors(s, version=tasks.descriptor_version(),
                                                        ids=missing[start:start + 500]):
                    index.add(demo_id, vector)
        index.catalog = version
        log.info("descriptor index synced with the database: %d demos", len(index))
