"""FastAPI dependencies (``Annotated`` aliases): runtime, settings, sessions, API keys."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Header, Request
from sqlalchemy.orm import Session

from service.problems import Problem
from service.runtime import Runtime
from service.settings import Settings


def get_runtime(request: Request) -> Runtime:
    runtime: Runtime | None = getattr(request.app.state, "graspdb", None)
    if runtime is None:
        raise Problem("not-ready", "the service is starting", headers={"Retry-After": "1"})
    return runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]


def get_settings(runtime: RuntimeDep) -> Settings:
    return runtime.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_session(runtime: RuntimeDep) -> Iterator[Session]:
    with runtime.db.read_session() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


def _key_ok(presented: str | None, keys: list[str]) -> bool:
    if not presented:
        return False
    ok = False
    for key in keys:  # compare against every key, in constant time each
        ok |= hmac.compare_digest(presented.encode(), key.encode())
    return ok


def _presented(authorization: str | None, x_api_key: str | None) -> str | None:
    if x_api_key:
        return x_api_key
    if authorization and authorization[:7].lower() == "bearer ":
        return authorization[7:].strip()
    return None


def check_key(settings: Settings, authorization: str | None, x_api_key: str | None) -> None:
    if settings.api_keys and not _key_ok(_presented(authorization, x_api_key), settings.api_keys):
        raise Problem(
            "unauthorized",
            "this endpoint needs an API key: Authorization: Bearer <key> or X-API-Key: <key>",
            headers={"WWW-Authenticate": 'Bearer realm="graspdb"'},
        )


def require_writer(
    settings: SettingsDep,
    authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
    x_api_key: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> None:
    """Write endpoints need a key whenever keys are configured."""
    check_key(settings, authorization, x_api_key)


def require_reader(
    settings: SettingsDep,
    authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
    x_api_key: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> None:
    """Every endpoint needs a key when ``require_key_for_reads`` is set."""
    if settings.require_key_for_reads:
        check_key(settings, authorization, x_api_key)


def anonymous_client(
    request: Request, settings: SettingsDep,
    authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
    x_api_key: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> str | None:
    """The client address of a request without a valid API key (None with one): what the
    anonymous storage caps of POST /adapt count. Behind a reverse proxy run uvicorn with
    ``--proxy-headers --forwarded-allow-ips`` so that this is the real client."""
    if settings.api_keys and _key_ok(_presented(authorization, x_api_key), settings.api_keys):
        return None
    return request.client.host if request.client else "unknown"


AnonymousClient = Annotated[str | None, Depends(anonymous_client)]
WriterKey = Depends(require_writer)
ReaderKey = Depends(require_reader)
