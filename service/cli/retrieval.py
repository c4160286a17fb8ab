"""``graspdb descriptor MESH`` and ``graspdb retrieve MESH --library DIR``: shape retrieval."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from graspcore.errors import GraspError
from service.cli._app import app, emit_json, fail, read_mesh
from service.cli._remote import DbOption, KeyOption, ServerOption, call, open_db


def library_meshes(library: Path) -> list[tuple[Path, str]]:
    """``(path, category)`` of every mesh file in the category subfolders of ``library``."""
    from graspcore.mesh_io import ACCEPTED_FORMATS

    if not library.is_dir():
        fail(f"library {library} is not a directory")
    found = []
    for sub in sorted(p for p in library.iterdir() if p.is_dir()):
        for f in sorted(sub.iterdir()):
            if f.is_file() and f.suffix.lower().lstrip(".") in ACCEPTED_FORMATS:
                found.append((f, sub.name))
    if not found:
        fail(f"library {library} holds no meshes in category subfolders "
             f"({', '.join(ACCEPTED_FORMATS)})")
    return found


@app.command()
def descriptor(
    mesh: Annotated[Path, typer.Argument(help="Mesh file (stl, ply, obj, off, glb).")],
    distance: Annotated[str, typer.Option(
        help="Distance to the rasterised surface: subvoxel (default) or voxel (the reference)."
    )] = "subvoxel",
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Spherical-harmonic shape descriptor (32 radii x 16 bands) of a mesh."""
    from graspcore.descriptor import DISTANCES, compute_descriptor

    if distance not in DISTANCES:
        fail(f"--distance must be one of {', '.join(DISTANCES)}, got {distance!r}")
    m = read_mesh(mesh)
    try:
        d = compute_descriptor(m, distance=distance)
    except GraspError as exc:
        fail(f"{mesh}: {exc}")
    if as_json:
        emit_json({
            "values": d.values.astype(float),
            "shape": list(d.values.shape),
            "seconds": d.seconds,
            "timings": dict(d.timings),
            "version": d.version,
            "occupied_voxels": d.occupied_voxels,
            "clipped_fraction": d.clipped_fraction,
        })
        return
    energy = (d.values.astype(float) ** 2).sum(axis=0)
    typer.echo(f"mesh        {mesh}  ({m.n_vertices} vertices, {m.n_faces} faces)")
    typer.echo(f"descriptor  32 radii x 16 bands, unit norm, {d.version}")
    typer.echo(f"seconds     {d.seconds:.4f}  ("
               + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in d.timings.items()) + ")")
    typer.echo(f"voxels      {d.occupied_voxels} occupied; clipped {d.clipped_fraction:.1%}")
    typer.echo("band energy " + " ".join(f"{e:.3f}" for e in energy))
    typer.echo(f"peak radius {int(d.values[:, 0].argmax())} (band 0)")


@app.command()
def retrieve(
    mesh: Annotated[Path, typer.Argument(help="Query mesh file (stl, ply, obj, off, glb).")],
    library: Annotated[Path | None, typer.Option(
        help="Folder of category subfolders of meshes (DIR/mug/a.ply).")] = None,
    k: Annotated[int, typer.Option("-k", "--k", help="Number of results.")] = 5,
    db: DbOption = None,
    server: ServerOption = None,
    api_key: KeyOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Rank stored demos (--db, the default; or --server) or a library folder's meshes by
    shape-descriptor distance to MESH."""
    from graspcore.descriptor import compute_descriptor
    from graspcore.retrieval import DemoIndex

    if k < 1:
        fail(f"-k must be at least 1, got {k}")
    if sum(x is not None for x in (library, db, server)) > 1:
        fail("give at most one of --library, --db and --server")
    if library is None:
        _retrieve_stored(mesh, k, db, server, api_key, as_json)
        return
    entries = library_meshes(library)
    query = read_mesh(mesh)
    try:
        qd = compute_descriptor(query)
    except GraspError as exc:
        fail(f"{mesh}: {exc}")
    index = DemoIndex()
    for i, (path, _) in enumerate(entries):
        from graspcore.mesh_io import load_mesh

        try:
            index.add(i, compute_descriptor(load_mesh(path.read_bytes(), path.suffix)).vector)
        except (OSError, GraspError) as exc:
            typer.echo(f"graspdb: warning: skipping {path}: {exc}", err=True)
    if len(index) == 0:
        fail(f"no usable mesh in library {library}")
    ranked = [
        {"path": str(entries[int(i)][0]), "category": entries[int(i)][1], "distance": dist}
        for i, dist in index.query(qd.vector, k)
    ]
    if as_json:
        emit_json(ranked)
        return
    typer.echo(f"query {mesh}  ({query.n_faces} faces); library {library}: {len(index)} meshes")
    for rank, r in enumerate(ranked, 1):
        typer.echo(f"{rank:3d}  {r['distance']:.4f}  {r['category']:<14} {r['path']}")


def _retrieve_stored(mesh: Path, k: int, db: str | None, server: str | None,
                     api_key: str | None, as_json: bool) -> None:
    """``retrieve`` against the demos of a database or of a running service."""
    if not mesh.is_file():
        fail(f"cannot read {mesh}")
    if server:
        out = call(server, "POST", "/retrieve", api_key=api_key,
                   files={"mesh": (mesh.name, mesh.read_bytes())}, data={"k": str(k)})
        ranked, where = out["candidates"], server
    else:
        from service.catalog import demos as catalog
        from service.catalog.features import descriptor_bytes
        from service.catalog.index import MemoryIndex

        query = read_mesh(mesh)
        database = open_db(db)
        try:
            index = MemoryIndex.load(database)
            hits = catalog.rank(database, index, descriptor_bytes(query), k) if len(index) else []
        finally:
            database.dispose()
        where = database.url
        ranked = [c.model_dump() for c in hits]
    if as_json:
        emit_json(ranked)
        return
    typer.echo(f"query {mesh}; {where}: {len(ranked)} candidates")
    for rank, r in enumerate(ranked, 1):
        typer.echo(f"{rank:3d}  {r['distance']:.4f}  {r['category']:<14} demo {r['demo_id']} "
                   f"{r['name']}")
