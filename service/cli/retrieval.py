"""``graspdb descriptor MESH`` and ``graspdb retrieve MESH``: shape retrieval (the combined
two-stage ranking of docs/retrieval.md, or SH distance, with the novelty of the best)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from graspcore.errors import GraspError
from service.cli._app import Command, app, emit_json, fail, read_mesh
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


@app.command(cls=Command)
def descriptor(
    mesh: Annotated[Path, typer.Argument(metavar="MESH",
                                         help="Mesh file (stl, ply, obj, off, glb).")],
    distance: Annotated[str, typer.Option(metavar="subvoxel|voxel",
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


@app.command(cls=Command)
def retrieve(
    mesh: Annotated[Path, typer.Argument(metavar="MESH",
                                         help="Query mesh file (stl, ply, obj, off, glb).")],
    library: Annotated[Path | None, typer.Option(metavar="DIR",
        help="Folder of category subfolders of meshes (DIR/mug/a.ply).")] = None,
    k: Annotated[int, typer.Option("-k", "--k", metavar="N", help="Number of results.")] = 5,
    db: DbOption = None,
    server: ServerOption = None,
    api_key: KeyOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Rank stored demos (--db, the default; or --server) or a library folder's meshes for
    MESH (GRASPDB_RETRIEVAL: combined two-stage ranking, or sh), with its novelty."""
    from graspcore.mesh_io import load_mesh
    from graspcore.rerank import compute_features
    from service.catalog.retrieval import rank_library
    from service.settings import Settings

    if k < 1:
        fail(f"-k must be at least 1, got {k}")
    if sum(x is not None for x in (library, db, server)) > 1:
        fail("give at most one of --library, --db and --server")
    if library is None:
        _retrieve_stored(mesh, k, db, server, api_key, as_json)
        return
    mode = Settings().retrieval
    entries = library_meshes(library)
    query = read_mesh(mesh)
    try:
        qf = compute_features(query)
    except GraspError as exc:
        fail(f"{mesh}: {exc}")
    usable, feats = [], []
    for path, category in entries:
        try:
            feats.append(compute_features(load_mesh(path.read_bytes(), path.suffix)))
        except (OSError, GraspError) as exc:
            typer.echo(f"graspdb: warning: skipping {path}: {exc}", err=True)
            continue
        usable.append((path, category))
    if not usable:
        fail(f"no usable mesh in library {library}")
    hits, novelty = rank_library(qf, feats, k, mode)
    ranked = [
        {"path": str(usable[int(c.id)][0]), "category": usable[int(c.id)][1],
         "distance": c.terms["sh"], "score": c.score, "stage1_score": c.stage1_score,
         "stage2_score": c.stage2_score, "terms": dict(c.terms)}
        for c in hits
    ]
    out = {"retrieval": mode, "candidates": ranked,
           "novelty": novelty}
    if as_json:
        emit_json(out)
        return
    typer.echo(f"query {mesh}  ({query.n_faces} faces); library {library}: {len(usable)} meshes")
    _print_ranking(out, lambda r: r["path"])


def _print_ranking(out: dict[str, Any], where: Callable[[dict[str, Any]], str]) -> None:
    typer.echo(f"ranking {out['retrieval']}  (score; SH distance)")
    for rank, r in enumerate(out["candidates"], 1):
        score = r.get("score")
        typer.echo(f"{rank:3d}  {score if score is not None else float('nan'):.4f}  "
                   f"{r['distance']:.4f}  {r['category']:<14} {where(r)}")
    n = out.get("novelty")
    if n:
        verdict = "NOVEL: nothing stored is similar" if n["novel"] else "familiar"
        typer.echo(f"novelty {n['score']:.3f} (threshold {n['threshold']:.3f}): {verdict}")


def _retrieve_stored(mesh: Path, k: int, db: str | None, server: str | None,
                     api_key: str | None, as_json: bool) -> None:
    """``retrieve`` against the demos of a database or of a running service."""
    if not mesh.is_file():
        fail(f"cannot read {mesh}")
    if server:
        got = call(server, "POST", "/retrieve", api_key=api_key,
                   files={"mesh": (mesh.name, mesh.read_bytes())}, data={"k": str(k)})
        out = {"retrieval": got.get("retrieval"), "candidates": got["candidates"],
               "novelty": got.get("novelty")}
        where = server
    else:
        import numpy as np

        from graspcore.rerank import compute_features
        from service.catalog.features import descriptor_bytes
        from service.catalog.index import MemoryIndex
        from service.catalog.retrieval import RetrievalTable
        from service.catalog.retrieval import retrieve as rank_stored
        from service.settings import Settings

        query = read_mesh(mesh)
        settings = Settings()
        database = open_db(db)
        try:
            index = MemoryIndex.load(database)
            vector = descriptor_bytes(query)
            features = compute_features(query, descriptor=np.frombuffer(vector, dtype="<f4"))
            found = rank_stored(database, index, RetrievalTable.load(database),
                                descriptor=vector, features=features, k=k,
                                mode=settings.retrieval) if len(index) else None
        except GraspError as exc:
            fail(f"{mesh}: {exc}")
        finally:
            database.dispose()
        where = database.url
        out = {"retrieval": settings.retrieval if found is None else found.mode,
               "candidates": [] if found is None else
               [c.model_dump() for c in found.candidates],
               "novelty": None if found is None or found.novelty is None
               else found.novelty.model_dump(mode="json")}
    if as_json:
        emit_json(out)
        return
    typer.echo(f"query {mesh}; {where}: {len(out['candidates'])} candidates")
    _print_ranking(out, lambda r: f"demo {r['demo_id']} {r['name']}")
