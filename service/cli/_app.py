"""The typer application and the helpers every command shares.

Imports here and at the top of every command module are light (typer, the standard library,
:mod:`graspcore.errors` and :mod:`graspcore.constants`): numpy, scipy, trimesh, SQLAlchemy and
the service are imported inside the commands that use them, so ``graspdb --help`` and a
command's ``--help`` start in a fraction of a second.

Every error of the command line itself (an unknown option, a value of the wrong type, a
missing argument) is one line on stderr and exit status 2, like the commands' own
:func:`fail`: :class:`OneLineErrors` replaces typer's boxed usage message.
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from typer.core import TyperCommand, TyperGroup

from graspcore.errors import GraspError

PROG = "graspdb"


def _click_exceptions() -> Any:
    """The click exceptions typer raises (typer >= 0.25 vendors click as ``typer._click``)."""
    vendored = getattr(importlib.import_module("typer.core"), "_click", None)
    return vendored.exceptions if vendored is not None else importlib.import_module(
        "click.exceptions")


class OneLineErrors(TyperGroup):
    """The root command: usage errors as one line (``graspdb: error: ...``), exit status 2."""

    def main(self, args: Any = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        exc = _click_exceptions()
        try:
            rv = super().main(args=args, prog_name=prog_name or PROG,
                              complete_var=complete_var, standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) else 0
        except exc.NoArgsIsHelpError as e:  # bare `graspdb` / `graspdb demo`: the help
            e.show()
            code = 2
        except exc.UsageError as e:
            where = e.ctx.command_path if e.ctx is not None else PROG
            message = " ".join(e.format_message().split())
            typer.echo(f"{PROG}: error: {message} (see {where} --help)", err=True)
            code = 2
        except exc.ClickException as e:
            typer.echo(f"{PROG}: error: {' '.join(e.format_message().split())}", err=True)
            code = e.exit_code
        except typer.Abort:
            typer.echo(f"{PROG}: aborted", err=True)
            code = 1
        except GraspError as e:  # a typed input error that escaped a command
            typer.echo(f"{PROG}: error: {' '.join(str(e).split())}", err=True)
            code = 2
        if not standalone_mode:
            return code
        sys.exit(code)


class Command(TyperCommand):
    """Every command's class: its usage line names a required argument plainly (``graspdb
    quality [OPTIONS] MESH GRASP.json``, not typer's ``{MESH}``)."""

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        return [p[1:-1] if len(p) > 2 and p[0] == "{" and p[-1] == "}" else p
                for p in super().collect_usage_pieces(ctx)]


app = typer.Typer(
    name=PROG,
    cls=OneLineErrors,
    help="Example-grasp database: retrieve a similar demo, correspond, adapt its grasp.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def fail(message: str) -> NoReturn:
    """Print one line naming the problem and exit with status 2."""
    typer.echo(f"graspdb: error: {message}", err=True)
    raise typer.Exit(code=2)


def read_mesh(path: Path) -> Any:
    """Load a mesh file, turning every failure into :func:`fail`."""
    from graspcore.mesh_io import load_mesh

    try:
        data = path.read_bytes()
    except OSError as exc:
        fail(f"cannot read {path}: {exc.strerror or exc}")
    try:
        return load_mesh(data, path.suffix)
    except GraspError as exc:
        fail(f"{path}: {exc}")


def read_json(path: Path) -> Any:
    """Read a JSON file, turning every failure into :func:`fail`."""
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        fail(f"cannot read {path}: {exc.strerror or exc}")
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        fail(f"{path} is not valid JSON: {exc}")


def to_jsonable(value: Any) -> Any:
    """Convert numpy scalars and arrays (recursively) to plain JSON types."""
    import numpy as np

    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def emit_json(payload: Any) -> None:
    """Write one JSON document to stdout."""
    sys.stdout.write(json.dumps(to_jsonable(payload), indent=2) + "\n")


def main() -> None:
    """Console-script entry point (``graspdb``, ``python -m service.cli``)."""
    app(prog_name=PROG)


def _version(value: bool) -> None:
    if value:
        import importlib.metadata

        try:
            version = importlib.metadata.version("graspdb")
        except importlib.metadata.PackageNotFoundError:  # a source tree, not installed
            import graspcore

            version = graspcore.__version__
        typer.echo(f"graspdb {version}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, typer.Option(
        "--version", callback=_version, is_eager=True, help="Print the version and exit.")]
        = False) -> None:
    """Example-grasp database: retrieve a similar demo, correspond, adapt its grasp."""
