"""``graspdb simulate MESH --grasp G.json --gripper NAME``: close, lift, shake and turn in MuJoCo.

The grasp is a gripper grasp (``pose`` 4x4 + ``width``, as ``GripperGrasp.to_json()`` writes) or a
contact grasp, whose gripper configuration is solved first (:mod:`graspcore.simulation.run`).
Convex decompositions are cached on disk, keyed by the mesh's content hash and the decomposition
parameters, under ``$XDG_CACHE_HOME/graspdb/decompositions`` (``~/.cache/graspdb/decompositions``
when ``XDG_CACHE_HOME`` is unset; ``--cache-dir`` overrides it, ``--no-cache`` skips it).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from graspcore.errors import GraspError
from service.cli._app import Command, app, emit_json, fail, read_json, read_mesh


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/graspdb/decompositions`` (``~/.cache`` when unset or not absolute)."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    root = Path(base) if base and Path(base).is_absolute() else Path.home() / ".cache"
    return root / "graspdb" / "decompositions"


@app.command(cls=Command)
def simulate(
    mesh: Annotated[Path, typer.Argument(metavar="MESH",
                                         help="Mesh file (stl, ply, obj, off, glb).")],
    grasp: Annotated[Path, typer.Option("--grasp", metavar="GRASP.json",
                                        help="Gripper grasp JSON (pose, width) or "
                                        "contact grasp JSON (solved for the gripper first).")],
    gripper: Annotated[str, typer.Option(metavar="MODEL",
                                         help="Gripper model: robotiq_2f85, franka_hand, "
                                         "parallel_jaw.")],
    trials: Annotated[int, typer.Option(metavar="N",
                                        min=1, max=1024, help="Perturbed trials.")] = 16,
    seed: Annotated[int, typer.Option("--seed", metavar="SEED",
                                      min=0, help="Seed of the perturbations.")] = 0,
    density: Annotated[float, typer.Option(metavar="KG/M3",
                                           help="Object density (kg/m^3).")] = 500.0,
    method: Annotated[str, typer.Option(metavar="coacd|convex_hull",
                                        help="Collision geometry: coacd (convex decomposition) "
                                        "or convex_hull.")] = "coacd",
    workers: Annotated[int, typer.Option(metavar="N",
                                         min=1, max=64, help="Processes for the trials.")] = 1,
    png: Annotated[Path | None, typer.Option("--png", metavar="FILE.png",
                                             help="Write a filmstrip PNG of trial 0.")]
    = None,
    cache_dir: Annotated[Path | None, typer.Option(metavar="DIR",
                                                   help="Decomposition cache directory "
                                                   "(default $XDG_CACHE_HOME/graspdb/"
                                                   "decompositions).")] = None,
    no_cache: Annotated[bool, typer.Option("--no-cache", help="Do not read or write the "
                                           "decomposition cache.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Physical validation: N perturbed MuJoCo trials of one grasp; success rate with a Wilson
    95 % interval, per-trial outcomes and Dex-Net's robust quality."""
    from graspcore.simulation import DecompositionCache
    from graspcore.simulation.run import simulate as run

    if method not in ("coacd", "convex_hull"):
        fail(f"--method must be coacd or convex_hull, not {method!r}")
    if png is not None and png.parent and not png.parent.is_dir():
        fail(f"--png {png}: directory {png.parent} does not exist")
    m = read_mesh(mesh)
    raw = read_json(grasp)
    cache = None if no_cache else DecompositionCache(cache_dir or default_cache_dir())
    try:
        sim = run(m, raw, gripper, trials=trials, seed=seed, density=density, cache=cache,
                  method=method, filmstrip_png=png is not None, workers=workers,
                  where=grasp.name)
    except GraspError as exc:
        fail(str(exc))
    payload = sim.to_json()
    payload["mesh"] = str(mesh)
    if png is not None:
        if sim.result.filmstrip_png is not None:
            try:
                png.write_bytes(sim.result.filmstrip_png)
            except OSError as exc:
                fail(f"cannot write {png}: {exc.strerror or exc}")
            payload["png"] = str(png)
        else:
            payload["png"] = None
    if as_json:
        emit_json(payload)
        return
    r, d = sim.result, sim.object.decomposition
    lo, hi = r.interval
    typer.echo(f"mesh          {mesh}  ({m.n_vertices} vertices, {m.n_faces} faces)")
    typer.echo(f"gripper       {gripper}  width {sim.grasp.width * 1000:.1f} mm"
               + ("  (solved from contacts)" if sim.solved else ""))
    typer.echo(f"object        {sim.object.mass.mass * 1000:.0f} g, {d.n_parts} collision "
               f"part(s) ({d.method}{', cached' if d.from_cache else ''})")
    typer.echo(f"success       {r.successes}/{r.n_trials} = {r.rate:.1%}  "
               f"Wilson 95 % [{lo:.1%}, {hi:.1%}]   ({r.sim_version}, seed {r.seed})")
    fails = payload["failures"]
    typer.echo("outcomes      " + ", ".join(f"{k} {v}" for k, v in fails.items()))
    if r.quality is not None:
        typer.echo(f"robust eps    PFC {r.quality.p_force_closure:.2f}, "
                   f"mean eps_l1 {r.quality.robust_epsilon:.4f}")
    typer.echo(f"time          {r.seconds:.2f} s ({r.cpu_seconds_per_trial:.3f} CPU s/trial)")
    for note in r.notes:
        typer.echo(f"note          {note}")
    if png is not None:
        typer.echo(f"filmstrip     {png if payload['png'] else 'not written (see notes)'}")
