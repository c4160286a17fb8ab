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


MAX_GRASP_BYTES = 1024 * 1024
"""Largest grasp JSON accepted as a file part (64 grasps of 16 contacts are ~100 kB)."""


def grasp_usage(field: str) -> str:
    """How to send grasp JSON in ``field``: the hint every grasp-JSON 422 ends with."""
    return (f"send {field} as a JSON file part (curl -F {field}=@grasp.json) or as a string "
            f"field (curl -F '{field}=<grasp.json', or -F '{field}={{\"contacts\": [...]}}')")


def field_hint(field: str) -> str | None:
    """How to send the form field ``field`` right, for a validation problem about it."""
    if field in ("grasps", "grasp"):
        return grasp_usage(field)
    if field == "mesh":
        return "send the mesh as a file part (curl -F mesh=@object.ply)"
    return None


async def grasps_form(value: str | UploadFile, *, field: str, single: bool = False) -> list[Any]:
    """Parse grasp JSON sent as a string field or as an uploaded file part (422 when bad)."""
    if isinstance(value, str):
        return grasps_field(value, field=field, single=single)
    data = await value.read(MAX_GRASP_BYTES + 1)
    if len(data) > MAX_GRASP_BYTES:
        raise Problem("grasp-invalid", f"the {field} file is larger than {MAX_GRASP_BYTES} bytes")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise Problem("grasp-invalid", f"the {field} file is not UTF-8 text; "
                      + grasp_usage(field)) from None
    return grasps_field(text, field=field, single=single)


def grasps_field(text: str, *, field: str, single: bool = False) -> list[Any]:
    """Parse a form field holding grasp JSON; 422 naming the field (and the path inside it)."""
    try:
        obj = json.loads(text)
    except ValueError as exc:  # JSONDecodeError, or an integer past Python's 4300 digits
        raise Problem("grasp-invalid",
                      f"{field} is not valid JSON ({exc}); {grasp_usage(field)}") from None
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


MAX_LABELS = 20
"""Most labels ``POST /adapt`` takes in its ``labels`` field."""


def split_labels(values: list[str] | None) -> tuple[str, ...] | None:
    """The ``labels`` form field (repeated, or comma-separated) as labels in order; a 422
    validation problem when one is empty, too long, or there are too many."""
    if values is None:
        return None
    out = tuple(x.strip() for v in values for x in v.split(","))
    if not out or any(not x or len(x) > 100 for x in out) or len(out) > MAX_LABELS:
        raise Problem("validation-error",
                      f"labels must be 1 to {MAX_LABELS} non-empty labels of at most 100 "
                      f"characters, got {list(out)!r}")
    return out


CLOUD_SUFFIXES = ("ply", "pcd", "npy")
DEPTH_SUFFIXES = ("png", "npy")


def _suffix(upload: UploadFile, allowed: tuple[str, ...], field: str) -> str:
    fmt = PurePath(upload.filename or "").suffix.lower().lstrip(".")
    if fmt not in allowed:
        raise Problem("cloud-unsupported-format",
                      f"{field} file {upload.filename!r}: the name must end in one of "
                      f"{', '.join('.' + a for a in allowed)}")
    return fmt


def _json_field(text: str | None, field: str) -> Any:
    if text is None:
        raise Problem("validation-error", f"{field} is required with depth images",
                      errors=[{"loc": ["body", field], "msg": "required", "type": "missing"}])
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise Problem("validation-error", f"{field} is not valid JSON: {exc}",
                      errors=[{"loc": ["body", field], "msg": "invalid JSON",
                               "type": "json_invalid"}]) from None


