"""Adaptation jobs on Celery workers (Redis broker): API nodes and worker nodes scale apart.

With ``GRASPDB_BROKER_URL`` set, ``POST /adapt`` stores the job row (status ``queued``) in the
service database and sends only its id to the queue; a ``graspdb worker`` process on any
machine that reaches the database and the broker takes it, runs the same code as the in-process
pool (:mod:`service.tasks`), and writes stage, progress and the result into that row. The
database is the job's only state (Celery keeps no result backend), so every API node answers
``GET /jobs/{id}`` alike and a job outlives a restart of the API node that took it.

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

import asyncio
import logging
import os
import time
from datetime import UTC, datetime
from typing import Any

from celery import Celery
from celery.exceptions import SoftTimeLimitExceeded

from service import tasks, workers
from service.db import Database
from service.jobs import FINISHED, RowProgress, expire_if_lost
from service.models import Adaptation
from service.problems import Problem
from service.settings import Settings, get_settings

log = logging.getLogger("graspdb.service")
TASK = "graspdb.adapt"
POLL_SECONDS = 0.2
__all__ = ["FINISHED", "execute", "expire_if_lost", "make_celery", "submit"]


def make_celery(settings: Settings) -> Celery:
    """The Celery application for ``settings`` (both the API side and ``graspdb worker``)."""
    if not settings.broker_url:
        raise ValueError("broker_url is empty: set GRASPDB_BROKER_URL (e.g. redis://host:6379/0)")
    hard_limit = settings.adapt_timeout + settings.cpu_timeout + workers.GRACE_SECONDS + 10.0
    app = Celery("graspdb", broker=settings.broker_url, set_as_current=False)
    app.conf.update(
        task_default_queue=settings.broker_queue,
        task_acks_late=True,  # ack after the outcome is committed
        task_reject_on_worker_lost=True,  # a killed child -> requeue, not a silent ack
        task_acks_on_failure_or_timeout=True,
        worker_prefetch_multiplier=1,  # one job per free process: idle workers take the next one
        task_time_limit=hard_limit,  # the pool's own SIGALRM limits fire first (see _call)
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
    return app


# -- worker side ----------------------------------------------------------------------------------
_databases: dict[tuple[int, str], Database] = {}


def _database(url: str) -> Database:
    """One engine per worker process (created after the fork, never shared across it)."""
    key = (os.getpid(), url)
    if key not in _databases:
        _databases[key] = Database(url)
    return _databases[key]


def _finish(db: Database, adaptation_id: str, *, attempt: int | None = None,
            **values: Any) -> bool:
    """Write a job's outcome; False (nothing written) when the row is gone or not ours.

    With ``attempt`` (the delivery's number from :func:`_claim`), the write happens only if no
    later delivery claimed the row and it is not finished yet.
    """
    with db.write_session() as s:
        row = s.get(Adaptation, adaptation_id, with_for_update=attempt is not None)
        if row is None:
            return False
        if attempt is not None and (row.attempts != attempt or row.status in FINISHED):
            log.warning("adaptation %s: delivery %d finished after delivery %d took the job "
                        "over (status %s); its outcome is dropped", adaptation_id, attempt,
                        row.attempts, row.status)
            return False
        for k, v in values.items():
            setattr(row, k, v)
        row.finished_at = datetime.now(UTC)
        row.stage, row.progress = "done", 1.0
        return True


def _claim(db: Database, adaptation_id: str, max_attempts: int
           ) -> tuple[bytes, str, dict[str, Any], int] | None:
    """Count this delivery; the job's input and this delivery's attempt number, or None when
    there is nothing (more) to run."""
    with db.write_session() as s:
        row = s.get(Adaptation, adaptation_id, with_for_update=True)
        if row is None or row.status in FINISHED:
            return None  # deleted, or finished by an earlier delivery whose ack was lost
        row.attempts = (row.attempts or 0) + 1
        if row.attempts > max_attempts:
            row.status, row.success = "error", False
            row.error = Problem(
                "internal", f"the worker running this adaptation died during each of "
                f"{max_attempts} attempts; it was not tried again").to_dict(
                f"/adaptations/{adaptation_id}")
            row.finished_at = datetime.now(UTC)
            log.error("adaptation %s abandoned after %d attempts", adaptation_id, max_attempts)
            return None
        row.status, row.started_at = "running", datetime.now(UTC)
        row.stage, row.progress = "retrieve", 0.0
        return bytes(row.mesh_bytes), row.mesh_format, dict(row.options), int(row.attempts)


def execute(settings: Settings, db: Database, adaptation_id: str) -> str | None:
    """Run one stored adaptation job to its end in this process.

    Returns its final status, or None when this delivery wrote no outcome (nothing to run, or
    a later delivery took the job over).
    """
    from graspcore.errors import GraspError
    from service.problems import from_grasp_error
    from service.routes.adapt import _candidate_rows
    from service.routes.retrieve import candidates as rank_candidates
    from service.runtime import Runtime

    claimed = _claim(db, adaptation_id, settings.task_retries + 1)
    if claimed is None:
        return None
    data, fmt, options, attempt = claimed
    t0 = time.perf_counter()
    runtime = Runtime(settings=settings, db=db, pool=None)  # type: ignore[arg-type]
    # report() writes to the row, as this delivery
    workers._progress_queue = RowProgress(db, attempt)  # noqa: SLF001
    try:
        if options.get("demo_id") is not None:
            ranked = [(options["demo_id"], 0.0, "")]
        else:
            q = workers._call(tasks.query_descriptor, (data, fmt, runtime.limits),  # noqa: SLF001
                              settings.cpu_timeout, adaptation_id)
            runtime.load_index()  # pgvector: a handle on the database; else this node's copy
            found = rank_candidates(runtime, q["descriptor"], options["k"], options.get("category"))
            ranked = [(c.demo_id, c.distance, c.name) for c in found]
        rows = _candidate_rows(runtime, ranked)
        if not rows:
            raise Problem("no-demos", "no stored demo to adapt from"
                          + (f" in category {options['category']!r}"
                             if options.get("category") else ""))
        out = workers._call(tasks.adapt, (data, fmt, rows, options, runtime.limits,  # noqa: SLF001
                                          settings.demo_samples), settings.adapt_timeout,
                            adaptation_id)
        status = "succeeded" if out["success"] else "failed"
        written = _finish(db, adaptation_id, attempt=attempt, status=status,
                          success=out["success"],
                          demo_id=out["demo_id"] if out["success"] else None,
                          result=out["result"], seconds=time.perf_counter() - t0)
        return status if written else None
    except (workers.TaskTimeout, SoftTimeLimitExceeded):
        problem = Problem("timeout",
                          f"the computation took longer than {settings.adapt_timeout:g} s")
        status = "timeout"
    except Problem as exc:
        problem, status = exc, "timeout" if exc.kind == "timeout" else "error"
    except GraspError as exc:
        problem, status = from_grasp_error(exc), "error"
    except Exception:
        log.exception("adaptation %s failed", adaptation_id)
        problem = Problem("internal", "the adaptation failed unexpectedly; it was logged")
        status = "error"
    written = _finish(db, adaptation_id, attempt=attempt, status=status, success=False,
                      error=problem.to_dict(f"/adaptations/{adaptation_id}"),
                      seconds=time.perf_counter() - t0)
    return status if written else None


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


async def submit(runtime: Any, data: bytes, fmt: str, options: dict[str, Any], wait: bool
                 ) -> Any:
    """POST /adapt on a node with a broker: store the job, enqueue it, answer 202 or wait."""
    from fastapi import status as http
    from fastapi.concurrency import run_in_threadpool
    from fastapi.responses import JSONResponse

    from service.routes.adapt import _create, _job, _load, _public

    row = await run_in_threadpool(_create, runtime, data, fmt, options)
    try:
        await run_in_threadpool(enqueue, runtime.broker, row.id)
    except Exception as exc:
        log.error("broker unreachable for job %s: %s", row.id, exc)
        problem = Problem("overloaded", "the job queue does not answer; retry",
                          headers={"Retry-After": str(runtime.settings.retry_after)})
        await run_in_threadpool(_finish, runtime.db, row.id, status="error", success=False,
                                error=problem.to_dict(f"/adaptations/{row.id}"))
        raise problem from None
    if wait:
        s = runtime.settings
        deadline = time.monotonic() + (s.task_retries + 1) * (s.adapt_timeout + s.cpu_timeout) + 30
        while time.monotonic() < deadline:
            current = await run_in_threadpool(_load, runtime, row.id)
            if current.status in FINISHED:
                if current.status in ("error", "timeout") and current.error:
                    err = current.error
                    return JSONResponse(err, status_code=int(err.get("status", 500)),
                                        media_type="application/problem+json")
                return JSONResponse(_public(current).model_dump(mode="json"),
                                    headers={"Location": f"/adaptations/{row.id}"})
            await asyncio.sleep(POLL_SECONDS)
        row = await run_in_threadpool(_load, runtime, row.id)
    body = _job(runtime, row).model_dump(mode="json")
    return JSONResponse(body, status_code=http.HTTP_202_ACCEPTED,
                        headers={"Location": f"/jobs/{row.id}"})
