"""``graspdb correspond DEMO_MESH NEW_MESH``: demo sample points and their new-mesh images."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from graspcore.errors import GraspError
from service.cli._app import Command, app, emit_json, fail, read_mesh


@app.command(cls=Command)
def correspond(
    demo_mesh: Annotated[Path, typer.Argument(metavar="DEMO_MESH",
                                              help="Demo mesh file (stl, ply, obj, off, glb).")],
    new_mesh: Annotated[Path, typer.Argument(metavar="NEW_MESH", help="New mesh file.")],
    demo_samples: Annotated[int, typer.Option(metavar="N",
                                              help="Demo samples (BP variables).")] = 60,
    new_samples: Annotated[int, typer.Option(metavar="N", help="New-mesh samples (labels).")] = 170,
    seed: Annotated[int, typer.Option("--seed", metavar="SEED", help="Seed of the sampling.")] = 0,
    refine: Annotated[
        bool, typer.Option(help="Refine each assignment to the full-resolution new mesh.")
    ] = False,
    spectral: Annotated[
        bool, typer.Option(help="Spectral refinement (ZoomOut on Laplace-Beltrami eigenbases) "
                           "from the MRF's map, then the affine one; implies --refine.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Correspondence from demo samples to new-mesh vertices (Markov network + loopy BP)."""
    from graspcore.correspondence import CorrespondenceParams
    from graspcore.correspondence import correspond as run
    from graspcore.features import compute_features

    if demo_samples < 2:
        fail(f"--demo-samples must be >= 2, got {demo_samples}")
    if new_samples < 2:
        fail(f"--new-samples must be >= 2, got {new_samples}")
    dm = read_mesh(demo_mesh)
    nm = read_mesh(new_mesh)
    if demo_samples > dm.n_vertices:
        fail(f"--demo-samples {demo_samples} exceeds the demo mesh's {dm.n_vertices} vertices")
    if new_samples > nm.n_vertices:
        fail(f"--new-samples {new_samples} exceeds the new mesh's {nm.n_vertices} vertices")
    try:
        df = compute_features(dm, demo_samples, seed=seed)
        nf = compute_features(nm, new_samples, seed=seed)
        c = run(df, nf, params=CorrespondenceParams(spectral=spectral),
                new_mesh=nm if refine or spectral else None, demo_mesh=dm)
    except GraspError as exc:
        fail(str(exc))
    import numpy as np

    seconds = {"demo_features": sum(df.seconds.values()), "new_features": sum(nf.seconds.values())}
    seconds.update(c.seconds)
    demo_points = np.asarray(dm.vertices[c.demo_vertices])
    new_points = np.asarray(nm.vertices[c.new_vertices])
    payload = {
        "demo_vertices": c.demo_vertices,
        "new_vertices": c.new_vertices,
        "demo_points": demo_points,
        "new_points": new_points,
        "confidence": c.confidence,
        "iterations": c.iterations,
        "converged": c.converged,
        "seconds": seconds,
    }
    if as_json:
        emit_json(payload)
        return
    typer.echo(f"demo {demo_mesh} ({dm.n_vertices} vertices), new {new_mesh} "
               f"({nm.n_vertices} vertices)")
    typer.echo(f"BP iterations {c.iterations}, converged {'yes' if c.converged else 'no'}, "
               f"mean confidence {float(np.mean(c.confidence)):.3f}, "
               f"{seconds['demo_features'] + seconds['new_features'] + seconds['total']:.2f} s")
    typer.echo(f"{'#':>4}  {'demo point':>30}  {'new point':>30}  conf")
    for i, (p, q, w) in enumerate(zip(demo_points, new_points, c.confidence, strict=True)):
        typer.echo(f"{i:4d}  {p[0]:9.4f} {p[1]:9.4f} {p[2]:9.4f}  "
                   f"{q[0]:9.4f} {q[1]:9.4f} {q[2]:9.4f}  {w:.2f}")
