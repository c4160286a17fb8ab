"""Grasp quality of a grasp on an uploaded mesh."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from graspcore.constants import GRASP
from service.api.deps import RuntimeDep
from service.api.forms import grasps_form, read_mesh_upload
from service.api.problems import responses
from service.jobs import compute
from service.schemas import GRASP_EXAMPLE, QualityPublic

router = APIRouter(tags=["quality"])


@router.post(
    "/quality", response_model=QualityPublic,
    responses=responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                        "grasp-invalid", "contact-off-surface", "overloaded", "timeout",
                        "validation-error"),
)
async def quality(
    runtime: RuntimeDep,
    mesh: Annotated[UploadFile, File(description="Mesh file: stl, ply, obj, off or glb.")],
    grasp: Annotated[str | UploadFile, Form(
        description="One grasp (grasp JSON): a string field or a JSON file part.",
        examples=[json.dumps(GRASP_EXAMPLE)])],
    friction: Annotated[float, Form(gt=0, le=10)] = GRASP.friction,
    cone_edges: Annotated[int, Form(ge=3, le=64)] = GRASP.cone_edges,
    linf: Annotated[bool | None, Form(
        description="Compute epsilon_Linf; default: when the grasp has at most "
        "GRASPDB_LINF_MAX_CONTACTS contacts (its cost grows as 9^contacts).")] = None,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> QualityPublic:
    """Ferrari-Canny epsilon_L1, epsilon_Linf and force closure of one grasp."""
    (item,) = await grasps_form(grasp, field="grasp", single=True)
    with runtime.pool.reserve():  # before reading: at most `capacity` uploads held in memory
        data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
        out = await runtime.pool.run(
            compute.quality, timeout=runtime.settings.cpu_timeout, data=data, fmt=fmt,
            grasp=item, limits=runtime.limits, friction=friction, cone_edges=cone_edges,
            linf=linf, linf_max_contacts=runtime.settings.linf_max_contacts)
    return QualityPublic(**out)
