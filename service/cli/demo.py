"""``graspdb demo add|list|show|delete``: demos in a database (--db) or a service (--server)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from service.cli._app import Command, app, emit_json, fail, read_json
from service.cli._figures import PngOption, ViewOption, check_outputs, demo_figures
from service.cli._remote import DbOption, KeyOption, ServerOption, call, local_limits, open_db

demo_app = typer.Typer(help="Stored demonstration objects.", no_args_is_help=True)
app.add_typer(demo_app, name="demo")
JsonOption = Annotated[bool, typer.Option("--json", help="Machine-readable output.")]


def _print_demo(d: dict[str, Any]) -> None:
    typer.echo(f"demo {d['id']}  {d['name']}  [{d['category']}]  {d['mesh_format']}, "
               f"{d['n_vertices']} vertices, {d['n_faces']} faces, "
               f"{'watertight' if d['watertight'] else 'open'}")
    for g in d.get("grasps", []):
        linf = "-" if g["epsilon_linf"] is None else f"{g['epsilon_linf']:.4f}"
        typer.echo(f"  grasp {g['id']}  {g['label'] or '(no label)'}: "
                   f"{len(g['contacts'])} contacts, eps_l1 {g['epsilon_l1']:.4f}, "
                   f"eps_linf {linf}, force closure {'yes' if g['force_closure'] else 'no'}")


def _local_add(db: str | None, mesh: Path, grasps: list[Any], name: str, category: str
               ) -> dict[str, Any]:
    from graspcore.errors import GraspError
    from service.catalog import demos as catalog
    from service.jobs.compute import prepare_demo
    from service.problems import Problem
    from service.settings import Settings

    settings = Settings()
    data = mesh.read_bytes()
    fmt = mesh.suffix.lower().lstrip(".")
    try:
        prepared = prepare_demo(data=data, fmt=fmt, grasps=grasps, limits=local_limits(),
                                demo_samples=settings.demo_samples,
                                linf_max_contacts=settings.linf_max_contacts)
    except GraspError as exc:
        fail(f"{mesh}: {exc}")
    database = open_db(db)
    try:
        stored = catalog.store_demo(database, None, name=name, category=category, data=data,
                                    fmt=fmt, prepared=prepared)
    except Problem as exc:  # demo-duplicate
        fail(exc.detail)
    finally:
        database.dispose()
    return stored.model_dump(mode="json")


@demo_app.command("add", cls=Command)
def add(
    mesh: Annotated[Path, typer.Argument(metavar="MESH",
                                         help="Mesh file (stl, ply, obj, off, glb).")],
    grasps: Annotated[Path, typer.Argument(metavar="GRASPS.json",
                                           help="Grasp JSON: one grasp or a list.")],
    name: Annotated[str | None, typer.Option("--name", metavar="NAME",
                                             help="Demo name (default: the file's stem).")] = None,
    category: Annotated[str, typer.Option("--category", metavar="CATEGORY",
                                          help="Category, e.g. mug.")] = "uncategorised",
    db: DbOption = None, server: ServerOption = None, api_key: KeyOption = None,
    as_json: JsonOption = False,
) -> None:
    """Store a demo: its qualities, descriptor and features are computed first."""
    from graspcore.errors import GraspError
    from graspcore.grippers.demo import check_grasps

    raw = read_json(grasps)
    try:
        check_grasps(raw, where=grasps.name)
    except GraspError as exc:
        fail(str(exc))
    items = [raw] if isinstance(raw, dict) else list(raw)
    name = name or mesh.stem
    if not mesh.is_file():
        fail(f"cannot read {mesh}")
    if server:
        out = call(server, "POST", "/demos", api_key=api_key,
                   files={"mesh": (mesh.name, mesh.read_bytes())},
                   data={"grasps": json.dumps(items), "name": name, "category": category})
    else:
        out = _local_add(db, mesh, items, name, category)
    if as_json:
        emit_json(out)
    else:
        _print_demo(out)


@demo_app.command("list", cls=Command)
def list_(
    category: Annotated[str | None, typer.Option("--category", metavar="CATEGORY",
                                                 help="Only this category.")] = None,
    skip: Annotated[int, typer.Option(metavar="N", min=0, help="Leave out the first N demos.")] = 0,
    limit: Annotated[int, typer.Option(metavar="N", min=1, max=200,
                                       help="Show at most N demos.")] = 50,
    db: DbOption = None, server: ServerOption = None, api_key: KeyOption = None,
    as_json: JsonOption = False,
) -> None:
    """List stored demos."""
    if server:
        params: dict[str, Any] = {"skip": skip, "limit": limit}
        if category:
            params["category"] = category
        out = call(server, "GET", "/demos", api_key=api_key, params=params)
    else:
        from service.storage import repository as repo

        database = open_db(db)
        with database.read_session() as s:
            demos, count = repo.list_demos(s, skip=skip, limit=limit, category=category)
            out = {"data": [repo.demo_public(d).model_dump(mode="json") for d in demos],
                   "count": count}
        database.dispose()
    if as_json:
        emit_json(out)
        return
    for d in out["data"]:
        typer.echo(f"{d['id']:>5}  {d['category']:<16} {d['name']:<24} {d['n_grasps']} grasps, "
                   f"{d['n_faces']} faces")
    typer.echo(f"{len(out['data'])} of {out['count']} demos")


def _local_get(db: str | None, demo_id: int) -> dict[str, Any]:
    from service.storage import repository as repo

    database = open_db(db)
    with database.read_session() as s:
        demo = repo.get_demo(s, demo_id=demo_id)
        if demo is None:
            fail(f"no demo with id {demo_id}")
        out = repo.demo_public(demo).model_dump(mode="json")
    database.dispose()
    return out


def _demo_mesh(db: str | None, server: str | None, api_key: str | None, demo_id: int,
               fmt: str) -> tuple[bytes, str]:
    if server:
        return call(server, "GET", f"/demos/{demo_id}/mesh", api_key=api_key), fmt
    from service.storage import repository as repo

    database = open_db(db)
    with database.read_session() as s:
        found = repo.demo_mesh(s, demo_id=demo_id)
    database.dispose()
    if found is None:
        fail(f"no demo with id {demo_id}")
    return bytes(found[0]), found[1]


@demo_app.command("show", cls=Command)
def show(
    demo_id: Annotated[int, typer.Argument(metavar="DEMO_ID", help="Demo id.")],
    db: DbOption = None, server: ServerOption = None, api_key: KeyOption = None,
    view: ViewOption = None, png: PngOption = None,
    as_json: JsonOption = False,
) -> None:
    """Show one demo with its grasps (--view out.html, --png out.png: a 3-D view of them)."""
    check_outputs(view, png)
    out = (call(server, "GET", f"/demos/{demo_id}", api_key=api_key) if server
           else _local_get(db, demo_id))
    if view is not None or png is not None:
        data, fmt = _demo_mesh(db, server, api_key, demo_id, out["mesh_format"])
        out["figures"] = [str(p) for p in demo_figures(out, data, fmt, view, png)]
    if as_json:
        emit_json(out)
    else:
        _print_demo(out)
        for path in out.get("figures", []):
            typer.echo(f"wrote {path}")


@demo_app.command("delete", cls=Command)
def delete(
    demo_id: Annotated[int, typer.Argument(metavar="DEMO_ID", help="Demo id.")],
    db: DbOption = None, server: ServerOption = None, api_key: KeyOption = None,
    as_json: JsonOption = False,
) -> None:
    """Delete a demo with its grasps and cached features."""
    if server:
        call(server, "DELETE", f"/demos/{demo_id}", api_key=api_key)
    else:
        from service.storage import repository as repo

        database = open_db(db)
        with database.write_session() as s:
            demo = repo.get_demo(s, demo_id=demo_id)
            if demo is None:
                fail(f"no demo with id {demo_id}")
            repo.delete_demo(s, demo=demo)
        database.dispose()
    if as_json:
        emit_json({"deleted": demo_id})
    else:
        typer.echo(f"deleted demo {demo_id}")
