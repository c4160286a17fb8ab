"""Problems as HTTP: the handlers that answer every error as ``application/problem+json``.

:func:`install` turns :class:`~service.problems.Problem`, graspcore's
:class:`~graspcore.errors.GraspError`, FastAPI's validation errors and Starlette's HTTP errors
into problem documents; :func:`responses` documents a route's problems in the OpenAPI.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from graspcore.errors import GraspError
from service.api.forms import field_hint
from service.problems import KINDS, MEDIA_TYPE, TYPE_BASE, Problem, from_grasp_error

log = logging.getLogger("graspdb.service")


def problem_response(problem: Problem, instance: str | None = None) -> JSONResponse:
    """The HTTP answer for ``problem`` (its status, headers and problem document)."""
    return JSONResponse(problem.to_dict(instance), status_code=problem.status,
                        headers=problem.headers, media_type=MEDIA_TYPE)


class FieldError(BaseModel):
    """One invalid request field of a ``validation-error`` problem."""

    loc: list[str | int] = Field(description="Where: e.g. [\"body\", \"k\"].")
    msg: str
    type: str = Field(description="pydantic's error type, e.g. less_than_equal.")


class ExistingDemo(BaseModel):
    """The stored demo that a duplicate upload matches."""

    id: int
    name: str
    category: str
    href: str = Field(examples=["/demos/3"])


class ProblemDetail(BaseModel):
    """An RFC 9457 problem document (``application/problem+json``).

    ``type`` is ``https://graspdb.dev/problems/<kind>``, stable per kind of error (the README's
    Errors table lists them); ``title`` is the kind's fixed summary, ``detail`` this occurrence.
    """

    model_config = ConfigDict(extra="allow")

    type: str = Field(examples=[TYPE_BASE + "mesh-unparsable"])
    title: str = Field(examples=["Mesh cannot be parsed"])
    status: int = Field(examples=[422])
    detail: str = Field(examples=["cannot parse ply data: ..."])
    instance: str | None = Field(None, description="The request path or the stored resource.")
    errors: list[FieldError] | None = Field(
        None, description="Per-field errors (validation problems only)."
    )
    existing: ExistingDemo | None = Field(
        None, description="The stored demo a duplicate upload matches (demo-duplicate only)."
    )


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
        return problem_response(exc, request.url.path)

    @app.exception_handler(GraspError)
    async def _grasp_error(request: Request, exc: GraspError) -> JSONResponse:
        return problem_response(from_grasp_error(exc), request.url.path)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        where = ".".join(str(x) for x in first["loc"])
        detail = f"{where}: {first['msg']}" if where else str(first["msg"])
        loc = first["loc"]
        hint = field_hint(str(loc[1])) if len(loc) == 2 and loc[0] == "body" else None
        if hint:
            detail = f"{detail}; {hint}"
        problem = Problem("validation-error", detail, errors=errors)
        return problem_response(problem, request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        kind = {404: "not-found", 405: "method-not-allowed", 401: "unauthorized",
                413: "payload-too-large"}.get(exc.status_code, "http-error")
        detail = exc.detail if isinstance(exc.detail, str) else KINDS[kind][1]
        problem = Problem(kind, detail, status=exc.status_code, headers=dict(exc.headers or {}))
        return problem_response(problem, request.url.path)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        problem = Problem("internal", "an unexpected error occurred; it has been logged")
        return problem_response(problem, request.url.path)
