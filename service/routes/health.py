"""Liveness and readiness probes."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header
from fastapi.responses import JSONResponse
from sqlalchemy import text

from service.api.deps import RuntimeDep, check_key
from service.problems import Problem
from service.schemas import Health
from service.storage import migrate
from service.storage import repository as repo

router = APIRouter(tags=["health"])


@router.get("/livez", response_model=Health)
def livez() -> Health:
    """The process is up."""
    return Health(status="ok")


@router.get("/readyz", response_model=Health, responses={503: {"model": Health}})
def readyz(
    runtime: RuntimeDep,
    authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
    x_api_key: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> Health | JSONResponse:
    """The database answers and is migrated to head, and startup (seeding) has finished.

    With ``require_key_for_reads`` the details (demo count, revision, cause) need a key; the
    status and code are the same without one."""
    health = _readyz(runtime)
    if runtime.settings.require_key_for_reads:
        try:
            check_key(runtime.settings, authorization, x_api_key)
        except Problem:
            body = Health(status=health.status)
            if health.status == "ok":
                return body
            return JSONResponse(body.model_dump(), status_code=503, headers={"Retry-After": "5"})
    if health.status == "ok":
        return health
    return JSONResponse(health.model_dump(), status_code=503, headers={"Retry-After": "5"})


def _readyz(runtime: RuntimeDep) -> Health:
    try:
        with runtime.db.read_session() as s:
            s.execute(text("SELECT 1"))
            n = repo.count_demos(s)
        revision = migrate.current_revision(runtime.db.engine)
    except Exception as exc:  # any database failure means not ready
        return Health(status="not-ready", detail=f"database: {type(exc).__name__}")
    if revision != migrate.head_revision():
        return Health(status="not-ready", detail=f"schema at {revision}, head is "
                      f"{migrate.head_revision()}", revision=revision)
    if not runtime.ready:
        return Health(status="not-ready", detail="starting", demos=n, revision=revision)
    return Health(status="ok", demos=n, revision=revision)
