"""Form fields of the API: mesh uploads and grasp JSON, parsed into problems when bad."""

from __future__ import annotations

import json
from pathlib import PurePath
from typing import Any

from fastapi import UploadFile

from graspcore.errors import GraspError
from graspcore.grippers.demo import check_grasps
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
