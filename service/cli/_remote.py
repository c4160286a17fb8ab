"""What the CLI commands share for ``--db URL`` (a database) and ``--server URL`` (a service)."""

from __future__ import annotations

from typing import Annotated, Any

import typer

from graspcore.constants import MeshLimits
from service.cli._app import fail

DbOption = Annotated[str | None, typer.Option(
    "--db", help="Database URL (default: GRASPDB_DATABASE_URL or ./data/graspdb.sqlite3).")]
ServerOption = Annotated[str | None, typer.Option(
    "--server", help="Base URL of a running graspdb service, e.g. http://127.0.0.1:8000.")]
KeyOption = Annotated[str | None, typer.Option(
    "--api-key", envvar="GRASPDB_API_KEY", help="API key for --server (or GRASPDB_API_KEY).")]


def open_db(url: str | None) -> Any:
    """The database at ``url`` (or the settings' default), migrated to head."""
    from service.settings import Settings
    from service.storage import migrate
    from service.storage.db import Database

    try:
        db = Database(url or Settings().database_url)
        migrate.upgrade(db.engine)
    except Exception as exc:  # unreachable server, bad URL, ...
        fail(f"cannot open database: {exc}".splitlines()[0])
    return db


def call(server: str, method: str, path: str, *, api_key: str | None = None,
         timeout: float = 300.0, **kwargs: Any) -> Any:
    """One request to a running service; a problem answer becomes :func:`fail`."""
    import httpx

    headers = {"X-API-Key": api_key} if api_key else {}
    try:
        r = httpx.request(method, server.rstrip("/") + path, headers=headers, timeout=timeout,
                          **kwargs)
    except httpx.HTTPError as exc:
        fail(f"cannot reach {server}: {exc}")
    if r.status_code >= 400:
        try:
            body = r.json()
            fail(f"{r.status_code} {body.get('title', '')}: {body.get('detail', r.text)}")
        except ValueError:
            fail(f"{r.status_code}: {r.text[:200]}")
    if r.status_code == 204 or not r.content:
        return None
    return r.json() if "json" in r.headers.get("content-type", "") else r.content


def local_limits() -> MeshLimits:
    """The mesh intake limits of this machine's settings (``GRASPDB_MAX_FACES`` ...)."""
    from service.runtime import mesh_limits
    from service.settings import Settings

    return mesh_limits(Settings())
