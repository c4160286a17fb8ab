"""Adaptation: transfer a stored demo grasp to an uploaded mesh; jobs and stored results."""

from __future__ import annotations

import asyncio
import logging
import time
import uuid
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, File, Form, Path, Request, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse

from graspcore.constants import GRASP
from service import observability, process, render, tasks
from service import repository as repo
from service.deps import RuntimeDep
from service.jobs import expire_if_lost
from service.models import Adaptation
from service.problems import Problem, responses
from service.routes import views
from service.routes.retrieve import candidates as rank_candidates
from service.runtime import Runtime
from service.schemas import AdaptationPublic, JobPublic
from service.uploads import read_mesh_upload
from service.workers import Slot

router = APIRouter(tags=["adaptation"])
log = logging.getLogger("graspdb.service")
AdaptationId = Annotated[str, Path(min_length=32, max_length=32, pattern="^[0-9a-f]{32}$")]
FINISHED = repo.FINISHED_STATUSES


def available() -> bool:
    try:
        import graspcore.pipeline  # noqa: F401
    except ImportError:
        return False
    from service.runtime import retrieval_available

    return retrieval_available()


def _public(row: Adaptation) -> AdaptationPublic:
    return AdaptationPublic.model_validate(row)


def _job(runtime: Runtime, row: Adaptation) -> JobPublic:
    if row.status == "queued":
        stage, progress = "queued", 0.0
    elif row.status == "running":
        stage, progress = runtime.pool.progress.get(row.id) or (  # a remote worker's: the row's
            row.stage or "starting", row.progress or 0.0)
    else:
        stage, progress = "done", 1.0
    return JobPublic(id=row.id, status=row.status, stage=stage,  # type: ignore[arg-type]
                     progress=min(max(progress, 0.0), 1.0), adaptation=f"/adaptations/{row.id}",
                     created_at=row.created_at, finished_at=row.finished_at)


def _candidate_rows(runtime: Runtime, ranked: list[tuple[int, float, str]]) -> list[dict]:
    """Everything the worker needs about each candidate demo (one read transaction)."""
    version = tasks.feature_version(runtime.settings.demo_samples)
    out = []
    with runtime.db.read_session() as s:
        for demo_id, distance, name in ranked:
            demo = repo.get_demo(s, demo_id=demo_id)
            found = repo.demo_mesh(s, demo_id=demo_id)
            if demo is None or found is None:
                continue  # deleted meanwhile
            out.append({
                "demo_id": demo_id, "name": name, "distance": distance,
                "content_hash": demo.content_hash,
                "mesh": found[0], "mesh_format": found[1],
                "grasps": [{"label": g.label, "contacts": g.contacts} for g in demo.grasps],
                "features": repo.demo_features_blob(s, demo_id=demo_id, version=version),
            })
    return out


def _set_running(runtime: Runtime, adaptation_id: str) -> None:
    with runtime.db.write_session() as s:
        row = repo.get_adaptation(s, adaptation_id=adaptation_id)
        if row is not None:
            row.status = "running"


def _finish(runtime: Runtime, adaptation_id: str, **values: Any) -> None:
    with runtime.db.write_session() as s:
        repo.finish_adaptation(s, adaptation_id=adaptation_id, **values)


