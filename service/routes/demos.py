"""Demonstration objects and their grasps."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, File, Form, Path, Query, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from sqlalchemy.exc import IntegrityError

from service import repository as repo
from service import tasks
from service.deps import RuntimeDep, SessionDep, WriterKey
from service.problems import Problem, responses
from service.runtime import Runtime
from service.schemas import GRASP_EXAMPLE, DemoPublic, DemosPublic, GraspCreate, GraspPublic
from service.uploads import grasps_field, read_mesh_upload

router = APIRouter(prefix="/demos", tags=["demos"])

DemoId = Annotated[int, Path(ge=1, le=2**31 - 1, description="Demo id.")]
MEDIA_TYPES = {"stl": "model/stl", "ply": "application/x-ply", "obj": "model/obj",
               "off": "application/x-off", "glb": "model/gltf-binary"}
MESH_PROBLEMS = ("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable", "grasp-invalid")


def _not_found(demo_id: int) -> Problem:
    return Problem("not-found", f"no demo with id {demo_id}")


def _duplicate(existing: repo.Demo) -> Problem:
    return Problem(
        "demo-duplicate",
        f"this mesh is already stored as demo {existing.id} ({existing.name!r}, "
        f"category {existing.category!r})",
        existing={"id": existing.id, "name": existing.name, "category": existing.category,
                  "href": f"/demos/{existing.id}"},
    )


def store_demo(
    runtime: Runtime, *, name: str, category: str, data: bytes, fmt: str, prepared: dict
) -> DemoPublic:
    """Commit a prepared demo in one transaction (409 if its mesh is already stored)."""
    try:
        with runtime.db.write_session() as s:
            existing = repo.get_demo_by_hash(s, content_hash=prepared["content_hash"])
            if existing is not None:
                raise _duplicate(existing)
            demo = repo.create_demo(s, name=name, category=category, mesh_format=fmt,
                                    mesh_bytes=data, prepared=prepared)
            demo_id = demo.id
    except IntegrityError:  # a concurrent upload of the same mesh won the race
        with runtime.db.read_session() as s:
            existing = repo.get_demo_by_hash(s, content_hash=prepared["content_hash"])
        if existing is None:
            raise
        raise _duplicate(existing) from None
    if runtime.index is not None and prepared["descriptor"] is not None:
        runtime.index.add(demo_id, prepared["descriptor"])
    with runtime.db.read_session() as s:
        stored = repo.get_demo(s, demo_id=demo_id)
        if stored is None:  # deleted in the instant since the commit
            raise _not_found(demo_id)
        return repo.demo_public(stored)


def _check_duplicate(runtime: Runtime, content_hash: str) -> None:
    with runtime.db.read_session() as s:
        existing = repo.get_demo_by_hash(s, content_hash=content_hash)
        if existing is not None:
            raise _duplicate(existing)


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=DemoPublic, dependencies=[WriterKey],
    responses=responses(*MESH_PROBLEMS, "demo-duplicate", "unauthorized", "overloaded",
                        "timeout", "validation-error"),
)
async def create_demo(
    runtime: RuntimeDep,
    response: Response,
    mesh: Annotated[UploadFile, File(description="Mesh file: stl, ply, obj, off or glb.")],
    grasps: Annotated[str, Form(description="Grasp JSON: one grasp or a list.",
                                examples=[json.dumps([GRASP_EXAMPLE])])],
    name: Annotated[str, Form(min_length=1, max_length=200, examples=["mug-a"])],
    category: Annotated[str, Form(min_length=1, max_length=100, examples=["mug"])],
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.",
                                       examples=["ply"])] = None,
) -> DemoPublic:
    """Store a demo: mesh, grasps (with their qualities), descriptor and features, all at once."""
    items = grasps_field(grasps, field="grasps")
    with runtime.pool.reserve():  # before reading: at most `capacity` uploads held in memory
        data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
        facts = await runtime.pool.run(tasks.mesh_facts, data, fmt, runtime.limits,
                                       timeout=runtime.settings.cpu_timeout)
        await run_in_threadpool(_check_duplicate, runtime, facts["content_hash"])
        prepared = await runtime.pool.run(
            tasks.prepare_demo, data, fmt, items, runtime.limits, runtime.settings.demo_samples,
            None, True, runtime.settings.linf_max_contacts, timeout=runtime.settings.cpu_timeout,
        )
    demo = await run_in_threadpool(store_demo, runtime, name=name, category=category, data=data,
                                   fmt=fmt, prepared=prepared)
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
        raise _not_found(demo_id)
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
        raise _not_found(demo_id)
    data, fmt = found
    return Response(data, media_type=MEDIA_TYPES.get(fmt, "application/octet-stream"),
                    headers={"Content-Disposition": f'attachment; filename="demo-{demo_id}.{fmt}"'})


@router.delete("/{demo_id}", status_code=status.HTTP_204_NO_CONTENT, dependencies=[WriterKey],
               responses=responses("not-found", "unauthorized"))
def delete_demo(runtime: RuntimeDep, demo_id: DemoId) -> Response:
    """Delete a demo with its grasps and cached features."""
    with runtime.db.write_session() as s:
        demo = repo.get_demo(s, demo_id=demo_id)
        if demo is None:
            raise _not_found(demo_id)
        repo.delete_demo(s, demo=demo)
    if runtime.index is not None:
        runtime.index.remove(demo_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


def _demo_for_grasp(runtime: Runtime, demo_id: int) -> tuple[bytes, str, list]:
    with runtime.db.read_session() as s:
        demo = repo.get_demo(s, demo_id=demo_id)
        if demo is None:
            raise _not_found(demo_id)
        existing = [[c["position"] for c in g.contacts] for g in demo.grasps]
        found = repo.demo_mesh(s, demo_id=demo_id)
        assert found is not None
        return found[0], found[1], existing


def _store_grasp(runtime: Runtime, demo_id: int, prepared: dict) -> GraspPublic:
    with runtime.db.write_session() as s:
        demo = repo.get_demo(s, demo_id=demo_id)
        if demo is None:  # deleted meanwhile
            raise _not_found(demo_id)
        (grasp,) = repo.add_grasps(s, demo=demo, records=prepared["grasps"],
                                   features=prepared["features"],
                                   feature_version=prepared["feature_version"])
        return GraspPublic.model_validate(grasp)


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
    data, fmt, existing = await run_in_threadpool(_demo_for_grasp, runtime, demo_id)
    with runtime.pool.reserve():
        prepared = await runtime.pool.run(
            tasks.prepare_demo, data, fmt, [grasp.model_dump(exclude_none=True)], runtime.limits,
            runtime.settings.demo_samples, existing, False, runtime.settings.linf_max_contacts,
            timeout=runtime.settings.cpu_timeout,
        )
    out = await run_in_threadpool(_store_grasp, runtime, demo_id, prepared)
    response.headers["Location"] = f"/demos/{demo_id}"
    return out