def depth_cameras(intrinsics: str | None, camera_pose: str | None, n_images: int
                  ) -> tuple[tuple[float, float, float, float], list[Any]]:
    """``intrinsics`` JSON ``{fx, fy, cx, cy}`` and ``camera_pose`` JSON (one 4x4, or a list of
    one 4x4 per depth image) validated; 422 problems naming the field."""
    from service.jobs.uploads import check_depth_cameras

    intr = _json_field(intrinsics, "intrinsics")
    if not isinstance(intr, dict) or not {"fx", "fy", "cx", "cy"} <= set(intr):
        raise Problem("cloud-invalid-intrinsics",
                      'intrinsics must be a JSON object {"fx": ..., "fy": ..., "cx": ..., '
                      '"cy": ...} in pixels')
    values = (intr["fx"], intr["fy"], intr["cx"], intr["cy"])
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        raise Problem("cloud-invalid-intrinsics", "intrinsics fx, fy, cx, cy must be numbers")
    poses = _json_field(camera_pose, "camera_pose")
    if isinstance(poses, list) and len(poses) == 4 and all(
            isinstance(r, list) and len(r) == 4 and all(not isinstance(x, list) for x in r)
            for r in poses):
        poses = [poses]  # one 4x4 matrix
    if not isinstance(poses, list) or len(poses) != n_images:
        raise Problem("cloud-invalid-pose",
                      f"camera_pose must hold one 4x4 camera-to-world matrix per depth image "
                      f"({n_images}), got {len(poses) if isinstance(poses, list) else 'none'}")
    try:
        check_depth_cameras([float(v) for v in values], poses)
    except GraspError as exc:
        raise from_grasp_error(exc) from None
    except (TypeError, ValueError):
        raise Problem("cloud-invalid-pose", "camera_pose entries must be 4x4 number arrays"
                      ) from None
    return (float(values[0]), float(values[1]), float(values[2]), float(values[3])), poses


async def read_cloud_upload(*, cloud: UploadFile | None, depth: list[UploadFile] | None,
                            intrinsics: str | None, camera_pose: str | None,
                            reconstruction: str, max_bytes: int, complete: str = "none"
                            ) -> tuple[bytes, str]:
    """(bundle bytes, ``"cloud"``) of a point-cloud upload (see :mod:`service.jobs.uploads`);
    413 past ``max_bytes`` in all, 415 for a file name off the lists, 422 for bad cameras."""
    from service.jobs.uploads import CLOUD_FORMAT, CloudUpload

    files: list[tuple[bytes, str]] = []
    uploads = [cloud] if cloud is not None else list(depth or [])
    total = 0
    for up in uploads:
        fmt = _suffix(up, CLOUD_SUFFIXES if cloud is not None else DEPTH_SUFFIXES,
                      "cloud" if cloud is not None else "depth")
        data = await up.read(max_bytes - total + 1)
        total += len(data)
        if total > max_bytes:
            raise Problem("cloud-too-large", f"the point-cloud upload is larger than "
                          f"{max_bytes} bytes")
        if not data.strip():
            raise Problem("cloud-empty", f"the file {up.filename!r} is empty")
        files.append((data, fmt))
    if cloud is not None:
        bundle = CloudUpload("cloud", tuple(files), reconstruction=reconstruction,
                             complete=complete)
    else:
        intr, poses = depth_cameras(intrinsics, camera_pose, len(files))
        bundle = CloudUpload("depth", tuple(files), intrinsics=intr,
                             poses=tuple(tuple(tuple(float(x) for x in row) for row in p)
                                         for p in poses),
                             reconstruction=reconstruction, complete=complete)
    return bundle.to_bytes(), CLOUD_FORMAT


def simulation_grasp_field(text: str, gripper: str, *, field: str = "grasp") -> Any:
    """Parse the grasp JSON of ``POST /simulate`` (a gripper grasp or contacts) and check it and
    the gripper without the mesh: 422 ``grasp-invalid`` / ``gripper-invalid``."""
    from graspcore.simulation.run import check_grasp

    try:
        obj = json.loads(text)
    except ValueError as exc:
        raise Problem("grasp-invalid", f"{field} is not valid JSON: {exc}") from None
    except RecursionError:
        raise Problem("grasp-invalid", f"{field} is nested too deeply") from None
    if isinstance(obj, list) and len(obj) > MAX_GRASPS:
        raise Problem("grasp-invalid",
                      f"{field} holds {len(obj)} grasps; at most {MAX_GRASPS} per request")
    try:
        check_grasp(obj, gripper, where=field)
    except GraspError as exc:
        raise from_grasp_error(exc) from None
    return obj