async def _run(runtime: Runtime, slot: Slot, adaptation_id: str, data: bytes, fmt: str,
               options: dict[str, Any]) -> None:
    """The job: rank, load candidates, run the pipeline in the pool, store the outcome."""
    t0 = time.perf_counter()
    s = runtime.settings
    try:
        with slot:
            await run_in_threadpool(_set_running, runtime, adaptation_id)
            runtime.pool.progress[adaptation_id] = ("retrieve", 0.0)
            cleaned = None
            if options.get("demo_id") is not None:
                ranked = [(options["demo_id"], 0.0, "")]
            else:
                q = await runtime.pool.run(tasks.query_descriptor, data, fmt, runtime.limits,
                                           timeout=s.cpu_timeout, job=adaptation_id)
                found = await run_in_threadpool(rank_candidates, runtime, q["descriptor"],
                                                options["k"], options.get("category"))
                ranked = [(c.demo_id, c.distance, c.name) for c in found]
                cleaned = (q["vertices"], q["faces"])
            rows = await run_in_threadpool(_candidate_rows, runtime, ranked)
            if not rows:
                raise Problem("no-demos", "no stored demo to adapt from"
                              + (f" in category {options['category']!r}"
                                 if options.get("category") else ""))
            out = await runtime.pool.run(tasks.adapt, data, fmt, rows, options, runtime.limits,
                                         s.demo_samples, cleaned, timeout=s.adapt_timeout,
                                         job=adaptation_id)
        observability.observe_pipeline(runtime, out)
        await run_in_threadpool(
            _finish, runtime, adaptation_id, status="succeeded" if out["success"] else "failed",
            success=out["success"], demo_id=out["demo_id"] if out["success"] else None,
            result=out["result"], seconds=time.perf_counter() - t0,
        )
    except Problem as exc:
        exc.instance = f"/adaptations/{adaptation_id}"
        exc.headers.setdefault("Location", exc.instance)
        await run_in_threadpool(
            _finish, runtime, adaptation_id,
            status="timeout" if exc.kind == "timeout" else "error", success=False,
            error=exc.to_dict(), seconds=time.perf_counter() - t0)
        raise
    except asyncio.CancelledError:
        await run_in_threadpool(_finish, runtime, adaptation_id, status="error", success=False,
                                error=Problem("internal", "the service stopped").to_dict(),
                                seconds=time.perf_counter() - t0)
        raise
    except Exception as exc:
        from graspcore.errors import GraspError
        from service.problems import from_grasp_error

        problem = (from_grasp_error(exc) if isinstance(exc, GraspError)
                   else Problem("internal", "the adaptation failed unexpectedly; it was logged"))
        problem.instance = f"/adaptations/{adaptation_id}"
        if not isinstance(exc, GraspError):
            log.exception("adaptation %s failed", adaptation_id)
        await run_in_threadpool(_finish, runtime, adaptation_id, status="error", success=False,
                                error=problem.to_dict(),
                                seconds=time.perf_counter() - t0)
        raise problem from None


def _create(runtime: Runtime, data: bytes, fmt: str, options: dict[str, Any],
            owner: str | None = None) -> Adaptation:
    """Store a queued job (``owner``: the process that will run it, None for a broker's)."""
    with runtime.db.write_session() as s:
        if options.get("demo_id") is not None and s.get(repo.Demo, options["demo_id"]) is None:
            raise Problem("not-found", f"no demo with id {options['demo_id']}")
        # every upload is stored (for its views and audit), so the table is capped: the oldest
        # finished adaptations make room, in the same transaction as the new row
        repo.prune_adaptations(s, keep=runtime.settings.max_adaptations - 1)
        row = repo.create_adaptation(s, adaptation=Adaptation(
            id=uuid.uuid4().hex, status="queued", mesh_format=fmt, mesh_bytes=data,
            options=options, created_at=datetime.now(UTC), owner=owner))
        return row


def _load(runtime: Runtime, adaptation_id: str) -> Adaptation:
    with runtime.db.read_session() as s:
        row = repo.get_adaptation(s, adaptation_id=adaptation_id)
        if row is None:
            raise Problem("not-found", f"no adaptation or job with id {adaptation_id}")
    return expire_if_lost(runtime.settings, runtime.db, row)  # nothing runs it any more?


