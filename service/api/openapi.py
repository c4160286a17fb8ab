"""The OpenAPI document a generated client can trust.

* Operation ids are the route functions' names (``create_demo``, ``adapt``, ``get_job``, ...):
  :func:`operation_id` is the app's ``generate_unique_id_function``, so a route's name is its
  public method name in every generated client; choose it as such.
* Every error answer (4xx, 5xx) is documented as ``application/problem+json`` with the typed
  :class:`~service.api.problems.ProblemDetail` schema, and nothing else: FastAPI's own
  ``HTTPValidationError`` (never sent; validation errors are problems here) is replaced by it.
* Every binary answer (a mesh, a PNG, a ``.npy``) declares its body as ``{"type": "string",
  "format": "binary"}``, so a generated client returns it as a file rather than dropping it;
  openapi-python-client reads it once told the media types are bytes (``content_type_overrides``
  in its config, see tests/service/test_generated_client.py).
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute

from service.problems import MEDIA_TYPE

PROBLEM_REF = {"$ref": "#/components/schemas/ProblemDetail"}
BINARY = {"type": "string", "format": "binary"}
UNUSED = ("HTTPValidationError", "ValidationError")


def operation_id(route: APIRoute) -> str:
    """The OpenAPI ``operationId`` of ``route``: its name (the endpoint function's name)."""
    return route.name


def problem_responses(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` with every error response's content set to the problem schema (in place)."""
    for operations in doc.get("paths", {}).values():
        for op in operations.values():
            for code, response in op.get("responses", {}).items():
                if code[0] in "45":
                    response["content"] = {MEDIA_TYPE: {"schema": PROBLEM_REF}}
                    if response.get("description") == "Validation Error":
                        response["description"] = "Invalid request fields (validation-error)"
                    continue
                for media, body in response.get("content", {}).items():
                    if not body.get("schema") and _binary(media):
                        body["schema"] = dict(BINARY)
    schemas = doc.get("components", {}).get("schemas", {})
    text = str(doc.get("paths"))
    for name in UNUSED:
        if name in schemas and f"/{name}'" not in text:
            del schemas[name]
    return doc


def _binary(media: str) -> bool:
    """A media type whose body is bytes (not JSON, not text)."""
    return not (media.startswith("text/") or media == "application/json"
                or media.endswith("+json"))


def install(app: FastAPI) -> None:
    """Serve :func:`problem_responses` of FastAPI's document as ``/openapi.json`` (cached)."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = get_openapi(title=app.title, version=app.version,
                              openapi_version=app.openapi_version, description=app.description,
                              routes=app.routes, tags=app.openapi_tags, servers=app.servers)
            app.openapi_schema = problem_responses(doc)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
