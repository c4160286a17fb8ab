"""``graspdb serve``: run the REST service with uvicorn."""

from __future__ import annotations

import os
import shutil
import tempfile
from typing import Annotated, Any

import typer

from service.cli._app import Command, app, emit_json, fail

LOG_FORMATS = ("auto", "json", "text")


@app.command(cls=Command)
def serve(
    host: Annotated[str | None, typer.Option(metavar="ADDRESS",
                                             help="Listen address (default GRASPDB_HOST).")] = None,
    port: Annotated[int | None, typer.Option("--port", metavar="PORT",
                                             help="Port (default GRASPDB_PORT, 8000).")] = None,
    workers: Annotated[int, typer.Option(metavar="N", min=1, help="uvicorn worker processes.")] = 1,
    log_level: Annotated[str, typer.Option(metavar="LEVEL", help="uvicorn log level.")] = "info",
    log_format: Annotated[str, typer.Option(
        metavar="auto|json|text", envvar="GRASPDB_LOG_FORMAT",
        help="Console logs: text (readable lines) or json (one object per line); auto is text "
             "on a terminal, else json.")] = "auto",
    as_json: Annotated[bool, typer.Option("--json", help="Print the address as JSON.")] = False,
) -> None:
    """Serve the API (OpenAPI at /docs); a fresh database is migrated and seeded first.

    Prints "starting" at once, then logs the migration and the seeding, and "serving on URL"
    when it answers (GET /readyz is 200 from then on). A port in use is one line on stderr
    and exit status 2, before any of that."""
    import sys

    import uvicorn

    from service.api.observability import uvicorn_log_config
    from service.settings import Settings

    if log_format not in LOG_FORMATS:
        fail(f"--log-format must be auto, json or text, got {log_format!r}")
    settings = Settings()
    host = host or settings.host
    port = port or settings.port
    url = f"http://{host}:{port}"
    sock = _bind(host, port)  # before the slow startup: a busy port fails at once
    if as_json:
        emit_json({"url": url, "database_url": settings.database_url,
                   "pool_size": settings.pool_size})
    else:
        seed = settings.seed_dir if settings.seed_dir and settings.seed_dir.is_dir() else None
        typer.echo(f"graspdb: starting {url}: migrating the database"
                   + (f" and seeding a fresh one from {seed}" if seed else "")
                   + " first; 'serving on' follows when it answers", err=True)
    fmt = log_format if log_format != "auto" else ("text" if sys.stderr.isatty() else "json")
    metrics_dir = None
    if workers > 1 and not os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
        # /metrics of any process then reports all of them (service.api.observability)
        metrics_dir = tempfile.mkdtemp(prefix="graspdb-metrics-")
        os.environ["PROMETHEUS_MULTIPROC_DIR"] = metrics_dir
    options = dict(factory=True, host=host, port=port, workers=workers, log_level=log_level,
                   proxy_headers=True, forwarded_allow_ips="127.0.0.1",
                   log_config=uvicorn_log_config(log_level, settings.api_keys, fmt),
                   access_log=False,
                   # h11 with a deadline for the request line and headers (slowloris)
                   http="service.api.protocol:HeaderDeadlineProtocol",
                   timeout_graceful_shutdown=max(1, round(settings.shutdown_timeout)))
    try:
        if workers == 1:  # the socket listens already; it is served once the startup is done
            server = _announcing_server(uvicorn, url, quiet=as_json)(
                uvicorn.Config("service.api.app:create_app", **options))
            server.run(sockets=[sock])
            if not server.started:  # the startup failed (its log says why)
                raise typer.Exit(code=3)
        else:  # uvicorn's supervisor binds again; each worker migrates/seeds, then serves
            sock.close()
            uvicorn.run("service.api.app:create_app", **options)
    finally:
        sock.close()
        if metrics_dir is not None:
            os.environ.pop("PROMETHEUS_MULTIPROC_DIR", None)
            shutil.rmtree(metrics_dir, ignore_errors=True)


def _bind(host: str, port: int) -> Any:
    """A socket listening on ``host:port``, bound as uvicorn binds (SO_REUSEADDR: a port in
    TIME_WAIT is free); a port in use or an unknown host fails (one line, exit 2).

    It listens at once, so that a second server fails here rather than after its startup
    (two bound sockets that do not listen yet may share a port); a connection made during the
    startup waits in the backlog and is answered when the service is ready."""
    import errno
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        fail(f"cannot listen on {host}: {exc.strerror} (check --host or GRASPDB_HOST)")
    family, _, _, _, address = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
        sock.listen(2048)  # uvicorn's default backlog
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            fail(f"port {port} on {host} is already in use (another graspdb serve?): stop "
                 f"that server, or choose another port with --port N or GRASPDB_PORT")
        fail(f"cannot listen on {host}:{port}: {exc.strerror or exc}")
    sock.set_inheritable(True)
    return sock


def _announcing_server(uvicorn: Any, url: str, *, quiet: bool) -> Any:
    """A ``uvicorn.Server`` that prints "serving on URL" once it serves its socket (after the
    application's startup: the migration and seeding)."""

    class Announcing(uvicorn.Server):  # type: ignore[misc,name-defined]
        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            if self.started and not quiet:
                typer.echo(f"graspdb: serving on {url} (docs at {url}/docs)", err=True)

    return Announcing