@router.post(
    "/adapt", response_model=AdaptationPublic,
    responses={202: {"model": JobPublic, "description": "Accepted (wait=false): poll Location."},
               **responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                           "not-found", "no-demos", "overloaded", "timeout",
                           "validation-error")},
)
async def adapt(
    runtime: RuntimeDep,
    response: Response,
    mesh: Annotated[UploadFile, File(description="The new object: stl, ply, obj, off or glb.")],
    k: Annotated[int, Form(ge=1, le=20, description="Candidates to try, nearest first.")] = 5,
    demo_id: Annotated[int | None, Form(ge=1, le=2**31 - 1,
                                        description="Adapt from this demo only.")] = None,
    category: Annotated[str | None, Form(max_length=100,
                                         description="Only demos of this category.")] = None,
    epsilon: Annotated[float, Form(gt=0, lt=1, description="Target epsilon_L1.")] = 0.01,
    friction: Annotated[float, Form(gt=0, le=10, description="Coulomb mu.")] = GRASP.friction,
    upright: Annotated[Literal["as_is", "pca"], Form(
        description="as_is: the mesh stands upright (+z); pca: align it first.")] = "as_is",
    label: Annotated[str | None, Form(max_length=100,
                                      description="Only demo grasps with this label.")] = None,
    seed: Annotated[int, Form(ge=0, le=2**31 - 1, description="Sampling seed.")] = 0,
    wait: Annotated[bool, Form(description="false: answer 202 at once with a job.")] = True,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> AdaptationPublic | JSONResponse:
    """Adapt a stored grasp to the uploaded mesh (retrieve, correspond, hill-climb, fall back)."""
    options = {"k": k, "demo_id": demo_id, "category": category, "epsilon": epsilon,
               "friction": friction, "upright": upright, "label": label, "seed": seed}
    if runtime.broker is not None:  # graspdb worker processes, wherever they run
        from service.distributed import submit

        data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
        return await submit(runtime, data, fmt, options, wait)
    slot = runtime.pool.reserve()  # before reading: at most `capacity` uploads held in memory
    try:
        data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
        row = await run_in_threadpool(_create, runtime, data, fmt, options, process.identity())
    except BaseException:
        slot.release()
        raise
    job = asyncio.create_task(_run(runtime, slot, row.id, data, fmt, options))
    runtime.jobs.add(job)
    job.add_done_callback(runtime.jobs.discard)
    if not wait:
        job.add_done_callback(lambda t: t.cancelled() or t.exception())  # retrieve: no warning
        body = _job(runtime, row).model_dump(mode="json")
        return JSONResponse(body, status_code=status.HTTP_202_ACCEPTED,
                            headers={"Location": f"/jobs/{row.id}"})
    await asyncio.shield(job)
    response.headers["Location"] = f"/adaptations/{row.id}"
    return _public(await run_in_threadpool(_load, runtime, row.id))


@router.get("/jobs/{adaptation_id}", response_model=JobPublic, responses=responses("not-found"))
def get_job(runtime: RuntimeDep, adaptation_id: AdaptationId) -> JobPublic:
    """Status of an adaptation job, with its current stage and progress."""
    return _job(runtime, _load(runtime, adaptation_id))


@router.get("/adaptations/{adaptation_id}", response_model=AdaptationPublic,
            responses=responses("not-found"))
def get_adaptation(runtime: RuntimeDep, adaptation_id: AdaptationId) -> AdaptationPublic:
    """A stored adaptation with its options, status and full result."""
    return _public(_load(runtime, adaptation_id))


@router.get("/adaptations/{adaptation_id}/view", response_class=HTMLResponse,
            responses={200: {"content": {"text/html": {}}, "description": "An HTML page."},
                       **responses("not-found", "overloaded", "timeout")})
async def view_adaptation(request: Request, runtime: RuntimeDep,
                          adaptation_id: AdaptationId) -> HTMLResponse:
    """Interactive 3-D view (HTML, plotly.js from this service): demo and new mesh, grasps."""
    a = await run_in_threadpool(views.adaptation_inputs, runtime, adaptation_id)
    title = f"adaptation {a['id']}: {a['status']}" + (f", from demo {a['demo_id']}"
                                                       if a["demo_id"] else "")
    with runtime.pool.reserve():
        html = await runtime.pool.run(
            render.adaptation_figure, a["mesh"], a["mesh_format"], a["demo"], a["result"],
            runtime.limits, title, "html", "large", a["options"].get("friction"),
            views.plotly_js_url(request), timeout=runtime.settings.cpu_timeout,
        )
    return HTMLResponse(html)
