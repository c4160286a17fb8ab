"""``graspdb seed [DIR]``: load a library folder of demos (idempotent)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from service.cli._app import Command, app, emit_json, fail
from service.cli._remote import DbOption, local_limits, open_db


@app.command(cls=Command)
def seed(
    directory: Annotated[Path | None, typer.Argument(metavar="DIR",
        help="Library folder: DIR/<category>/<name>.<ext> with <name>.grasp.json beside it "
        "(default: the bundled seed_data/library).")] = None,
    db: DbOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Add every demo of a library folder that the database does not hold yet."""
    from service.catalog.seeding import scan_library, seed_library
    from service.jobs.compute import prepare_demo
    from service.settings import Settings

    settings = Settings()
    root = directory or settings.seed_dir
    if root is None or not root.is_dir():
        fail(f"library folder {root} does not exist")
    items = scan_library(root)
    if not items:
        fail(f"{root} holds no <category>/<name>.<mesh> with a <name>.grasp.json beside it")
    database = open_db(db)

    def prepare(**kwargs: Any) -> dict[str, Any]:
        return prepare_demo(limits=local_limits(), demo_samples=settings.demo_samples,
                            linf_max_contacts=settings.linf_max_contacts, **kwargs)

    with typer.progressbar(length=len(items), label="seeding", file=sys.stderr,
                           show_pos=True) as bar:
        report = seed_library(
            database, root, prepare=prepare, on_item=lambda _item, _outcome: bar.update(1),
        )
    database.dispose()
    if as_json:
        emit_json(report.to_json())
    else:
        typer.echo(f"added {len(report.added)}, already stored {len(report.skipped)}, "
                   f"failed {len(report.failed)}")
        for item, error in report.failed:
            typer.echo(f"  failed {item}: {error}", err=True)
    if report.failed and not report.added and not report.skipped:
        raise typer.Exit(code=2)
