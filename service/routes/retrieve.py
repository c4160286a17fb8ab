"""Retrieval: stored demos ranked by shape-descriptor distance to an uploaded mesh."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import select

from service import tasks
from service.deps import RuntimeDep
from service.models import Demo
from service.problems import Problem, responses
from service.runtime import Runtime, retrieval_available
from service.schemas import CandidatePublic, RetrievePublic
from service.uploads import read_mesh_upload

router = APIRouter(tags=["retrieval"])


def available() -> bool:
    return retrieval_available()


def candidates(runtime: Runtime, vector: bytes, k: int, category: str | None = None
               ) -> list[CandidatePublic]:
    """The k nearest stored demos (optionally of one category) with their names."""
    if runtime.index is None:
        raise Problem("not-ready", "the descriptor index is not loaded")
    runtime.sync_index()  # demos another process stored are candidates too
    if getattr(runtime.index, "filters_category", False):  # pgvector filters in the database
        ranked = runtime.index.query(vector, k, category=category)  # type: ignore[call-arg]
    else:
        ranked = runtime.index.query(vector, len(runtime.index) if category else k)
    if not ranked:
        return []
    with runtime.db.read_session() as s:
        rows = s.execute(select(Demo.id, Demo.name, Demo.category).where(
            Demo.id.in_([i for i, _ in ranked]))).all()
    info = {r.id: r for r in rows}
    out = [CandidatePublic(demo_id=i, name=info[i].name, category=info[i].category, distance=d)
           for i, d in ranked if i in info and (category is None or info[i].category == category)]
    return out[:k]


@router.post(
    "/retrieve", response_model=RetrievePublic,
    responses=responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                        "overloaded", "timeout", "validation-error"),
)
async def retrieve(
    runtime: RuntimeDep,
    mesh: Annotated[UploadFile, File(description="Query mesh: stl, ply, obj, off or glb.")],
    k: Annotated[int, Form(ge=1, le=100, description="Number of candidates.")] = 5,
    category: Annotated[str | None, Form(max_length=100, description="Only this category.")]
    = None,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> RetrievePublic:
    """Rank the stored demos by L2 distance between spherical-harmonic shape descriptors."""
    t0 = time.perf_counter()
    data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
    with runtime.pool.reserve():
        q = await runtime.pool.run(tasks.query_descriptor, data, fmt, runtime.limits,
                                   timeout=runtime.settings.cpu_timeout)
    found = await run_in_threadpool(candidates, runtime, q["descriptor"], k, category)
    return RetrievePublic(candidates=found, count=len(runtime.index or ()),
                          seconds=time.perf_counter() - t0)
