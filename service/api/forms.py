"""Form fields of the API: mesh uploads and grasp JSON, parsed into problems when bad."""

from __future__ import annotations

import json
from pathlib import PurePath
from typing import Any

from fastapi import UploadFile

from graspcore.errors import GraspError, GraspSpecError
from graspcore.grasp import parse_grasp, parse_grasps
from graspcore.grippers.demo import parse_gripper_spec
from graspcore.mesh_io import normalise_format
from service.problems import Problem, from_grasp_error


def mesh_format(upload: UploadFile, declared: str | None) -> str:
    """The mesh format: the ``format`` field if given, else the file name's suffix (415 if bad)."""
    suffix = PurePath(upload.filename or "").suffix
    try:
        return normalise_format(declared or suffix or "")
    except GraspError as exc:
        raise from_grasp_error(exc) from None


async def read_mesh_upload(upload: UploadFile, declared: str | None, max_bytes: int) -> tuple[
    bytes, str
]:
    """(bytes, format) of an uploaded mesh; 415 for a format off the list, 413 when too big."""
    fmt = mesh_format(upload, declared)
    data = await upload.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise Problem("mesh-too-large", f"the mesh file is larger than {max_bytes} bytes")
    if not data.strip():
        raise Problem("mesh-empty", "the mesh file is empty")
    return data, fmt


MAX_GRASPS = 64
"""Most grasps one request may carry: each costs a quality computation (tens of ms), so a list
of thousands would hold a worker past its time limit (504) instead of being refused (422)."""


def _gripper_item(g: Any) -> bool:
    return isinstance(g, dict) and g.get("gripper") is not None


def check_grasp(g: Any, *, where: str) -> None:
    """Validate one grasp JSON item: contacts, or a ``gripper`` grasp
    (:func:`graspcore.grippers.demo.parse_gripper_spec`)."""
    if not _gripper_item(g):
        parse_grasp(g, where=where)
        return
    # the label's checks, with placeholder contacts
    parse_grasp({"label": g.get("label", ""), "contacts": [{"position": [0, 0, 0]}] * 2},
                where=where)
    if g.get("contacts") is not None:
        raise GraspSpecError(f"{where}: give contacts or gripper, not both")
    parse_gripper_spec(g["gripper"], where=f"{where}.gripper")


def check_grasps(obj: Any, *, where: str) -> None:
    """:func:`graspcore.grasp.parse_grasps`, where items may be gripper grasps."""
    if _gripper_item(obj):
        check_grasp(obj, where=where)
    elif isinstance(obj, list) and any(_gripper_item(g) for g in obj):
        for i, g in enumerate(obj):
            check_grasp(g, where=f"{where}[{i}]")
    else:
        parse_grasps(obj, where=where)


def grasps_field(text: str, *, field: str, single: bool = False) -> list[Any]:
    """Parse a form field holding grasp JSON; 422 naming the field (and the path inside it)."""
    try:
        obj = json.loads(text)
    except ValueError as exc:  # JSONDecodeError, or an integer past Python's 4300 digits
        raise Problem("grasp-invalid", f"{field} is not valid JSON: {exc}") from None
    except RecursionError:  # json's C scanner recurses once per nesting level
        raise Problem("grasp-invalid", f"{field} is nested too deeply") from None
    if isinstance(obj, list) and len(obj) > MAX_GRASPS:
        raise Problem("grasp-invalid",
                      f"{field} holds {len(obj)} grasps; at most {MAX_GRASPS} per request")
    try:
        check_grasps(obj, where=field)
    except GraspError as exc:
        raise from_grasp_error(exc) from None
    items = [obj] if isinstance(obj, dict) else list(obj)
    if single and len(items) != 1:
        raise Problem("grasp-invalid", f"{field} must hold exactly one grasp, got {len(items)}")
    return items
