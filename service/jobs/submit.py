"""Submitting adaptation jobs from an API process, and reading them back.

:func:`submit` is what ``POST /adapt`` calls: it stores the job and either runs it in this
process's worker pool (:func:`service.jobs.runner.run_adaptation` in a job thread) or sends its
id to the Celery workers (:mod:`service.jobs.broker`), then waits for it or returns at once.
The route only answers: 200 with the stored adaptation, 202 with the job, or the problem.
"""

from __future__ import annotations

import asyncio
import functools
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from anyio import to_thread

from graspcore.grippers.export import grasp_document
from service.jobs import compute, process, store
from service.jobs.pool import Slot
from service.jobs.requests import AdaptRequest, SimulateRequest
from service.jobs.runner import Outcome, run_adaptation, run_simulation
from service.jobs.status import FINISHED, JobStatus
from service.problems import Problem
from service.schemas import JobPublic
from service.storage.models import Adaptation

if TYPE_CHECKING:
    from service.runtime import Runtime

POLL_SECONDS = 0.2
"""How often a waiting request reads the row of a job a Celery worker runs."""
ReadUpload = Callable[[], Awaitable[tuple[bytes, str]]]


async def run_in_threadpool(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a worker thread (database work off the event loop)."""
    return await to_thread.run_sync(functools.partial(fn, *args, **kwargs))


@dataclass(frozen=True)
class Submitted:
    """A submitted job: its row, and whether it finished while the request waited."""

    row: Adaptation
    finished: bool


async def submit(runtime: Runtime, request: AdaptRequest | SimulateRequest, read: ReadUpload, *,
                 wait: bool, client: str | None = None) -> Submitted:
    """Store and start one adaptation job, or a simulation job for a :class:`SimulateRequest`
    (``POST /simulate``: the same pool, broker and rows; see the module docstring).

    ``read`` reads the upload; in-process, it is called only once pool capacity is reserved,
    so that at most ``capacity`` uploads are held in memory. The upload is parsed and
    validated (422 before anything is stored) and then stored under the anonymous caps of
    ``client`` (None: a request with an API key). A job that ended in an error while the
    request waited raises its problem (``Location`` names the stored adaptation).
    """
    if runtime.broker is not None:  # graspdb worker processes, wherever they run
        return await _submit_to_broker(runtime, request, read, wait, client)
    slot = runtime.pool.reserve()  # before reading: at most `capacity` uploads held in memory
    try:
        data, fmt = await read()
        facts = await validate(runtime, data, fmt)
        row = await run_in_threadpool(store.create, runtime.db, runtime.settings, data=data,
                                      fmt=fmt, request=request, owner=process.identity(),
                                      client=client, content_hash=facts["content_hash"])
    except BaseException:
        slot.release()
        raise
    job = asyncio.create_task(_run_here(runtime, slot, row.id, data, fmt, request))
    runtime.jobs.add(job)
    job.add_done_callback(runtime.jobs.discard)
    if not wait:
        job.add_done_callback(lambda t: t.cancelled() or t.exception())  # retrieve: no warning
        return Submitted(row, finished=False)
    outcome = await asyncio.shield(job)
    if outcome.problem is not None:
        raise outcome.problem
    return Submitted(await run_in_threadpool(load, runtime, row.id), finished=True)


async def validate(runtime: Runtime, data: bytes, fmt: str) -> dict[str, Any]:
    """Parse and check an upload in the worker pool (the caller holds a slot): its problem
    (422 ``mesh-*``, 413, 415) is raised before anything is stored."""
    return dict(await runtime.pool.run(compute.mesh_facts, timeout=runtime.settings.cpu_timeout,
                                       data=data, fmt=fmt, limits=runtime.limits))


async def _run_here(runtime: Runtime, slot: Slot, job_id: str, data: bytes, fmt: str,
                    request: AdaptRequest | SimulateRequest) -> Outcome:
    """One in-process job: the runner in a job thread, its CPU work in the worker pool."""
    pool, s = runtime.pool, runtime.settings
    loop = asyncio.get_running_loop()

    def runner() -> Outcome:
        if isinstance(request, SimulateRequest):
            return run_simulation(job_id=job_id, data=data, fmt=fmt, request=request,
                                  settings=s, db=runtime.db, limits=runtime.limits,
                                  call=pool.run_sync)
        return run_adaptation(
            job_id=job_id, data=data, fmt=fmt, request=request, settings=s, db=runtime.db,
            index=runtime.require_index, limits=runtime.limits, call=pool.run_sync,
            metrics=runtime.metrics, retrieval=runtime.require_retrieval)

    with slot:
        try:
            first = ("retrieve", 0.0) if isinstance(request, AdaptRequest) else ("load", 0.0)
            await run_in_threadpool(store.start, runtime.db, job_id, *first)
            pool.held.add(job_id)  # the job's stage stays between its tasks (never "starting")
            pool.progress[job_id] = first
            return await loop.run_in_executor(runtime.job_threads, runner)
        except asyncio.CancelledError:
            await run_in_threadpool(
                store.finish, runtime.db, job_id, status=JobStatus.ERROR, success=False,
                error=Problem("internal", "the service stopped").to_dict())
            raise
        finally:
            pool.held.discard(job_id)
            pool.progress.pop(job_id, None)


async def _submit_to_broker(runtime: Runtime, request: AdaptRequest | SimulateRequest,
                            read: ReadUpload, wait: bool, client: str | None) -> Submitted:
    from service.jobs import broker

    with runtime.pool.reserve():  # this API process's pool parses the upload first
        data, fmt = await read()
        facts = await validate(runtime, data, fmt)
    row = await run_in_threadpool(store.create, runtime.db, runtime.settings, data=data,
                                  fmt=fmt, request=request, client=client,
                                  content_hash=facts["content_hash"])
    try:
        await run_in_threadpool(broker.enqueue, runtime.broker, row.id)
    except Exception as exc:
        raise await run_in_threadpool(broker.refuse, runtime.db, runtime.settings, row.id,
                                      exc) from None
    if not wait:
        return Submitted(row, finished=False)
    s = runtime.settings
    deadline = time.monotonic() + (s.task_retries + 1) * s.longest_job + 30
    while time.monotonic() < deadline:
        current = await run_in_threadpool(load, runtime, row.id)
        if current.status in FINISHED:
            if current.status in (JobStatus.ERROR, JobStatus.TIMEOUT) and current.error:
                raise Problem.from_dict(current.error)
            return Submitted(current, finished=True)
        await asyncio.sleep(POLL_SECONDS)
    return Submitted(await run_in_threadpool(load, runtime, row.id), finished=False)


def load(runtime: Runtime, job_id: str) -> Adaptation:
    """A stored adaptation or job (404 ``not-found``; marked lost when nothing runs it)."""
    return store.load(runtime.db, runtime.settings, job_id)


def grasp_export(runtime: Runtime, job_id: str) -> dict[str, Any]:
    """The ``grasp.json`` document of a stored adaptation
    (:func:`graspcore.grippers.export.grasp_document`; 404 ``not-found`` without a valid
    gripper grasp)."""
    row = load(runtime, job_id)
    doc = grasp_document(row.result) if row.result is not None else None
    if doc is None:
        raise Problem("not-found", f"adaptation {job_id} has no valid gripper grasp "
                      "(POST /adapt with gripper, and a grasp it can execute)")
    return doc


def status(runtime: Runtime, row: Adaptation) -> JobPublic:
    """The job view of a row, with this process's live progress when it runs the job."""
    return store.job_public(row, runtime.pool.progress.get(row.id))


def shutdown(runtime: Runtime) -> list[asyncio.Task[Any]]:
    """Cancel this process's running jobs (their rows say the service stopped)."""
    jobs = list(runtime.jobs)
    for job in jobs:
        job.cancel()
    return jobs
