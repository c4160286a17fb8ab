"""The typer application and the helpers every command shares."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from graspcore.errors import GraspError

app = typer.Typer(
    name="graspdb",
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
    """Console-script entry point."""
    try:
        app()
    except GraspError as exc:  # a typed input error that escaped a command
        typer.echo(f"graspdb: error: {exc}", err=True)
        sys.exit(2)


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
