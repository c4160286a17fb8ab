"""``graspdb db upgrade|current``: the database schema."""

from __future__ import annotations

from typing import Annotated

import typer

from service.cli._app import Command, app, emit_json
from service.cli._remote import DbOption, open_db

db_app = typer.Typer(help="Database schema (Alembic migrations).", no_args_is_help=True)
app.add_typer(db_app, name="db")


@db_app.command("upgrade", cls=Command)
def upgrade(
    db: DbOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Bring the database schema to the newest revision (head)."""
    from service.storage import migrate

    database = open_db(db)  # upgrades
    revision = migrate.current_revision(database.engine)
    if as_json:
        emit_json({"database_url": database.url, "revision": revision})
    else:
        typer.echo(f"{database.url}: at revision {revision} (head)")
    database.dispose()


@db_app.command("current", cls=Command)
def current(
    db: DbOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Show the database's schema revision and the newest one."""
    from service.settings import Settings
    from service.storage import migrate
    from service.storage.db import Database

    database = Database(db or Settings().database_url)
    revision, head = migrate.current_revision(database.engine), migrate.head_revision()
    if as_json:
        emit_json({"database_url": database.url, "revision": revision, "head": head})
    else:
        typer.echo(f"{database.url}: revision {revision}, head {head}")
    database.dispose()
