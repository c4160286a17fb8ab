"""Every error the service answers with, as RFC 9457 ``application/problem+json``.

Each kind of error has a stable ``type`` URI, ``https://graspdb.dev/problems/<kind>``; clients
switch on it, never on ``detail``. Routes raise :class:`Problem` (or let a graspcore
:class:`~graspcore.errors.GraspError` escape); the handlers installed by :func:`install` turn
them, FastAPI's validation errors and Starlette's HTTP errors into problem documents.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from graspcore.errors import GraspError, GraspSpecError, MeshError

TYPE_BASE = "https://graspdb.dev/problems/"
MEDIA_TYPE = "application/problem+json"
log = logging.getLogger("graspdb.service")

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
    "mesh-invalid": (422, "Mesh is invalid"),
    "input-invalid": (422, "Input cannot be used"),
    "demo-duplicate": (409, "Demo already stored"),
    "no-demos": (409, "No demos to adapt from"),
    "not-found": (404, "Not found"),
    "method-not-allowed": (405, "Method not allowed"),
    "unauthorized": (401, "API key missing or wrong"),
    "overloaded": (503, "Service overloaded"),
    "not-ready": (503, "Service not ready"),
    "timeout": (504, "Computation exceeded its time limit"),
    "http-error": (400, "HTTP error"),
    "internal": (500, "Internal server error"),
}


class ProblemDetail(BaseModel):
    """An RFC 9457 problem document."""

    type: str = Field(examples=[TYPE_BASE + "mesh-unparsable"])
    title: str = Field(examples=["Mesh cannot be parsed"])
    status: int = Field(examples=[422])
    detail: str = Field(examples=["cannot parse ply data: ..."])
    instance: str | None = None
    errors: list[dict[str, Any]] | None = Field(
        None, description="Per-field errors (validation problems only)."
    )
    existing: dict[str, Any] | None = Field(
        None, description="The stored demo a duplicate upload matches (demo-duplicate only)."
    )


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
        body.update(jsonable_encoder(self.extra))
        return body

    def response(self, instance: str | None = None) -> JSONResponse:
        return JSONResponse(
            self.to_dict(instance), status_code=self.status, headers=self.headers,
            media_type=MEDIA_TYPE,
        )


def from_grasp_error(exc: GraspError) -> Problem:
    """The problem for a graspcore input error (its ``reason`` picks the kind)."""
    reason = exc.reason.replace("_", "-")
    if isinstance(exc, MeshError):
        kind = {"unsupported-format": "mesh-unsupported-format", "too-large": "mesh-too-large"}.get(
            reason, f"mesh-{reason}"
        )
        return Problem(kind if kind in KINDS else "mesh-invalid", str(exc))
    if isinstance(exc, GraspSpecError):
        kind = "contact-off-surface" if reason == "contact-off-surface" else "grasp-invalid"
        return Problem(kind, str(exc))
    return Problem("input-invalid", str(exc))


def responses(*kinds: str) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries documenting the problems a route can answer with."""
    out: dict[int | str, dict[str, Any]] = {}
    for kind in kinds:
        status, title = KINDS[kind]
        entry = out.setdefault(
            status, {"model": ProblemDetail, "content": {MEDIA_TYPE: {}}, "description": ""}
        )
        entry["description"] = "; ".join(x for x in (entry["description"], title) if x)
    return out


def install(app: FastAPI) -> None:
    """Register the handlers that turn errors into problem documents."""

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> JSONResponse:
        return exc.response(request.url.path)

    @app.exception_handler(GraspError)
    async def _grasp_error(request: Request, exc: GraspError) -> JSONResponse:
        return from_grasp_error(exc).response(request.url.path)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(str(x) for x in first["loc"])
        detail = f"{where}: {first['msg']}" if where else str(first["msg"])
        return Problem("validation-error", detail, errors=errors).response(request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        kind = {404: "not-found", 405: "method-not-allowed", 401: "unauthorized",
                413: "payload-too-large"}.get(exc.status_code, "http-error")
        detail = exc.detail if isinstance(exc.detail, str) else KINDS[kind][1]
        return Problem(kind, detail, status=exc.status_code,
                       headers=dict(exc.headers or {})).response(request.url.path)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return Problem("internal", "an unexpected error occurred; it has been logged").response(
            request.url.path
        )
