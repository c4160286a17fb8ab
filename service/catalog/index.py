"""The descriptor index: one :class:`VectorIndex` protocol, two exact-interface implementations.

* :class:`MemoryIndex`: graspcore's brute-force :class:`~graspcore.retrieval.DemoIndex` in
  this process's memory, behind a lock, brought up to date with the database by :meth:`sync`
  (demos another process stored are found too);
* :class:`service.storage.pgvector.PgVectorIndex`: pgvector's HNSW index in PostgreSQL (every
  process sees the same index; :meth:`sync` has nothing to do).

Both filter by category themselves, so callers never ask which one they hold.
:func:`open_index` picks one for the settings.
"""

from __future__ import annotations

import logging
import threading
from typing import Protocol, runtime_checkable

import numpy as np

from graspcore.retrieval import DemoIndex
from service.catalog.features import descriptor_version
from service.settings import Settings
from service.storage import repository as repo
from service.storage.db import Database
from service.storage.pgvector import pg_index

log = logging.getLogger("graspdb.service")


@runtime_checkable
class VectorIndex(Protocol):
    """The k nearest stored descriptors of a query descriptor (float32 bytes)."""

    def add(self, demo_id: int, vector: bytes, category: str) -> None:
        """Index (or re-index) one demo's descriptor."""

    def remove(self, demo_id: int) -> None:
        """Forget one demo (no error when it is not indexed)."""

    def query(self, vector: bytes, k: int, category: str | None = None
              ) -> list[tuple[int, float]]:
        """The ``k`` nearest (demo id, L2 distance), nearest first, optionally of one
        category."""
        ...

    def sync(self) -> None:
        """Catch up with demos other processes stored or deleted since the last call."""

    def __len__(self) -> int:
        """Searchable demos."""
        ...


class MemoryIndex:
    """The exact in-memory index over the demos of ``db`` (see the module docstring)."""

    def __init__(self, db: Database, version: str | None = None) -> None:
        self.db = db
        self.version = version or descriptor_version()
        self._index = DemoIndex()
        self._categories: dict[int, str] = {}
        self._lock = threading.Lock()
        self.catalog: str | None = None  # repository.catalog_version this index reflects

    @classmethod
    def load(cls, db: Database, version: str | None = None) -> MemoryIndex:
        """An index holding every current-version descriptor stored in ``db``."""
        index = cls(db, version)
        with db.read_session() as s:
            index.catalog = repo.catalog_version(s)  # first: a change after it syncs again
            for demo_id, vector, category in repo.descriptors(s, version=index.version):
                index.add(demo_id, vector, category)
        return index

    def ids(self) -> set[int]:
        with self._lock:
            return {int(i) for i in self._index.ids}

    def add(self, demo_id: int, vector: bytes, category: str) -> None:
        with self._lock:
            self._index.add(demo_id, np.frombuffer(vector, dtype="<f4"), replace=True)
            self._categories[demo_id] = category

    def remove(self, demo_id: int) -> None:
        with self._lock:
            if demo_id in self._index:
                self._index.remove(demo_id)
            self._categories.pop(demo_id, None)

    def query(self, vector: bytes, k: int, category: str | None = None
              ) -> list[tuple[int, float]]:
        with self._lock:
            if len(self._index) == 0:
                return []
            q = np.frombuffer(vector, dtype="<f4")
            hits = self._index.query(q, len(self._index) if category else k)
            ranked = [(int(i), float(d)) for i, d in hits
                      if category is None or self._categories.get(int(i)) == category]
        return ranked[:k]

    def sync(self) -> None:
        """Bring the index up to date when another process (a sibling ``--workers`` process,
        ``graspdb demo add --db``) changed the stored demos.

        One primary-key read when nothing changed; otherwise only the demos added or removed
        since are read.
        """
        with self.db.read_session() as s:
            version = repo.catalog_version(s)
            if version == self.catalog:
                return
            stored = repo.descriptor_ids(s, version=self.version)
            held = self.ids()
            for demo_id in held - stored:
                self.remove(demo_id)
            missing = sorted(stored - held)
            for start in range(0, len(missing), 500):
                for demo_id, vector, category in repo.descriptors(
                        s, version=self.version, ids=missing[start:start + 500]):
                    self.add(demo_id, vector, category)
        self.catalog = version
        log.info("descriptor index synced with the database: %d demos", len(self))

    def __len__(self) -> int:
        return len(self._index)


def open_index(db: Database, settings: Settings) -> VectorIndex:
    """pgvector's HNSW index on PostgreSQL when present (``vector_index = "auto"``), else
    the exact in-memory index loaded from ``db``."""
    if settings.vector_index == "auto":
        pg = pg_index(db, descriptor_version(), ef_search=settings.hnsw_ef_search)
        if pg is not None:
            return pg
    return MemoryIndex.load(db)
