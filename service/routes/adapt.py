"""Adaptation: transfer a stored demo grasp to an uploaded mesh; jobs and stored results."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, Path, Request, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse

from graspcore.constants import GRASP
from service.api.deps import AnonymousClient, RuntimeDep
from service.api.figures import adaptation_view
from service.api.forms import read_mesh_upload
from service.api.problems import responses
from service.jobs import store
from service.jobs.requests import AdaptRequest
from service.jobs.submit import load, submit
from service.jobs.submit import status as job_status
from service.schemas import AdaptationPublic, JobPublic

router = APIRouter(tags=["adaptation"])
AdaptationId = Annotated[str, Path(min_length=32, max_length=32, pattern="^[0-9a-f]{32}$")]


@router.post(
    "/adapt", response_model=AdaptationPublic,
    responses={202: {"model": JobPublic, "description": "Accepted (wait=false): poll Location."},
               **responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                           "not-found", "no-demos", "overloaded", "timeout",
                           "storage-quota", "memory-limit",
                           "validation-error")},
)
async def adapt(
    runtime: RuntimeDep,
    response: Response,
    client: AnonymousClient,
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
    request = AdaptRequest(k=k, demo_id=demo_id, category=category, epsilon=epsilon,
                           friction=friction, upright=upright, label=label, seed=seed)
    submitted = await submit(
        runtime, request, lambda: read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes),
        wait=wait, client=client)
    row = submitted.row
    if not submitted.finished:
        return JSONResponse(job_status(runtime, row).model_dump(mode="json"),
                            status_code=status.HTTP_202_ACCEPTED,
                            headers={"Location": f"/jobs/{row.id}"})
    response.headers["Location"] = f"/adaptations/{row.id}"
    return store.public(row)


@router.get("/jobs/{adaptation_id}", response_model=JobPublic, responses=responses("not-found"))
def get_job(runtime: RuntimeDep, adaptation_id: AdaptationId) -> JobPublic:
    """Status of an adaptation job, with its current stage and progress."""
    return job_status(runtime, load(runtime, adaptation_id))


@router.get("/adaptations/{adaptation_id}", response_model=AdaptationPublic,
            responses=responses("not-found"))
def get_adaptation(runtime: RuntimeDep, adaptation_id: AdaptationId) -> AdaptationPublic:
    """A stored adaptation with its options, status and full result."""
    return store.public(load(runtime, adaptation_id))


@router.get("/adaptations/{adaptation_id}/view", response_class=HTMLResponse,
            responses={200: {"content": {"text/html": {}}, "description": "An HTML page."},
                       **responses("not-found", "overloaded", "timeout")})
async def view_adaptation(request: Request, runtime: RuntimeDep,
                          adaptation_id: AdaptationId) -> HTMLResponse:
    """Interactive 3-D view (HTML, plotly.js from this service): demo and new mesh, grasps."""
    view = await run_in_threadpool(adaptation_view, runtime, adaptation_id)
    return HTMLResponse(await view.html(runtime, request))
