"""Liveness and readiness probes."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from sqlalchemy import text

from service.api.deps import RuntimeDep
from service.schemas import Health
from service.storage import migrate
from service.storage import repository as repo

router = APIRouter(tags=["health"])


@router.get("/livez", response_model=Health)
def livez() -> Health:
    """The process is up."""
    return Health(status="ok")


@router.get("/readyz", response_model=Health, responses={503: {"model": Health}})
def readyz(runtime: RuntimeDep) -> Health | JSONResponse:
    """The database answers and is migrated to head, and startup (seeding) has finished."""
    try:
        with runtime.db.read_session() as s:
            s.execute(text("SELECT 1"))
            n = repo.count_demos(s)
        revision = migrate.current_revision(runtime.db.engine)
    except Exception as exc:  # any database failure means not ready
        body = Health(status="not-ready", detail=f"database: {type(exc).__name__}")
        return JSONResponse(body.model_dump(), status_code=503, headers={"Retry-After": "5"})
    if revision != migrate.head_revision():
        body = Health(status="not-ready", detail=f"schema at {revision}, head is "
                      f"{migrate.head_revision()}", revision=revision)
        return JSONResponse(body.model_dump(), status_code=503, headers={"Retry-After": "5"})
    if not runtime.ready:
        body = Health(status="not-ready", detail="starting", demos=n, revision=revision)
        return JSONResponse(body.model_dump(), status_code=503, headers={"Retry-After": "5"})
    return Health(status="ok", demos=n, revision=revision)
