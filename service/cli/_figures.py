"""``--view out.html`` / ``--png out.png`` for the CLI commands (graspcore.viz figures)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from service.cli._app import fail

ViewOption = Annotated[Path | None, typer.Option(
    "--view", metavar="FILE.html",
    help="Write an interactive 3-D view (self-contained HTML, works offline).")]
PngOption = Annotated[Path | None, typer.Option("--png", metavar="FILE.png",
                                                help="Write a PNG image of the view.")]


def check_outputs(*paths: Path | None) -> None:
    """Fail early (before any computing) when an output's folder does not exist."""
    for path in paths:
        if path is not None and not path.resolve().parent.is_dir():
            fail(f"cannot write {path}: no folder {path.parent}")


def _write(path: Path, content: str | bytes) -> None:
    try:
        if isinstance(content, str):
            path.write_text(content, encoding="utf-8")
        else:
            path.write_bytes(content)
    except OSError as exc:
        fail(f"cannot write {path}: {exc.strerror or exc}")


def write_scene(scene: Any, view: Path | None, png: Path | None) -> list[Path]:
    """Write ``scene`` as HTML to ``view`` and as PNG to ``png`` (either may be None)."""
    from graspcore import viz

    written = []
    if view is not None:
        _write(view, viz.to_html(scene))
        written.append(view)
    if png is not None:
        _write(png, viz.to_png(scene))
        written.append(png)
    return written


def adaptation_figures(result_json: dict[str, Any], new_mesh: Any, demo_mesh: Any,
                       view: Path | None, png: Path | None, *, friction: float) -> list[Path]:
    """The adaptation's figure (demo beside the new mesh) from ``AdaptationResult.to_json()``."""
    from graspcore import viz

    if view is None and png is None:
        return []
    scene = viz.result_scene(demo_mesh, new_mesh, result_json, friction=friction)
    return write_scene(scene, view, png)


def demo_figures(demo: dict[str, Any], data: bytes, fmt: str, view: Path | None,
                 png: Path | None) -> list[Path]:
    """A demo's figure (its mesh and each stored grasp) from its API JSON and mesh bytes."""
    from graspcore.errors import GraspError
    from graspcore.mesh_io import load_mesh
    from service.jobs.figures import grasp_tuples

    if view is None and png is None:
        return []
    from graspcore import viz

    try:
        mesh = load_mesh(data, fmt)
        grasps = grasp_tuples(mesh, [{"label": g["label"], "contacts": g["contacts"]}
                                for g in demo.get("grasps", [])])
    except GraspError as exc:
        fail(f"demo {demo.get('id')}: {exc}")
    n = len(grasps)
    title = (f"demo {demo.get('id')}: {demo.get('name')} [{demo.get('category')}], "
             f"{n} grasp{'s' if n != 1 else ''}")
    return write_scene(viz.demo_scene(mesh, grasps, title=title), view, png)


def server_figures(server: str, api_key: str | None, adaptation_id: str, view: Path | None,
                   png: Path | None, *, quiet: bool = False) -> list[Path]:
    """Fetch a stored adaptation's view and image from a running service."""
    from service.cli._remote import call

    written = []
    for path, endpoint in ((view, "view"), (png, "image.png")):
        if path is not None:
            content = call(server, "GET", f"/adaptations/{adaptation_id}/{endpoint}",
                           api_key=api_key)
            _write(path, content)
            written.append(path)
            if not quiet:
                typer.echo(f"wrote      {path}")
    return written
