"""Retrieval: stored demos ranked for an uploaded mesh (docs/retrieval.md), with novelty."""

from __future__ import annotations

import time
from typing import Annotated, Literal

from fastapi import APIRouter, File, Form, UploadFile
from fastapi.concurrency import run_in_threadpool

from service.api.deps import RuntimeDep
from service.api.forms import read_mesh_upload
from service.api.problems import responses
from service.catalog import retrieval
from service.jobs import compute
from service.schemas import RetrievePublic

router = APIRouter(tags=["retrieval"])


@router.post(
    "/retrieve", response_model=RetrievePublic,
    responses=responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                        "mesh-implausible-size", "mesh-too-many-faces", "mesh-too-complex",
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
    units: Annotated[Literal["auto", "m", "cm", "mm", "in"], Form(
        description="Length unit of the upload (auto: metres when plausible, else cm or mm "
        "with a warning); an implausible size is 422 mesh-implausible-size.")] = "auto",
) -> RetrievePublic:
    """Rank the stored demos (two-stage combined ranking, or SH distance) with novelty."""
    t0 = time.perf_counter()
    data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
    with runtime.pool.reserve():
        q = await runtime.pool.run(compute.query_descriptor, timeout=runtime.settings.cpu_timeout,
                                   data=data, fmt=fmt, limits=runtime.limits, units=units)
    index, table = runtime.require_index(), runtime.require_retrieval()
    warning = (q.units or {}).get("warning")
    found = await run_in_threadpool(
        lambda: retrieval.retrieve(runtime.db, index, table, descriptor=q.descriptor,
                                   features=q.features, k=k, category=category,
                                   mode=runtime.settings.retrieval,
                                   prefilter=runtime.settings.retrieval_prefilter,
                                   alpha=runtime.settings.novelty_alpha))
    return RetrievePublic(candidates=found.candidates, count=len(index),
                          seconds=time.perf_counter() - t0, retrieval=found.mode,
                          novelty=found.novelty, units=q.units,
                          warnings=[warning] if warning else [])
