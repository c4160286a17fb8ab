"""A mesh's surface as JSON, for picking grasp contacts on it in the browser (``/author``)."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, File, Form, Response, UploadFile

from service.api.deps import RuntimeDep
from service.api.forms import read_mesh_upload
from service.api.problems import responses
from service.jobs import compute
from service.schemas import SurfacePublic

router = APIRouter(tags=["surface"])


@router.post(
    "/surface", response_model=SurfacePublic,
    responses=responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                        "overloaded", "timeout", "validation-error"),
)
async def surface(
    runtime: RuntimeDep,
    mesh: Annotated[UploadFile, File(description="Mesh file: stl, ply, obj, off or glb.")],
    spacing: Annotated[float, Form(
        gt=0.001, le=10, description="Split edges longer than this fraction of rho (the "
        "largest distance from the centre of mass to a vertex): the picking resolution.")] = 0.05,
    max_faces: Annotated[int, Form(
        ge=1000, le=500_000, description="Stop splitting at this many faces.")] = 40_000,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> SurfacePublic:
    """Vertices, faces and outward vertex normals to pick contacts on (edges split to spacing)."""
    with runtime.pool.reserve():  # before reading: at most `capacity` uploads held in memory
        data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
        out = await runtime.pool.run(
            compute.surface, timeout=runtime.settings.cpu_timeout, data=data, fmt=fmt,
            limits=runtime.limits, spacing=spacing, max_faces=max_faces)
    # tens of thousands of vertices: serialise once, without validating the model again
    return Response(json.dumps(out), media_type="application/json")  # type: ignore[return-value]
