"""``graspdb serve``: run the REST service with uvicorn."""

from __future__ import annotations

import os
import shutil
import tempfile
from typing import Annotated

import typer

from service.cli._app import app, emit_json


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(metavar="ADDRESS",
                                             help="Listen address (default GRASPDB_HOST).")] = None,
    port: Annotated[int | None, typer.Option("--port", metavar="PORT",
                                             help="Port (default GRASPDB_PORT, 8000).")] = None,
    workers: Annotated[int, typer.Option(metavar="N", min=1, help="uvicorn worker processes.")] = 1,
    log_level: Annotated[str, typer.Option(metavar="LEVEL", help="uvicorn log level.")] = "info",
    as_json: Annotated[bool, typer.Option("--json", help="Print the address as JSON.")] = False,
) -> None:
    """Serve the API (OpenAPI at /docs); a fresh database is migrated and seeded first."""
    import uvicorn

    from service.api.observability import uvicorn_log_config
    from service.settings import Settings

    settings = Settings()
    host = host or settings.host
    port = port or settings.port
    if as_json:
        emit_json({"url": f"http://{host}:{port}", "database_url": settings.database_url,
                   "pool_size": settings.pool_size})
    else:
        typer.echo(f"graspdb: serving on http://{host}:{port} (docs at /docs)", err=True)
    metrics_dir = None
    if workers > 1 and not os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
        # /metrics of any process then reports all of them (service.api.observability)
        metrics_dir = tempfile.mkdtemp(prefix="graspdb-metrics-")
        os.environ["PROMETHEUS_MULTIPROC_DIR"] = metrics_dir
    try:
        uvicorn.run("service.api.app:create_app", factory=True, host=host, port=port,
                    workers=workers, log_level=log_level, proxy_headers=True,
                    forwarded_allow_ips="127.0.0.1",
                    log_config=uvicorn_log_config(log_level, settings.api_keys),
                    access_log=False,
                    timeout_graceful_shutdown=max(1, round(settings.shutdown_timeout)))
    finally:
        if metrics_dir is not None:
            os.environ.pop("PROMETHEUS_MULTIPROC_DIR", None)
            shutil.rmtree(metrics_dir, ignore_errors=True)
