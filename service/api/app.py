"""The FastAPI application: :func:`create_app` and the lifespan that owns the resources."""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool

from service.api import docs, observability
from service.api import openapi as api_openapi
from service.api import problems as http_problems
from service.api.deps import ReaderKey
from service.api.middleware import BodyDeadline, BodyLimit, HeadAsGet
from service.catalog import demos as catalog
from service.catalog.seeding import already_seeded, scan_library, seed_once
from service.jobs import compute, store
from service.jobs.pool import WorkerPool
from service.jobs.submit import shutdown
from service.routes import (
    adapt,
    demos,
    grippers,
    health,
    quality,
    retrieve,
    simulate,
    surface,
    views,
)
from service.runtime import Runtime
from service.settings import Settings, get_settings
from service.storage import migrate
from service.storage.db import Database

log = logging.getLogger("graspdb.service")

DESCRIPTION = """\
An example-grasp database. Store demonstration objects (meshes with grasps), rank them by shape
descriptor distance to a new mesh, and adapt a stored grasp to the new mesh.

Errors are RFC 9457 problem documents (`application/problem+json`) whose `type` is stable per
kind of error. Write endpoints need an API key (`Authorization: Bearer <key>` or `X-API-Key`)
when the service has keys configured.
"""


def _startup(runtime: Runtime) -> None:
    s, pool = runtime.settings, runtime.pool
    if s.migrate_on_start:
        log.info("migrating the database to the current schema")
        migrate.upgrade(runtime.db.engine)
    pool.warm()
    if runtime.write_pool is not None:
        runtime.write_pool.warm()
    if not s.broker_url:  # with a broker, unfinished jobs belong to the workers: they go on
        store.interrupt(runtime.db)  # not a live sibling process's jobs
        # stage and progress into the job row too: any process answers GET /jobs/{id}
        pool.on_progress = store.RowProgress(runtime.db).put_nowait

    def compute_here(fn: Any, **kwargs: Any) -> Any:
        with pool.reserve():
            return pool.run_sync(fn, timeout=s.cpu_timeout, **kwargs)

    if s.seed_dir is not None and s.seed_dir.is_dir() and not already_seeded(runtime.db):
        total = len(scan_library(s.seed_dir))
        log.info("seeding %d demos from %s (a fresh database; about a second each)", total,
                 s.seed_dir)
        done = [0]

        def seeded(item: Any, outcome: str) -> None:
            done[0] += 1
            if done[0] % 5 == 0 or done[0] == total:
                log.info("seeding: %d/%d demos (%s/%s %s)", done[0], total, item.category,
                         item.name, outcome)

        report = seed_once(
            runtime.db, s.seed_dir, workers=pool.size, on_item=seeded,
            prepare=lambda **kw: compute_here(
                compute.prepare_demo, limits=runtime.limits, demo_samples=s.demo_samples,
                linf_max_contacts=s.linf_max_contacts, **kw))
        if report is not None:
            log.info("seeded %d demos from %s (%d skipped, %d failed)", len(report.added),
                     s.seed_dir, len(report.skipped), len(report.failed))
    n = catalog.refresh_stale(
        runtime.db, demo_samples=s.demo_samples,
        recompute=lambda **kw: compute_here(compute.refresh_features, limits=runtime.limits,
                                            demo_samples=s.demo_samples, **kw))
    if n:
        log.info("recomputed the feature cache of %d demos", n)
    runtime.load_index()
    runtime.ready = True


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    db = Database(settings.database_url)
    pool = WorkerPool(settings.pool_size, settings.queue_size, retry_after=settings.retry_after,
                      queue_timeout=settings.queue_timeout, memory_mb=settings.worker_memory,
                      nice=settings.pool_nice)
    writes = None if settings.write_pool_size == 0 else WorkerPool(
        settings.write_pool_size, settings.write_queue_size, retry_after=settings.retry_after,
        queue_timeout=settings.queue_timeout, memory_mb=settings.worker_memory)
    metrics = observability.metrics_of(app)
    if metrics is not None:
        pool.on_task = metrics.observe_task
        if writes is not None:
            writes.on_task = metrics.observe_task
    threads = ThreadPoolExecutor(pool.capacity, thread_name_prefix="graspdb-job")
    runtime = Runtime(settings=settings, db=db, pool=pool, metrics=metrics, job_threads=threads,
                      write_pool=writes)
    if settings.broker_url:
        from service.jobs.broker import make_celery

        runtime.broker = make_celery(settings)
    try:
        await run_in_threadpool(_startup, runtime)
        app.state.graspdb = runtime
        yield
    finally:
        app.state.graspdb = None
        jobs = shutdown(runtime)
        if jobs:
            await asyncio.gather(*jobs, return_exceptions=True)
        # the jobs' rows say the service stopped: their work is killed, not waited for
        await run_in_threadpool(functools.partial(pool.close, kill=True))
        if writes is not None:
            await run_in_threadpool(functools.partial(writes.close, kill=True))
        await run_in_threadpool(threads.shutdown)
        db.dispose()


def create_app(settings: Settings | None = None) -> FastAPI:
    """The graspdb REST application for ``settings`` (default: from the environment)."""
    settings = settings or get_settings()
    app = FastAPI(
        title="graspdb",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        generate_unique_id_function=api_openapi.operation_id,  # operationId = route name
        docs_url=None,  # served by api/docs with local assets (no CDN)
        redoc_url=None,
        # no trailing-slash redirects: Starlette builds their Location from the Host header
        redirect_slashes=False,
    )
    app.state.settings = settings
    app.state.graspdb = None
    http_problems.install(app)
    docs.install(app)  # /docs and /redoc, offline
    api_openapi.install(app)  # errors as application/problem+json with the ProblemDetail schema
    guarded = [ReaderKey]  # a key on every endpoint when require_key_for_reads (not the probes)
    app.include_router(health.router)
    app.include_router(demos.router, dependencies=guarded)
    app.include_router(quality.router, dependencies=guarded)
    app.include_router(surface.router, dependencies=guarded)
    views.install(app, guarded)  # GET /, GET /author, demo and adaptation views and images
    app.include_router(retrieve.router, dependencies=guarded)
    app.include_router(adapt.router, dependencies=guarded)
    app.include_router(simulate.router, dependencies=guarded)
    app.include_router(grippers.router, dependencies=guarded)
    app.add_middleware(BodyLimit, max_bytes=settings.max_request_bytes)
    app.add_middleware(BodyDeadline, seconds=settings.body_timeout)
    app.add_middleware(HeadAsGet)
    observability.install(app, ReaderKey)  # outermost: request id, access log, /metrics
    return app
