"""The one adaptation runner, used alike by the in-process pool and by Celery workers.

:func:`run_adaptation` runs a claimed job to its end, synchronously, in the calling thread:
rank the stored demos (or take the one asked for), load the candidates from the catalog, run the
pipeline through ``call`` (the worker pool from an API process, a time-limited call in this
process from a Celery worker), and write the outcome into the job row. Every exception becomes
a status and a stored problem in one place, :func:`outcome_of`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from graspcore.constants import MeshLimits
from graspcore.errors import GraspError
from service.catalog import demos as catalog
from service.catalog.index import VectorIndex
from service.catalog.records import Ranked
from service.jobs import compute, store
from service.jobs.requests import AdaptRequest
from service.jobs.status import JobStatus
from service.problems import Problem, from_grasp_error
from service.settings import Settings
from service.storage.db import Database

log = logging.getLogger("graspdb.service")


class Call(Protocol):
    """``call(fn, timeout=..., job=..., **kwargs)``: run one :mod:`service.jobs.compute` function
    within ``timeout`` seconds; a time-out raises the 504 ``timeout`` problem."""

    def __call__(self, fn: Callable[..., Any], /, *, timeout: float, job: str | None = None,
                 **kwargs: Any) -> Any: ...


class StageMetrics(Protocol):
    def observe_stages(self, seconds: dict[str, Any] | None) -> None: ...


@dataclass(frozen=True)
class Outcome:
    """How a job ended: its status, the problem when it is an error, whether it was written."""

    status: JobStatus
    problem: Problem | None = None
    written: bool = True


def outcome_of(exc: BaseException, job_id: str, *, timeout_errors: tuple[type[BaseException], ...]
               = ()) -> tuple[JobStatus, Problem]:
    """The status and the stored problem for the exception a job ended with."""
    if isinstance(exc, Problem):
        problem = exc
    elif isinstance(exc, GraspError):
        problem = from_grasp_error(exc)
    elif isinstance(exc, MemoryError):  # a Celery worker's own limit (the pool maps its own)
        problem = Problem("memory-limit", "the computation needed more memory than the worker "
                          "limit (GRASPDB_WORKER_MEMORY); try a smaller mesh")
    elif timeout_errors and isinstance(exc, timeout_errors):
        problem = Problem("timeout", "the computation took longer than its time limit")
    else:
        log.error("adaptation %s failed", job_id, exc_info=exc)
        problem = Problem("internal", "the adaptation failed unexpectedly; it was logged")
    problem.instance = f"/adaptations/{job_id}"
    problem.headers.setdefault("Location", problem.instance)
    return (JobStatus.TIMEOUT if problem.kind == "timeout" else JobStatus.ERROR), problem


def run_adaptation(
    *, job_id: str, data: bytes, fmt: str, request: AdaptRequest, settings: Settings,
    db: Database, index: Callable[[], VectorIndex], limits: MeshLimits, call: Call,
    attempt: int | None = None, metrics: StageMetrics | None = None,
    timeout_errors: tuple[type[BaseException], ...] = (),
) -> Outcome:
    """Run one claimed adaptation job and store its outcome (see the module docstring).

    ``index`` gives the descriptor index (called only when the request ranks demos);
    ``attempt`` fences a Celery delivery's writes (:func:`service.jobs.store.finish`).
    """
    t0 = time.perf_counter()
    try:
        cleaned = None
        if request.demo_id is not None:
            ranked = [Ranked(request.demo_id)]
        else:
            q = call(compute.query_descriptor, timeout=settings.cpu_timeout, job=job_id,
                     data=data, fmt=fmt, limits=limits)
            found = catalog.rank(db, index(), q.descriptor, request.k, request.category)
            ranked = [Ranked(c.demo_id, c.distance) for c in found]
            cleaned = (q.vertices, q.faces)
        candidates = catalog.load_candidates(db, ranked, demo_samples=settings.demo_samples)
        if not candidates:
            raise Problem("no-demos", request.no_demos_detail())
        out: compute.AdaptOutput = call(
            compute.adapt, timeout=settings.adapt_timeout, job=job_id, data=data, fmt=fmt,
            candidates=candidates, request=request, limits=limits,
            demo_samples=settings.demo_samples, cleaned=cleaned)
    except Exception as exc:  # noqa: BLE001  (one mapping of every failure to a status)
        status, problem = outcome_of(exc, job_id, timeout_errors=timeout_errors)
        written = store.finish(db, job_id, status=status, attempt=attempt, success=False,
                               error=problem.to_dict(), seconds=time.perf_counter() - t0)
        return Outcome(status, problem, written)
    if metrics is not None:
        metrics.observe_stages(out.result.get("seconds"))
    status = JobStatus.SUCCEEDED if out.success else JobStatus.FAILED
    used = next((c.demo for c in candidates if out.success and c.demo.demo_id == out.demo_id),
                None)
    written = store.finish(db, job_id, status=status, attempt=attempt, success=out.success,
                           demo_id=used.demo_id if used else None,
                           demo_hash=used.content_hash if used else None,
                           demo_name=used.name if used else None, result=out.result,
                           seconds=time.perf_counter() - t0)
    return Outcome(status, None, written)
