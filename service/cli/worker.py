"""``graspdb worker``: a Celery worker that runs the adaptation jobs POST /adapt queues."""

from __future__ import annotations

import os
from typing import Annotated

import typer

from service.cli._app import Command, app, emit_json, fail


@app.command(cls=Command)
def worker(
    concurrency: Annotated[int, typer.Option(metavar="N",
                                             min=1, max=64, help="Worker processes.")] = 1,
    broker: Annotated[str | None, typer.Option(metavar="URL",
                                               help="Broker URL (default GRASPDB_BROKER_URL).")]
    = None,
    db: Annotated[str | None, typer.Option(metavar="URL",
                                           help="Database URL (default GRASPDB_DATABASE_URL).")]
    = None,
    hostname: Annotated[str | None, typer.Option(metavar="NAME",
                                                 help="Celery node name (default celery@host).")]
    = None,
    log_level: Annotated[str, typer.Option(metavar="LEVEL", help="Celery log level.")] = "INFO",
    as_json: Annotated[bool, typer.Option("--json", help="Print the configuration as JSON.")]
    = False,
) -> None:
    """Take adaptation jobs from the broker's queue and run them (needs a migrated database)."""
    if broker:
        os.environ["GRASPDB_BROKER_URL"] = broker
    if db:
        os.environ["GRASPDB_DATABASE_URL"] = db
    from pydantic import ValidationError

    from service.settings import Settings, get_settings

    get_settings.cache_clear()
    try:
        settings: Settings = get_settings()
    except ValidationError as exc:
        fail(f"bad settings: {exc.errors()[0]['msg']}")
    if not settings.broker_url:
        fail("no broker: pass --broker redis://HOST:6379/0 or set GRASPDB_BROKER_URL")
    from service.storage import migrate
    from service.storage.db import make_engine

    try:
        from service.jobs.broker import make_celery, worker_argv
    except ImportError as exc:
        fail(f"Celery is not installed: pip install 'graspdb[workers]' ({exc})")
    engine = make_engine(settings.database_url)
    try:
        current, head = migrate.current_revision(engine), migrate.head_revision()
    except Exception as exc:
        fail(f"database {settings.database_url!r} does not answer: {exc}".splitlines()[0])
    finally:
        engine.dispose()
    if current != head:
        fail(f"database is at revision {current}, not {head}: run `graspdb db upgrade` first")
    argv = worker_argv(settings, concurrency=concurrency, hostname=hostname, loglevel=log_level)
    if as_json:
        emit_json({"broker_url": settings.broker_url, "database_url": settings.database_url,
                   "queue": settings.broker_queue, "concurrency": concurrency, "argv": argv})
    else:
        typer.echo(f"graspdb: worker on queue {settings.broker_queue!r} "
                   f"({concurrency} processes)", err=True)
    make_celery(settings).worker_main(argv)
