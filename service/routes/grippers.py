"""Gripper models, and a gripper's configuration for picked contacts (the ``/author`` page)."""

from __future__ import annotations

import json
import math
from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from service.api.deps import RuntimeDep
from service.api.forms import grasps_form, read_mesh_upload
from service.api.problems import responses
from service.jobs import compute
from service.jobs.requests import GripperName
from service.problems import Problem
from service.schemas import GRASP_EXAMPLE, GripperSolvePublic, GrippersPublic

router = APIRouter(prefix="/grippers", tags=["grippers"])


@router.get("", response_model=GrippersPublic)
def list_grippers() -> GrippersPublic:
    """The built-in gripper models with their strokes and how many contacts to pick for each."""
    return GrippersPublic.model_validate({"data": compute.gripper_models()})


@router.post(
    "/solve", response_model=GripperSolvePublic,
    responses=responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                        "grasp-invalid", "contact-off-surface", "overloaded", "timeout",
                        "validation-error"),
)
async def solve_gripper(
    runtime: RuntimeDep,
    mesh: Annotated[UploadFile, File(description="Mesh file: stl, ply, obj, off or glb.")],
    grasp: Annotated[str | UploadFile, Form(
        description="The contacts the gripper should make (grasp JSON with contacts: two pad "
        "contacts for a parallel jaw, fingertips for the hand).",
        examples=[json.dumps(GRASP_EXAMPLE)])],
    gripper: Annotated[GripperName, Form(description="Gripper model (GET /grippers).")],
    approach: Annotated[list[float] | None, Form(
        min_length=3, max_length=3, description="Preferred approach direction (palm into the "
        "object) in the mesh's frame: three repeated fields x, y, z; default: the solver's "
        "(from the centre of mass side).")] = None,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> GripperSolvePublic:
    """Solve a collision-free gripper configuration realising the contacts: pose, opening,
    where it touches, its collision boxes; not valid is an answer (failure says why)."""
    (item,) = await grasps_form(grasp, field="grasp", single=True)
    if isinstance(item, dict) and item.get("gripper") is not None:
        raise Problem("grasp-invalid", "grasp: give the contacts to solve for, not a gripper "
                      "grasp")
    if approach is not None and not (all(math.isfinite(a) for a in approach)
                                     and math.hypot(*approach) > 1e-9):
        raise Problem("validation-error", "approach must be a finite non-zero direction")
    with runtime.pool.reserve():  # before reading: at most `capacity` uploads held in memory
        data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
        out = await runtime.pool.run(
            compute.gripper_solve, timeout=runtime.settings.cpu_timeout, data=data, fmt=fmt,
            limits=runtime.limits, model=gripper, grasp=item, approach=approach)
    return GripperSolvePublic(**out)
