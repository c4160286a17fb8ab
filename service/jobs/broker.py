"""Adaptation jobs on Celery workers (Redis broker): API nodes and worker nodes scale apart.

With ``GRASPDB_BROKER_URL`` set, ``POST /adapt`` stores the job row (status ``queued``) in the
service database and sends only its id to the queue; a ``graspdb worker`` process on any
machine that reaches the database and the broker takes it, runs the same runner as the
in-process pool (:func:`service.jobs.runner.run_adaptation`), and writes stage, progress and the
result into that row. The database is the job's only state (Celery keeps no result backend),
so every API node answers ``GET /jobs/{id}`` alike and a job outlives a restart of the API node
that took it. This module imports no web framework.

No job is lost or stuck:

* messages are acknowledged only after the job's outcome is committed (``acks_late``); a worker
  child killed mid-job makes Celery requeue the message at once (``reject_on_worker_lost``), a
  whole worker killed leaves it unacknowledged in Redis, where another worker restores it after
  ``visibility_timeout`` seconds;
* every delivery counts an attempt in the row; a job whose worker died ``task_retries + 1`` times
  is marked ``error`` instead of being run again (a job that kills its worker cannot loop);
* a job still unfinished ``job_deadline`` seconds after it was created (the broker lost it,
  e.g. a Redis restart without persistence) is marked ``error`` when it is next read;
* a worker that froze (not died) past ``visibility_timeout`` while another took its job over
  writes nothing when it wakes: each delivery's attempt number is a fencing token, and stage,
  progress and the outcome are written only by the delivery that claimed the row last, before
  the row is finished.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from celery import Celery
from celery.exceptions import SoftTimeLimitExceeded

from service.catalog.index import VectorIndex, open_index
from service.catalog.retrieval import RetrievalTable
from service.jobs import progress, store
from service.jobs.pool import GRACE_SECONDS, TaskTimeout, call_with_limit, limit_memory
from service.jobs.requests import SimulateRequest
from service.jobs.runner import run_adaptation, run_simulation
from service.jobs.status import JobStatus
from service.problems import Problem
from service.runtime import mesh_limits
from service.settings import Settings, get_settings
from service.storage.db import Database

log = logging.getLogger("graspdb.service")
TASK = "graspdb.adapt"
__all__ = ["enqueue", "execute", "make_celery", "worker_argv"]


def make_celery(settings: Settings) -> Celery:
    """The Celery application for ``settings`` (both the API side and ``graspdb worker``)."""
    if not settings.broker_url:
        raise ValueError("broker_url is empty: set GRASPDB_BROKER_URL (e.g. redis://host:6379/0)")
    # the longest job: an adaptation with simulate_rank=N and simulate=N (Settings.longest_job)
    hard_limit = settings.longest_job + GRACE_SECONDS + 10.0
    app = Celery("graspdb", broker=settings.broker_url, set_as_current=False)
    app.conf.update(
        task_default_queue=settings.broker_queue,
        task_acks_late=True,  # ack after the outcome is committed
        task_reject_on_worker_lost=True,  # a killed child -> requeue, not a silent ack
        task_acks_on_failure_or_timeout=True,
        worker_prefetch_multiplier=1,  # one job per free process: idle workers take the next one
        task_time_limit=hard_limit,  # the runner's own SIGALRM limits fire first
        task_ignore_result=True,  # the service database holds the outcome
        broker_transport_options={
            "visibility_timeout": settings.visibility_timeout,
            # sweep for messages of dead workers every interval (kombu's default is 10 s x 10)
            "unacked_restore_interval": max(1.0, min(10.0, settings.visibility_timeout / 4)),
            "unacked_restore_throttle": 1,
        },
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
        worker_send_task_events=False,
        task_serializer="json",
        accept_content=["json"],
    )
    app.task(name=TASK, bind=True)(_run_task)
    from celery.signals import worker_process_init

    memory_mb = settings.worker_memory

    def _limit(**_: Any) -> None:  # each prefork child, as the in-process pool's workers
        limit_memory(memory_mb)

    worker_process_init.connect(_limit, weak=False)
    return app


# -- worker side ----------------------------------------------------------------------------------
_databases: dict[tuple[int, str], Database] = {}


def _database(url: str) -> Database:
    """One engine per worker process (created after the fork, never shared across it)."""
    key = (os.getpid(), url)
    if key not in _databases:
        _databases[key] = Database(url)
    return _databases[key]


_tables: dict[tuple[int, str], RetrievalTable] = {}


def _retrieval_table(db: Database) -> RetrievalTable:
    """This worker process's retrieval table for ``db`` (loaded once, then synced by the
    ranking like the API's)."""
    key = (os.getpid(), db.url)
    table = _tables.get(key)
    if table is None:
        table = _tables[key] = RetrievalTable.load(db)
    return table


