"""Adaptation: transfer a stored demo grasp to an uploaded mesh; jobs, stored results and the
gripper grasp's exports (grasp.json, grasp.npy)."""

from __future__ import annotations

import io
from collections.abc import Awaitable
from typing import Annotated, Literal

import numpy as np
from fastapi import APIRouter, File, Form, Path, Request, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse

from graspcore.constants import GRASP
from graspcore.grippers.export import stacked_poses
from service.api.deps import AnonymousClient, RuntimeDep
from service.api.figures import adaptation_view
from service.api.forms import read_cloud_upload, read_mesh_upload, split_labels
from service.api.problems import responses
from service.jobs import store
from service.jobs.requests import (
    SIMULATE_RANK_FORM_MAX,
    AdaptRequest,
    GripperName,
    default_upright,
)
from service.jobs.submit import grasp_export, load, submit
from service.jobs.submit import status as job_status
from service.problems import Problem
from service.schemas import AdaptationPublic, GripperGraspExport, JobPublic

router = APIRouter(tags=["adaptation"])
AdaptationId = Annotated[str, Path(min_length=32, max_length=32, pattern="^[0-9a-f]{32}$")]


@router.post(
    "/adapt", response_model=AdaptationPublic,
    responses={202: {"model": JobPublic, "description": "Accepted (wait=false): poll Location."},
               **responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                           "mesh-implausible-size", "mesh-too-many-faces", "mesh-too-complex",
                           "cloud-unsupported-format",
                           "cloud-too-large", "cloud-too-many-points", "cloud-unparsable",
                           "cloud-invalid-intrinsics", "cloud-invalid-pose",
                           "cloud-reconstruction-failed", "cloud-unavailable", "not-found",
                           "no-demos", "demo-deleted", "overloaded", "timeout",
                           "storage-quota",
                           "memory-limit", "validation-error")},
)
async def adapt(
    runtime: RuntimeDep,
    response: Response,
    client: AnonymousClient,
    mesh: Annotated[UploadFile | None, File(
        description="The new object: stl, ply, obj, off or glb. Give exactly one of mesh, "
        "cloud and depth.")] = None,
    cloud: Annotated[UploadFile | None, File(
        description="Instead of mesh: a point cloud (.ply or .pcd with or without normals, "
        ".npy (n, 3) or (n, 6) points then normals) in the object's frame; reconstructed "
        "(see reconstruction), contacts only on observed surface.")] = None,
    depth: Annotated[list[UploadFile] | None, File(
        description="Instead of mesh: one or more depth images (.png 16-bit millimetres, "
        ".npy float metres; 0 = no return), with intrinsics and one camera_pose each.")]
    = None,
    intrinsics: Annotated[str | None, Form(
        description='Depth only: pinhole intrinsics JSON in pixels, e.g. {"fx": 554.3, '
        '"fy": 554.3, "cx": 319.5, "cy": 239.5}.',
        examples=['{"fx": 554.256, "fy": 554.256, "cx": 319.5, "cy": 239.5}'])] = None,
    camera_pose: Annotated[str | None, Form(
        description="Depth only: camera-to-world pose JSON, a 4x4 matrix (OpenCV camera frame: "
        "x right, y down, z forward), or a list of one per depth image, e.g. "
        "[[1,0,0,0],[0,-1,0,0],[0,0,-1,0.5],[0,0,0,1]] (looking down from 0.5 m).",
        examples=["[[1,0,0,0],[0,-1,0,0],[0,0,-1,0.5],[0,0,0,1]]"])] = None,
    reconstruction: Annotated[Literal["poisson", "ball_pivoting"], Form(
        description="Cloud and depth: surface reconstruction (screened Poisson or ball "
        "pivoting); the result's reconstruction says how much was observed.")] = "poisson",
    complete: Annotated[Literal["none", "revolution"], Form(
        description="Cloud and depth only: none (default), or revolution: complete a partial "
        "view by revolving its rotational profile about a fitted vertical axis (world +z: "
        "the camera pose must put the object upright) before reconstructing, so contacts may "
        "also lie on the unseen side of a cup, bottle or bowl. Such surface is inferred, not "
        "observed: every contact of the result then carries distance_to_observed (to the "
        "nearest observed point, never a revolved one) and observed (within 5 mm), the "
        "result's completion gives the fitted axis, the revolved share and "
        "contacts_inferred, and a warning names contacts on inferred surface.",
        examples=["revolution"])] = "none",
    k: Annotated[int, Form(ge=1, le=20, description="Candidates to try, nearest first.")] = 5,
    demo_id: Annotated[int | None, Form(ge=1, le=2**31 - 1,
                                        description="Adapt from this demo only.")] = None,
    category: Annotated[str | None, Form(max_length=100,
                                         description="Only demos of this category.")] = None,
    epsilon: Annotated[float, Form(gt=0, lt=1, description="Target epsilon_L1.")] = 0.01,
    friction: Annotated[float, Form(gt=0, le=10, description="Coulomb mu.")] = GRASP.friction,
    upright: Annotated[Literal["as_is", "pca", "auto"] | None, Form(
        description="auto: turn the upload into the best candidate demo's frame (any pose; "
        "the result's `alignment` gives the rotation, its confidence and symmetry; an upright "
        "upload is left upright); as_is: take the mesh as it stands (+z up, no alignment); "
        "pca: stand it on its principal axis first. Default: auto for mesh and cloud uploads, "
        "as_is for depth images, whose camera poses already put them in the world frame "
        "(+z up); the job's options give the mode used.")] = None,
    units: Annotated[Literal["auto", "m", "cm", "mm", "in"], Form(
        description="Length unit of the upload. auto: metres when the bounding-box diagonal is "
        "0.01-1.5, else centimetres or millimetres with a warning; an explicit unit converts. "
        "Results are in the upload's own units; an implausible size is 422 "
        "mesh-implausible-size.")] = "auto",
    label: Annotated[str | None, Form(max_length=100,
                                      description="Only demo grasps with this label.")] = None,
    seed: Annotated[int, Form(ge=0, le=2**31 - 1, description="Sampling seed.")] = 0,
    require_similar: Annotated[bool, Form(
        description="true: when no stored demo is similar (novelty.novel), adapt nothing and "
        "answer success false, outcome no_similar_demo.")] = False,
    labels: Annotated[list[str] | None, Form(
        max_length=20, description="Only demo grasps with these labels, in order of preference "
        "(repeat the field, or one comma-separated value); overrides label.")] = None,
    method: Annotated[Literal["default", "thesis"], Form(
        description="default, or thesis: the thesis's algorithm as written.")] = "default",
    gripper: Annotated[GripperName | None, Form(
        description="Also solve this gripper's configuration for the grasp (pose, width or "
                    "joints, pre-grasp; a grasp it cannot execute fails and the next candidate "
                    "is tried). Empty: contacts only.")] = None,
    simulate: Annotated[int, Form(ge=0, le=64, description="Physical validation: this many "
                                  "MuJoCo trials of the chosen gripper grasp (0: off; needs a "
                                  "parallel-jaw gripper); the result's simulation member.")] = 0,
    simulate_rank: Annotated[int, Form(
        ge=0, le=SIMULATE_RANK_FORM_MAX,
        description="Choose by simulation: this many seeded MuJoCo trials (seeded by seed) of "
        "every accepted grasp's gripper configuration, down the ranking until one holds in at "
        "least half of them; the best simulated grasp is reported (0: off; needs a "
        "parallel-jaw gripper). The result's simulation_ranking says which grasp was picked, "
        "its rate and Wilson interval. Each trial costs about 0.1 CPU s, so the job may take "
        "cpu_timeout longer.")] = 0,
    wait: Annotated[bool, Form(description="false: answer 202 at once with a job.")] = True,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> AdaptationPublic | JSONResponse:
    """Adapt a stored grasp to the uploaded mesh (retrieve, correspond, hill-climb, fall back)."""
    for name, value in (("simulate", simulate), ("simulate_rank", simulate_rank)):
        if value > 0 and gripper in (None, "three_finger"):
            raise Problem("validation-error", f"{name} needs a parallel-jaw gripper "
                          "(gripper=parallel_jaw, robotiq_2f85 or franka_hand)",
                          errors=[{"loc": ["body", name], "msg": "needs a parallel-jaw "
                                   "gripper", "type": "value_error"}])
    given = [name for name, v in (("mesh", mesh), ("cloud", cloud), ("depth", depth)) if v]
    if len(given) != 1:
        raise Problem("validation-error", "give exactly one of mesh, cloud and depth, got "
                      + (", ".join(given) or "none"),
                      errors=[{"loc": ["body", "mesh"], "msg": "exactly one of mesh, cloud, "
                               "depth", "type": "missing" if not given else "value_error"}])
    if complete != "none" and mesh is not None:
        raise Problem("validation-error", "complete applies to cloud and depth uploads only",
                      errors=[{"loc": ["body", "complete"], "msg": "cloud and depth only",
                               "type": "value_error"}])
    max_bytes = runtime.settings.max_upload_bytes
    if mesh is not None:
        upload = mesh

        def read() -> Awaitable[tuple[bytes, str]]:
            return read_mesh_upload(upload, format, max_bytes)
    else:
        def read() -> Awaitable[tuple[bytes, str]]:
            return read_cloud_upload(cloud=cloud, depth=depth, intrinsics=intrinsics,
                                     camera_pose=camera_pose, reconstruction=reconstruction,
                                     complete=complete,
                                     max_bytes=max_bytes)
    if upright is None:
        upright = default_upright(depth=bool(depth))
    request = AdaptRequest(k=k, demo_id=demo_id, category=category, epsilon=epsilon,
                           friction=friction, upright=upright, units=units, label=label,
                           seed=seed, require_similar=require_similar,
                           labels=split_labels(labels), method=method,
                           gripper=gripper, simulate=simulate, simulate_rank=simulate_rank,
                           complete=complete)
    submitted = await submit(runtime, request, read, wait=wait, client=client)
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


@router.get("/adaptations/{adaptation_id}/grasp.json", response_model=GripperGraspExport,
            responses=responses("not-found"))
def get_grasp_json(runtime: RuntimeDep, adaptation_id: AdaptationId) -> GripperGraspExport:
    """The adaptation's gripper grasp in the upload's frame, with a graspnetAPI-style row."""
    return GripperGraspExport.model_validate(grasp_export(runtime, adaptation_id))


@router.get("/adaptations/{adaptation_id}/grasp.npy", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}},
                             "description": "NumPy .npy: (2, 4, 4) float64, the grasp pose "
                                            "then the pre-grasp pose, upload frame."},
                       **responses("not-found")})
def get_grasp_npy(runtime: RuntimeDep, adaptation_id: AdaptationId) -> Response:
    """The gripper grasp's poses (grasp, pre-grasp) stacked as a (2, 4, 4) .npy array."""
    doc = grasp_export(runtime, adaptation_id)
    buf = io.BytesIO()
    np.save(buf, stacked_poses(doc["pose"], doc["pre_grasp"]), allow_pickle=False)
    return Response(buf.getvalue(), media_type="application/octet-stream", headers={
        "Content-Disposition": f'attachment; filename="{adaptation_id}-grasp.npy"'})
