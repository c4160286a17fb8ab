"""Demonstration objects and their grasps."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, File, Form, Path, Query, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool

from service.api.deps import RuntimeDep, SessionDep, WriterKey
from service.api.forms import grasps_form, read_mesh_upload
from service.api.problems import responses
from service.catalog import demos as catalog
from service.jobs import compute
from service.schemas import GRASP_EXAMPLE, DemoPublic, DemosPublic, GraspCreate, GraspPublic
from service.storage import repository as repo

router = APIRouter(prefix="/demos", tags=["demos"])

DemoId = Annotated[int, Path(ge=1, le=2**31 - 1, description="Demo id.")]
MEDIA_TYPES = {"stl": "model/stl", "ply": "application/x-ply", "obj": "model/obj",
               "off": "application/x-off", "glb": "model/gltf-binary"}
MESH_PROBLEMS = ("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                 "mesh-too-many-faces", "mesh-too-complex", "grasp-invalid")


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=DemoPublic, dependencies=[WriterKey],
    responses=responses(*MESH_PROBLEMS, "demo-duplicate", "unauthorized", "overloaded",
                        "timeout", "validation-error"),
)
async def create_demo(
    runtime: RuntimeDep,
    response: Response,
    mesh: Annotated[UploadFile, File(description="Mesh file: stl, ply, obj, off or glb.")],
    grasps: Annotated[str | UploadFile, Form(
        description="Grasp JSON, one grasp or a list: a string field or a JSON file part.",
        examples=[json.dumps([GRASP_EXAMPLE])])],
    name: Annotated[str, Form(min_length=1, max_length=200, examples=["mug-a"])],
    category: Annotated[str, Form(min_length=1, max_length=100, examples=["mug"])],
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.",
                                       examples=["ply"])] = None,
) -> DemoPublic:
    """Store a demo: mesh, grasps (with their qualities), descriptor and features, all at once."""
    items = await grasps_form(grasps, field="grasps")
    s, pool = runtime.settings, runtime.writes  # writes' own lane: never behind adaptations
    with pool.reserve():  # before reading: at most `capacity` uploads held in memory
        data, fmt = await read_mesh_upload(mesh, format, s.max_upload_bytes)
        facts = await pool.run(compute.mesh_facts, timeout=s.cpu_timeout, data=data, fmt=fmt,
                               limits=runtime.limits)
        await run_in_threadpool(catalog.check_duplicate, runtime.db, facts["content_hash"])
        prepared = await pool.run(
            compute.prepare_demo, timeout=s.cpu_timeout, data=data, fmt=fmt, grasps=items,
            limits=runtime.limits, demo_samples=s.demo_samples,
            linf_max_contacts=s.linf_max_contacts)
    demo = await run_in_threadpool(catalog.store_demo, runtime.db, runtime.index, name=name,
                                   category=category, data=data, fmt=fmt, prepared=prepared)
    response.headers["Location"] = f"/demos/{demo.id}"
    return demo


@router.get("", response_model=DemosPublic, responses=responses("validation-error"))
def list_demos(
    session: SessionDep,
    skip: Annotated[int, Query(ge=0, le=2**31, description="Demos to skip.")] = 0,
    limit: Annotated[int, Query(ge=1, le=200, description="Page size.")] = 50,
    category: Annotated[str | None, Query(max_length=100)] = None,
) -> DemosPublic:
    """List demos, oldest first, optionally of one category."""
    page = repo.list_demo_page(session, skip=skip, limit=limit, category=category)
    # already validated: serialise once, without FastAPI validating the model a second time
    return Response(page.model_dump_json(), media_type="application/json")  # type: ignore[return-value]


@router.get("/{demo_id}", response_model=DemoPublic, responses=responses("not-found"))
def get_demo(session: SessionDep, demo_id: DemoId) -> DemoPublic:
    """One demo with its grasps."""
    demo = repo.get_demo(session, demo_id=demo_id)
    if demo is None:
        raise catalog.not_found(demo_id)
    return repo.demo_public(demo)


@router.get(
    "/{demo_id}/mesh", response_class=Response, responses={
        200: {"content": {t: {} for t in MEDIA_TYPES.values()}, "description": "The mesh file."},
        **responses("not-found"),
    },
)
def get_demo_mesh(session: SessionDep, demo_id: DemoId) -> Response:
    """The original mesh bytes as uploaded."""
    found = repo.demo_mesh(session, demo_id=demo_id)
    if found is None:
        raise catalog.not_found(demo_id)
    data, fmt = found
    return Response(data, media_type=MEDIA_TYPES.get(fmt, "application/octet-stream"),
                    headers={"Content-Disposition": f'attachment; filename="demo-{demo_id}.{fmt}"'})


@router.delete("/{demo_id}", status_code=status.HTTP_204_NO_CONTENT, dependencies=[WriterKey],
               responses=responses("not-found", "unauthorized"))
def delete_demo(runtime: RuntimeDep, demo_id: DemoId) -> Response:
    """Delete a demo with its grasps and cached features."""
    catalog.delete_demo(runtime.db, runtime.index, demo_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post(
    "/{demo_id}/grasps", status_code=status.HTTP_201_CREATED, response_model=GraspPublic,
    dependencies=[WriterKey],
    responses=responses("not-found", "grasp-invalid", "contact-off-surface", "unauthorized",
                        "overloaded", "timeout"),
)
async def add_grasp(
    runtime: RuntimeDep, demo_id: DemoId, grasp: GraspCreate, response: Response
) -> GraspPublic:
    """Add a grasp to a stored demo (its quality is computed and its features refreshed)."""
    demo = await run_in_threadpool(catalog.load_demo, runtime.db, demo_id)
    s = runtime.settings
    with runtime.writes.reserve():
        prepared = await runtime.writes.run(
            compute.prepare_demo, timeout=s.cpu_timeout, data=demo.mesh, fmt=demo.mesh_format,
            grasps=[grasp.model_dump(exclude_none=True)], limits=runtime.limits,
            demo_samples=s.demo_samples, existing_contacts=demo.contact_positions(),
            with_descriptor=False, linf_max_contacts=s.linf_max_contacts)
    out = await run_in_threadpool(catalog.store_grasp, runtime.db, demo_id, prepared)
    response.headers["Location"] = f"/demos/{demo_id}"
    return out
