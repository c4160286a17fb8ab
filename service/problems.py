"""The error vocabulary of the service: :class:`Problem` kinds and their RFC 9457 bodies.

Each kind of error has a stable ``type`` URI, ``https://graspdb.dev/problems/<kind>``; clients
switch on it, never on ``detail``. Routes, the job runner and the pool raise :class:`Problem`
(or let a graspcore :class:`~graspcore.errors.GraspError` escape: :func:`from_grasp_error` maps
its ``reason``). Nothing here imports the web framework: :mod:`service.api.problems` turns
problems into responses and documents them in the OpenAPI.
"""

from __future__ import annotations

from typing import Any

from pydantic_core import to_jsonable_python

from graspcore.errors import GraspError, GraspSpecError, MeshError, PointCloudError

TYPE_BASE = "https://graspdb.dev/problems/"
MEDIA_TYPE = "application/problem+json"

# kind -> (status, title)
KINDS: dict[str, tuple[int, str]] = {
    "validation-error": (422, "Request validation failed"),
    "grasp-invalid": (422, "Grasp JSON is invalid"),
    "contact-off-surface": (422, "A grasp contact is not on the mesh surface"),
    "mesh-unsupported-format": (415, "Unsupported mesh format"),
    "mesh-too-large": (413, "Mesh upload too large"),
    "payload-too-large": (413, "Request body too large"),
    "mesh-too-many-faces": (422, "Mesh has too many faces"),
    "mesh-too-many-vertices": (422, "Mesh has too many vertices"),
    "mesh-too-complex": (422, "Mesh needs more work than the limits allow"),
    "mesh-unparsable": (422, "Mesh cannot be parsed"),
    "mesh-empty": (422, "Mesh is empty"),
    "mesh-non-finite": (422, "Mesh has non-finite coordinates"),
    "mesh-index-out-of-range": (422, "Mesh faces index missing vertices"),
    "mesh-zero-area": (422, "Mesh has zero area"),
    "mesh-implausible-size": (422, "Object size is implausible in every accepted unit"),
    "mesh-invalid": (422, "Mesh is invalid"),
    "input-invalid": (422, "Input cannot be used"),
    "cloud-unsupported-format": (415, "Unsupported point-cloud or depth-image format"),
    "cloud-too-large": (413, "Point-cloud upload too large"),
    "cloud-too-many-points": (413, "Point cloud has too many points"),
    "cloud-empty": (422, "Point cloud or depth image holds no points"),
    "cloud-unparsable": (422, "Point cloud or depth image cannot be parsed"),
    "cloud-non-finite": (422, "Point cloud has non-finite coordinates"),
    "cloud-invalid-intrinsics": (422, "Camera intrinsics are invalid"),
    "cloud-invalid-pose": (422, "Camera pose is invalid"),
    "cloud-reconstruction-failed": (422, "No usable surface could be reconstructed"),
    "cloud-invalid": (422, "Point cloud cannot be used"),
    "cloud-unavailable": (501, "Point-cloud input is not installed on this server"),
    "gripper-invalid": (422, "Gripper unknown or not simulated"),
    "simulation-unavailable": (503, "Physical simulation unavailable"),
    "demo-duplicate": (409, "Demo already stored"),
    "no-demos": (409, "No demos to adapt from"),
    "demo-deleted": (409, "Demo deleted before the adaptation used it"),
    "not-found": (404, "Not found"),
    "method-not-allowed": (405, "Method not allowed"),
    "unauthorized": (401, "API key missing or wrong"),
    "overloaded": (503, "Service overloaded"),
    "request-timeout": (408, "Request body too slow"),
    "storage-quota": (429, "Upload storage quota exceeded"),
    "memory-limit": (422, "Computation exceeded the worker memory limit"),
    "not-ready": (503, "Service not ready"),
    "timeout": (504, "Computation exceeded its time limit"),
    "http-error": (400, "HTTP error"),
    "internal": (500, "Internal server error"),
}



class Problem(Exception):
    """An error answered as a problem document of kind ``kind``."""

    def __init__(
        self,
        kind: str,
        detail: str,
        *,
        status: int | None = None,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        super().__init__(detail)
        if kind not in KINDS:
            raise ValueError(f"unknown problem kind {kind!r}")
        self.kind = kind
        self.status = status or KINDS[kind][0]
        self.detail = detail
        self.headers = headers or {}
        self.extra = extra
        self.instance: str | None = None  # set to name a stored resource (else the request path)

    def to_dict(self, instance: str | None = None) -> dict[str, Any]:
        body: dict[str, Any] = {
            "type": TYPE_BASE + self.kind,
            "title": KINDS[self.kind][1],
            "status": self.status,
            "detail": self.detail,
        }
        if self.instance or instance:
            body["instance"] = self.instance or instance
        body.update(to_jsonable_python(self.extra))
        return body



    @classmethod
    def from_dict(cls, body: dict[str, Any]) -> Problem:
        """The problem a stored :meth:`to_dict` body describes (its extra members kept)."""
        kind = str(body.get("type", "")).removeprefix(TYPE_BASE)
        extra = {k: v for k, v in body.items()
                 if k not in ("type", "title", "status", "detail", "instance")}
        problem = cls(kind if kind in KINDS else "internal", str(body.get("detail", "")),
                      status=int(body.get("status", 500)), **extra)
        problem.instance = body.get("instance")
        return problem


def from_grasp_error(exc: GraspError) -> Problem:
    """The problem for a graspcore input error (its ``reason`` picks the kind)."""
    reason = exc.reason.replace("_", "-")
    if reason in ("unknown-gripper", "unsupported-gripper"):
        return Problem("gripper-invalid", str(exc))
    if reason == "simulation-unavailable":
        return Problem("simulation-unavailable", str(exc))
    if isinstance(exc, MeshError):
        kind = {"unsupported-format": "mesh-unsupported-format", "too-large": "mesh-too-large"}.get(
            reason, f"mesh-{reason}"
        )
        return Problem(kind if kind in KINDS else "mesh-invalid", str(exc))
    if isinstance(exc, PointCloudError):  # cloud-<reason>; 413 for sizes, 501 without Open3D
        kind = f"cloud-{reason}"
        return Problem(kind if kind in KINDS else "cloud-invalid", str(exc))
    if isinstance(exc, GraspSpecError):
        kind = "contact-off-surface" if reason == "contact-off-surface" else "grasp-invalid"
        return Problem(kind, str(exc))
    return Problem("input-invalid", str(exc))
