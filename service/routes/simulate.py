"""Physical validation: simulate a grasp in MuJoCo as a job; stored results and filmstrips."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, File, Form, Path, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from service.api.deps import RuntimeDep
from service.api.forms import read_mesh_upload, simulation_grasp_field
from service.api.problems import responses
from service.catalog import simulation as sim_catalog
from service.jobs import store
from service.jobs.requests import SIMULATE_KIND, SimulateRequest
from service.jobs.submit import load, submit
from service.jobs.submit import status as job_status
from service.problems import Problem
from service.schemas import JobPublic, SimulationPublic
from service.storage.models import Adaptation

router = APIRouter(tags=["simulation"])
SimulationId = Annotated[str, Path(min_length=32, max_length=32, pattern="^[0-9a-f]{32}$")]


def _public(row: Adaptation) -> SimulationPublic:
    if row.kind != SIMULATE_KIND:
        raise Problem("not-found", f"{row.id} is an adaptation, not a simulation; see "
                      f"/adaptations/{row.id}")
    out = SimulationPublic.model_validate(row)
    if row.result and row.result.get("filmstrip"):
        out.filmstrip = f"/simulations/{row.id}/filmstrip.png"
    return out


@router.post(
    "/simulate", response_model=SimulationPublic,
    responses={202: {"model": JobPublic, "description": "Accepted (wait=false): poll Location."},
               **responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                           "grasp-invalid", "contact-off-surface", "gripper-invalid",
                           "not-found", "overloaded", "simulation-unavailable", "timeout",
                           "validation-error")},
)
async def simulate(
    runtime: RuntimeDep,
    response: Response,
    grasp: Annotated[str, Form(description="Grasp JSON: a gripper grasp (pose 4x4 grasp frame "
                               "-> object frame, width in m; as GripperGrasp.to_json writes) or "
                               "a contact grasp (its gripper configuration is solved first).")],
    gripper: Annotated[str, Form(max_length=64, description="Gripper model: robotiq_2f85, "
                                 "franka_hand or parallel_jaw.")],
    mesh: Annotated[UploadFile | None, File(description="The object: stl, ply, obj, off or "
                                            "glb (or give demo_id).")] = None,
    demo_id: Annotated[int | None, Form(ge=1, le=2**31 - 1, description="Simulate on this "
                                        "stored demo's mesh instead of an upload.")] = None,
    trials: Annotated[int, Form(ge=1, le=64, description="Perturbed trials.")] = 16,
    seed: Annotated[int, Form(ge=0, le=2**31 - 1, description="Perturbation seed.")] = 0,
    density: Annotated[float, Form(gt=0, le=50000, description="Object density (kg/m^3).")]
    = 500.0,
    filmstrip: Annotated[bool, Form(description="Render a filmstrip PNG of trial 0.")] = True,
    wait: Annotated[bool, Form(description="false: answer 202 at once with a job.")] = True,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> SimulationPublic | JSONResponse:
    """Close, lift, shake and turn the grasp in MuJoCo ``trials`` times under perturbation:
    success rate with a Wilson 95 % interval, per-trial outcomes, Dex-Net's robust quality.
    Runs as a job (progress ``trial i of N`` at ``GET /jobs/{id}``)."""
    if (mesh is None) == (demo_id is None):
        raise Problem("validation-error", "give exactly one of mesh (an upload) and demo_id")
    raw = simulation_grasp_field(grasp, gripper)
    request = SimulateRequest(grasp=raw, gripper=gripper, trials=trials, seed=seed,
                              density=density, demo_id=demo_id, filmstrip=filmstrip)
    if mesh is not None:
        upload = mesh

        async def read() -> tuple[bytes, str]:
            return await read_mesh_upload(upload, format, runtime.settings.max_upload_bytes)
    else:
        stored = await run_in_threadpool(sim_catalog.demo_mesh, runtime.db, int(demo_id or 0))

        async def read() -> tuple[bytes, str]:
            return stored

    submitted = await submit(runtime, request, read, wait=wait)
    row = submitted.row
    if not submitted.finished:
        return JSONResponse(job_status(runtime, row).model_dump(mode="json"),
                            status_code=status.HTTP_202_ACCEPTED,
                            headers={"Location": f"/jobs/{row.id}"})
    response.headers["Location"] = f"/simulations/{row.id}"
    return _public(row)


@router.get("/simulations/{simulation_id}", response_model=SimulationPublic,
            responses=responses("not-found"))
def get_simulation(runtime: RuntimeDep, simulation_id: SimulationId) -> SimulationPublic:
    """A stored simulation with its options, status and result (``GET /jobs/{id}`` while it
    runs)."""
    return _public(load(runtime, simulation_id))


@router.get("/simulations/{simulation_id}/filmstrip.png", response_class=Response,
            responses={200: {"content": {"image/png": {}},
                             "description": "One trial, a frame per phase end."},
                       **responses("not-found")})
def get_filmstrip(runtime: RuntimeDep, simulation_id: SimulationId) -> Response:
    """The filmstrip PNG of a finished simulation; 404 when none was rendered (the result's
    ``notes`` / ``filmstrip_status`` say why, e.g. rendering unavailable)."""
    row = load(runtime, simulation_id)
    _public(row)
    png = store.filmstrip(runtime.db, simulation_id)
    if png is None:
        why = (row.result or {}).get("filmstrip_status") or (
            "the simulation has not finished" if row.result is None else "no filmstrip asked for")
        raise Problem("not-found", f"no filmstrip for simulation {simulation_id}: {why}")
    return Response(png, media_type="image/png")