def _call_here(fn: Any, /, *, timeout: float, job: str | None = None, **kwargs: Any) -> Any:
    """The runner's ``call`` in a Celery worker: this process, under the same time limit."""
    try:
        return call_with_limit(fn, kwargs, timeout, job)
    except TaskTimeout:
        raise Problem("timeout", f"the computation took longer than {timeout:g} s") from None


def execute(settings: Settings, db: Database, adaptation_id: str) -> str | None:
    """Run one stored adaptation job (or simulation job: the row's ``kind``) to its end in
    this process.

    Returns its final status, or None when this delivery wrote no outcome (nothing to run, or
    a later delivery took the job over).
    """
    claimed = store.claim(db, adaptation_id, settings.task_retries + 1)
    if claimed is None:
        return None
    progress.install(store.RowProgress(db, claimed.attempt))  # reports go to the row

    def index() -> VectorIndex:  # pgvector: a handle on the database; else this node's copy
        return open_index(db, settings)

    if isinstance(claimed.request, SimulateRequest):  # POST /simulate: the same task and row
        outcome = run_simulation(
            job_id=adaptation_id, data=claimed.data, fmt=claimed.fmt, request=claimed.request,
            settings=settings, db=db, limits=mesh_limits(settings), call=_call_here,
            attempt=claimed.attempt, timeout_errors=(SoftTimeLimitExceeded,))
        return outcome.status.value if outcome.written else None
    outcome = run_adaptation(
        job_id=adaptation_id, data=claimed.data, fmt=claimed.fmt, request=claimed.request,
        settings=settings, db=db, index=index, limits=mesh_limits(settings), call=_call_here,
        attempt=claimed.attempt, timeout_errors=(SoftTimeLimitExceeded,),
        retrieval=lambda: _retrieval_table(db))
    return outcome.status.value if outcome.written else None


def _run_task(task: Any, adaptation_id: str) -> str | None:
    settings = get_settings()
    return execute(settings, _database(settings.database_url), adaptation_id)


def worker_argv(settings: Settings, *, concurrency: int, hostname: str | None = None,
                loglevel: str = "INFO") -> list[str]:
    """The ``celery worker`` arguments ``graspdb worker`` runs with."""
    argv = ["worker", f"--concurrency={concurrency}", "--pool=prefork",
            f"--queues={settings.broker_queue}", f"--loglevel={loglevel}",
            "--without-gossip", "--without-mingle", "--prefetch-multiplier=1"]
    if hostname:
        argv.append(f"--hostname={hostname}")
    return argv


# -- API side -------------------------------------------------------------------------------------
def enqueue(broker: Celery, adaptation_id: str) -> None:
    """Send one job id to the workers' queue (raises when the broker does not answer)."""
    broker.send_task(TASK, args=[adaptation_id], retry=True,
                     retry_policy={"max_retries": 2, "interval_start": 0.2, "interval_step": 0.5})


def refuse(db: Database, settings: Settings, adaptation_id: str, exc: Exception) -> Problem:
    """The broker did not take a job: mark it an error; the 503 problem to answer with."""
    log.error("broker unreachable for job %s: %s", adaptation_id, exc)
    problem = Problem("overloaded", "the job queue does not answer; retry",
                      headers={"Retry-After": str(settings.retry_after)})
    store.finish(db, adaptation_id, status=JobStatus.ERROR, success=False,
                 error=problem.to_dict(f"/adaptations/{adaptation_id}"))
    return problem
