"""Gripper configurations on their own: ``POST /grasps/solve`` (issue #15); the built-in
models: ``GET /grippers`` (the ``/author`` page's gripper choice)."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile

from graspcore.grippers.mjcf import MAX_MJCF_BYTES
from service.api.deps import RuntimeDep
from service.api.forms import grasps_form, read_mesh_upload
from service.api.problems import responses
from service.jobs import compute
from service.jobs.requests import GripperName
from service.problems import Problem
from service.schemas import GRASP_EXAMPLE, GripperSolvePublic, GrippersPublic

router = APIRouter(tags=["grippers"])


@router.get("/grippers", response_model=GrippersPublic)
def list_grippers() -> GrippersPublic:
    """The built-in gripper models with their strokes and how many contacts to pick for each."""
    return GrippersPublic.model_validate({"data": compute.gripper_models()})


def _approach(text: str | None) -> list[float] | None:
    if text is None or not text.strip():
        return None
    try:
        value = json.loads(text)
    except ValueError:
        value = None
    if not (isinstance(value, list) and len(value) == 3
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
        raise Problem("validation-error", "approach must be a JSON list of three numbers, "
                      "e.g. [0, 0, -1] (top-down)")
    if sum(float(v) ** 2 for v in value) < 1e-24 or not all(abs(float(v)) < 1e300
                                                           for v in value):
        raise Problem("validation-error", "approach must be a finite non-zero vector")
    return [float(v) for v in value]


@router.post(
    "/grasps/solve", response_model=GripperSolvePublic,
    responses=responses("mesh-unsupported-format", "mesh-too-large", "mesh-unparsable",
                        "grasp-invalid", "contact-off-surface", "gripper-invalid", "overloaded",
                        "timeout", "validation-error"),
)
async def solve_grasp(
    runtime: RuntimeDep,
    mesh: Annotated[UploadFile, File(description="The object: stl, ply, obj, off or glb, in "
                                     "the frame the pose is wanted in.")],
    grasp: Annotated[str | UploadFile, Form(
        description="One contact grasp (grasp JSON): a string field or a JSON file part.",
        examples=[json.dumps(GRASP_EXAMPLE)])],
    gripper: Annotated[GripperName | None, Form(
        description="A built-in model (give this or gripper_mjcf).")] = None,
    gripper_mjcf: Annotated[UploadFile | None, File(
        description=f"The user's own parallel-jaw gripper as MJCF (at most {MAX_MJCF_BYTES} "
        "bytes; sites pad_left/pad_right, one joint actuator; no include or asset files). See "
        "README 'Grippers'.")] = None,
    approach: Annotated[str | None, Form(
        max_length=200, description="Preferred approach direction (palm into the object), "
        "JSON [x, y, z]; default: towards the object's centre of mass.",
        examples=["[0, 0, -1]"])] = None,
    format: Annotated[str | None, Form(description="Mesh format when the file name has none.")]
    = None,
) -> GripperSolvePublic:
    """The gripper's pose (4x4, grasp frame -> mesh frame: x closing axis, z approach, origin
    between the pads or at the palm), width or joints, pre-grasp and the contacts it makes,
    collision-free on the way in; or why none exists."""
    if (gripper is None) == (gripper_mjcf is None):
        raise Problem("validation-error", "give exactly one of gripper (a built-in model) and "
                      "gripper_mjcf (an MJCF file part)")
    hint = _approach(approach)
    (item,) = await grasps_form(grasp, field="grasp", single=True)
    mjcf: bytes | None = None
    if gripper_mjcf is not None:
        mjcf = await gripper_mjcf.read(MAX_MJCF_BYTES + 1)
        if len(mjcf) > MAX_MJCF_BYTES:
            raise Problem("gripper-invalid", f"gripper_mjcf is larger than {MAX_MJCF_BYTES} "
                          "bytes")
    with runtime.pool.reserve():
        data, fmt = await read_mesh_upload(mesh, format, runtime.settings.max_upload_bytes)
        out = await runtime.pool.run(
            compute.solve_gripper, timeout=runtime.settings.cpu_timeout, data=data, fmt=fmt,
            grasp=item, limits=runtime.limits, gripper=gripper, mjcf=mjcf, approach=hint)
    return GripperSolvePublic(**out)
