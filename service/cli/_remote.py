"""What the CLI commands share for ``--db URL`` (a database) and ``--server URL`` (a service)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from graspcore.constants import MeshLimits
from service.cli._app import fail

DbOption = Annotated[str | None, typer.Option(
    "--db", metavar="URL",
    help="Database URL, e.g. sqlite:///data/graspdb.sqlite3 or postgresql+psycopg://... "
         "(default: GRASPDB_DATABASE_URL, else the SQLite file under GRASPDB_DATA_DIR).")]
SourceDbOption = Annotated[str | None, typer.Option(
    "--db", metavar="URL",
    help="Rank the demos stored in this database, e.g. sqlite:///data/graspdb.sqlite3 "
         "(one of the demo sources: give it, --library, --demo-mesh or --server).")]
ServerOption = Annotated[str | None, typer.Option(
    "--server", metavar="URL",
    help="Base URL of a running graspdb service, e.g. http://127.0.0.1:8000.")]
KeyOption = Annotated[str | None, typer.Option(
    "--api-key", metavar="KEY", envvar="GRASPDB_API_KEY",
    help="API key for --server (or GRASPDB_API_KEY).")]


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
    """One request to a running service through :class:`service.client.Client`; a problem
    answer or an unreachable server becomes :func:`fail` (one line, exit 2)."""
    import httpx

    from service.client import Client, ProblemError

    try:
        with Client(server, api_key, timeout=timeout) as client:
            r = client.request(method, path, **kwargs)
    except ProblemError as exc:
        fail(str(exc))
    except httpx.HTTPError as exc:
        fail(f"cannot reach {server}: {exc}")
    if r.status_code == 204 or not r.content:
        return None
    return r.json() if "json" in r.headers.get("content-type", "") else r.content


def remote_adapt(server: str, api_key: str | None, mesh: Path, *, quiet: bool,
                 **fields: Any) -> dict[str, Any]:
    """``POST /adapt`` on ``server``, polling the job with its stage on stderr unless ``quiet``;
    the adaptation as JSON. Problems and an unreachable server become :func:`fail`."""
    import httpx

    from service.client import Client, ProblemError

    def show(job: Any) -> None:
        typer.echo(f"\r{job.status:9s} {job.stage:12s} {job.progress:4.0%}", err=True, nl=False)

    try:
        with Client(server, api_key, timeout=60.0) as client:
            out = client.adapt(mesh, progress=None if quiet else show, **fields)
    except ProblemError as exc:
        fail(str(exc))
    except httpx.HTTPError as exc:
        fail(f"cannot reach {server}: {exc}")
    except OSError as exc:
        fail(f"cannot read {mesh}: {exc.strerror or exc}")
    if not quiet:
        typer.echo("", err=True)
    return out.model_dump(mode="json")


def local_limits() -> MeshLimits:
    """The mesh intake limits of this machine's settings (``GRASPDB_MAX_FACES`` ...)."""
    from service.runtime import mesh_limits
    from service.settings import Settings

    return mesh_limits(Settings())
