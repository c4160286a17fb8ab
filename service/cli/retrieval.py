"""``graspdb descriptor MESH`` and ``graspdb retrieve MESH --library DIR``: shape retrieval."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from graspcore.errors import GraspError
from service.cli._app import app, emit_json, fail, read_mesh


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
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Spherical-harmonic shape descriptor (32 radii x 16 bands) of a mesh."""
    from graspcore.descriptor import compute_descriptor

    m = read_mesh(mesh)
    try:
        d = compute_descriptor(m)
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
    library: Annotated[Path, typer.Option(
        help="Folder of category subfolders of meshes (DIR/mug/a.ply).")],
    k: Annotated[int, typer.Option("-k", "--k", help="Number of results.")] = 5,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Rank the meshes of a library folder by shape-descriptor distance to MESH."""
    from graspcore.descriptor import compute_descriptor
    from graspcore.retrieval import DemoIndex

    if k < 1:
        fail(f"-k must be at least 1, got {k}")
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
