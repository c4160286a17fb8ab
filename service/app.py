"""The FastAPI application: :func:`create_app` and the lifespan that owns the resources."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool

from service import migrate, observability, problems, tasks
from service import repository as repo
from service.db import Database
from service.deps import ReaderKey
from service.routes import demos, health, quality, views
from service.runtime import Runtime
from service.seeding import seed_once
from service.settings import Settings, get_settings
from service.uploads import BodyLimit
from service.workers import WorkerPool

log = logging.getLogger("graspdb.service")

DESCRIPTION = """\
An example-grasp database. Store demonstration objects (meshes with grasps), rank them by shape
descriptor distance to a new mesh, and adapt a stored grasp to the new mesh.

Errors are RFC 9457 problem documents (`application/problem+json`) whose `type` is stable per
kind of error. Write endpoints need an API key (`Authorization: Bearer <key>` or `X-API-Key`)
when the service has keys configured.
"""


def refresh_stale(runtime: Runtime) -> int:
    """Recompute cached descriptors/features whose version differs from graspcore's."""
    s = runtime.settings
    dv, fv = tasks.descriptor_version(), tasks.feature_version(s.demo_samples)
    with runtime.db.read_session() as session:
        stale = repo.stale_demo_ids(session, descriptor_version=dv, feature_version=fv)
    for demo_id in stale:
        with runtime.db.read_session() as session:
            demo = repo.get_demo(session, demo_id=demo_id)
            found = repo.demo_mesh(session, demo_id=demo_id)
            if demo is None or found is None:
                continue
            contacts = [c["position"] for g in demo.grasps for c in g.contacts]
        with runtime.pool.reserve():
            out = runtime.pool.run_sync(tasks.refresh_features, found[0], found[1], contacts,
                                        runtime.limits, s.demo_samples, timeout=s.cpu_timeout)
        with runtime.db.write_session() as session:
            if session.get(repo.Demo, demo_id) is not None:
                repo.set_features(session, demo_id=demo_id, **out)
    return len(stale)


def _startup(runtime: Runtime) -> None:
    s = runtime.settings
    if s.migrate_on_start:
        migrate.upgrade(runtime.db.engine)
    runtime.pool.warm()
    if not s.broker_url:  # with a broker, unfinished jobs belong to the workers: they go on
        from service import process
        from service.jobs import RowProgress

        with runtime.db.write_session() as session:  # not a live sibling process's jobs
            repo.interrupt_unfinished(session, error=problems.Problem(
                "internal", "the service restarted while this adaptation was pending").to_dict(),
                is_gone=process.is_gone)
        # stage and progress into the job row too: any process answers GET /jobs/{id}
        runtime.pool.on_progress = RowProgress(runtime.db).put_nowait
    if s.seed_dir is not None and s.seed_dir.is_dir():
        def compute(fn: Any, *args: Any) -> Any:
            with runtime.pool.reserve():
                return runtime.pool.run_sync(fn, *args, timeout=s.cpu_timeout)

        report = seed_once(runtime.db, s.seed_dir, compute=compute, limits=runtime.limits,
                           demo_samples=s.demo_samples, workers=runtime.pool.size,
                           linf_max_contacts=s.linf_max_contacts)
        if report is not None:
            log.info("seeded %d demos from %s (%d skipped, %d failed)", len(report.added),
                     s.seed_dir, len(report.skipped), len(report.failed))
    n = refresh_stale(runtime)
    if n:
        log.info("recomputed the feature cache of %d demos", n)
    runtime.load_index()
    runtime.ready = True


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    db = Database(settings.database_url)
    pool = WorkerPool(settings.pool_size, settings.queue_size, retry_after=settings.retry_after)
    metrics = observability.metrics_of(app)
    if metrics is not None:
        pool.on_task = metrics.observe_task
    runtime = Runtime(settings=settings, db=db, pool=pool, metrics=metrics)
    if settings.broker_url:
        from service.distributed import make_celery

        runtime.broker = make_celery(settings)
    try:
        await run_in_threadpool(_startup, runtime)
        app.state.graspdb = runtime
        yield
    finally:
        app.state.graspdb = None
        for job in list(runtime.jobs):
            job.cancel()
        if runtime.jobs:
            await asyncio.gather(*runtime.jobs, return_exceptions=True)
        await run_in_threadpool(pool.close)
        db.dispose()


def create_app(settings: Settings | None = None) -> FastAPI:
    """The graspdb REST application for ``settings`` (default: from the environment)."""
    settings = settings or get_settings()
    app = FastAPI(
        title="graspdb",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.graspdb = None
    problems.install(app)
    guarded = [ReaderKey]  # a key on every endpoint when require_key_for_reads (not the probes)
    app.include_router(health.router)
    app.include_router(demos.router, dependencies=guarded)
    app.include_router(quality.router, dependencies=guarded)
    views.install(app, guarded)  # GET /, demo and adaptation views and images
    try:
        from service.routes import retrieve
    except ImportError:
        retrieve = None  # type: ignore[assignment]
    if retrieve is not None and retrieve.available():
        app.include_router(retrieve.router, dependencies=guarded)
    try:
        from service.routes import adapt
    except ImportError:
        adapt = None  # type: ignore[assignment]
    if adapt is not None and adapt.available():
        app.include_router(adapt.router, dependencies=guarded)
    app.add_middleware(BodyLimit, max_bytes=settings.max_request_bytes)
    observability.install(app, ReaderKey)  # outermost: request id, access log, /metrics
    return app
