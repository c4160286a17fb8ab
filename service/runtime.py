"""What the lifespan owns: settings, database, worker pool, descriptor index, background jobs."""

from __future__ import annotations

import asyncio
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from graspcore.constants import MeshLimits
from service.catalog.index import VectorIndex, open_index
from service.catalog.retrieval import RetrievalTable
from service.jobs.pool import WorkerPool
from service.problems import Problem
from service.settings import Settings
from service.storage.db import Database

if TYPE_CHECKING:
    from celery import Celery

    from service.api.observability import Metrics

log = logging.getLogger("graspdb.service")


def mesh_limits(settings: Settings) -> MeshLimits:
    """The mesh intake limits the settings choose."""
    return MeshLimits(max_faces=settings.max_faces, max_vertices=settings.max_vertices,
                      max_bytes=settings.max_upload_bytes)


@dataclass
class Runtime:
    settings: Settings
    db: Database
    pool: WorkerPool
    index: VectorIndex | None = None
    retrieval: RetrievalTable | None = None
    """The demos' retrieval features in memory (the combined ranking, the novelty check)."""
    ready: bool = False
    broker: Celery | None = None
    """The Celery app when ``settings.broker_url`` is set (:mod:`service.jobs.broker`)."""
    jobs: set[asyncio.Task[Any]] = field(default_factory=set)
    job_threads: ThreadPoolExecutor | None = None
    """Threads the in-process adaptation jobs run in (one per admitted job at most)."""
    metrics: Metrics | None = None
    """The application's Prometheus metrics when installed (:mod:`service.api.observability`)."""
    write_pool: WorkerPool | None = None
    """The demo writes' own worker pool (``write_pool_size``; None: they share :attr:`pool`)."""

    @property
    def writes(self) -> WorkerPool:
        """The pool demo writes run in: their own lane, so an adaptation flood (which gets
        503 from :attr:`pool`'s queue bound) never queues ahead of them."""
        return self.write_pool or self.pool

    @property
    def limits(self) -> MeshLimits:
        return mesh_limits(self.settings)

    def load_index(self) -> None:
        self.index = open_index(self.db, self.settings)
        self.retrieval = RetrievalTable.load(self.db)

    def require_retrieval(self) -> RetrievalTable:
        """The retrieval table (503 ``not-ready`` before startup loaded it)."""
        if self.retrieval is None:
            raise Problem("not-ready", "the retrieval features are not loaded")
        return self.retrieval

    def require_index(self) -> VectorIndex:
        """The descriptor index (503 ``not-ready`` before startup loaded it)."""
        if self.index is None:
            raise Problem("not-ready", "the descriptor index is not loaded")
        return self.index
