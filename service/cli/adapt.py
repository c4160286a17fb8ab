"""``graspdb adapt NEW_MESH``: adapt a demo grasp (or a library's) to a new mesh.

Either one demo (``--demo-mesh M --grasp G.json``) or a library folder (``--library DIR``) of
category subfolders holding meshes with their grasps beside them (``DIR/mug/a.ply`` +
``DIR/mug/a.grasp.json``, one grasp or a list). With a library the demos are ranked by shape
descriptor distance; with ``--db`` by the catalog's ranking, as the service ranks them.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from graspcore.constants import GRASP
from graspcore.errors import GraspError
from service.cli._app import app, emit_json, fail, read_json, read_mesh
from service.cli._figures import (
    PngOption,
    ViewOption,
    adaptation_figures,
    check_outputs,
    server_figures,
)
from service.cli._remote import DbOption, KeyOption, ServerOption, call, open_db

MESH_SUFFIXES = (".ply", ".stl", ".obj", ".off", ".glb")


def _library(directory: Path) -> list[tuple[str, Path, Path]]:
    """(demo id ``category/name``, mesh path, grasp path) of every demo in a library folder."""
    if not directory.is_dir():
        fail(f"--library {directory} is not a directory")
    out = []
    for sub in sorted(p for p in directory.iterdir() if p.is_dir()):
        for mesh in sorted(sub.iterdir()):
            if mesh.suffix.lower() not in MESH_SUFFIXES:
                continue
            grasp = mesh.with_name(mesh.stem + ".grasp.json")
            if grasp.exists():
                out.append((f"{sub.name}/{mesh.stem}", mesh, grasp))
    if not out:
        fail(f"--library {directory} holds no DIR/<category>/<name>.<mesh> with a "
             f"<name>.grasp.json beside it")
    return out


def _grasps(path: Path, mesh: Any) -> list[Any]:
    from graspcore.grippers.demo import grasps_on_mesh

    try:  # contact grasps, or gripper grasps closed on the demo mesh
        return grasps_on_mesh(read_json(path), mesh, where=path.name)
    except GraspError as exc:
        fail(str(exc))


@app.command()
def adapt(
    new_mesh: Annotated[Path, typer.Argument(help="The new object's mesh (stl ply obj off glb).")],
    demo_mesh: Annotated[Path | None, typer.Option(help="One demo mesh (with --grasp).")] = None,
    grasp: Annotated[Path | None, typer.Option(help="Its grasp JSON (a grasp or a list).")] = None,
    library: Annotated[Path | None, typer.Option(
        help="Folder of category subfolders: DIR/mug/a.ply + DIR/mug/a.grasp.json.")] = None,
    k: Annotated[int, typer.Option("-k", "--k", help="Candidates tried (fallback).")] = 5,
    label: Annotated[str | None, typer.Option(help="Adapt only grasps with this label.")] = None,
    epsilon: Annotated[float, typer.Option(help="Quality to exceed.")] = GRASP.good_epsilon,
    friction: Annotated[float, typer.Option(help="Coulomb friction mu.")] = GRASP.friction,
    upright: Annotated[str, typer.Option(help="as_is or pca (stand a lying mesh up).")] = "as_is",
    keep_shape: Annotated[bool, typer.Option(help="Keep the demo grasp's shape.")] = True,
    fallback: Annotated[bool, typer.Option(help="Try the next candidate on failure.")] = True,
    seed: Annotated[int, typer.Option(help="Sampling seed.")] = 0,
    gripper: Annotated[str | None, typer.Option(
        help="Also solve this gripper's configuration: parallel_jaw, robotiq_2f85, franka_hand "
             "or three_finger (a grasp it cannot execute fails; the next is tried).")] = None,
    db: DbOption = None,
    server: ServerOption = None,
    api_key: KeyOption = None,
    view: ViewOption = None,
    png: PngOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Adapt a demo grasp to NEW_MESH: correspond, hill-climb, fall back down the ranking."""
    from graspcore.pipeline import AdaptParams, Candidate
    from graspcore.pipeline import adapt as run_adapt

    t0 = time.perf_counter()
    sources = sum(x is not None for x in (library, demo_mesh, db, server))
    if sources != 1:
        fail("give either --library DIR, --demo-mesh M with --grasp G.json, --db URL or "
             "--server URL" + (" (only one)" if sources > 1 else ""))
    check_outputs(view, png)
    if server is not None:
        out = _adapt_on_server(server, api_key, new_mesh, as_json, k=k, label=label,
                               epsilon=epsilon, friction=friction, upright=upright, seed=seed,
                               gripper=gripper)
        server_figures(server, api_key, out["id"], view, png, quiet=as_json)
        return
    if demo_mesh is not None and grasp is None:
        fail("--demo-mesh needs --grasp G.json")
    if k < 1:
        fail(f"-k must be >= 1, got {k}")
    target = read_mesh(new_mesh)
    ranking = "single_demo"
    if db is not None:
        ranking = "descriptor (database)"
        candidates = _stored_candidates(db, target, k)
    elif demo_mesh is not None:
        m = read_mesh(demo_mesh)
        assert grasp is not None
        candidates = [Candidate(demo_mesh.stem, m, _grasps(grasp, m), name=demo_mesh.name)]
    else:
        assert library is not None
        entries = []
        for demo_id, mpath, gpath in _library(library):
            m = read_mesh(mpath)
            entries.append(Candidate(demo_id, m, _grasps(gpath, m), name=mpath.name))
        from graspcore.descriptor import compute_descriptor

        ranking = "descriptor"
        d_new = compute_descriptor(target)
        scored = [(d_new.distance(compute_descriptor(c.mesh)), c) for c in entries]
        scored.sort(key=lambda dc: dc[0])
        candidates = [Candidate(c.demo_id, c.mesh, c.grasps, distance=d, name=c.name)
                      for d, c in scored]
    try:
        params = AdaptParams(k=k, epsilon=epsilon, friction=friction, upright=upright,
                             label=label, keep_shape=keep_shape, fallback=fallback, seed=seed,
                             gripper=gripper)
        result = run_adapt(target, candidates, params)
    except GraspError as exc:
        fail(str(exc))
    payload = {"success": result.success, "demo": result.demo_id, **result.to_json()}
    payload["ranking"] = ranking
    chosen = next((c.mesh for c in candidates if c.demo_id == result.demo_id), None)
    payload["figures"] = [str(p) for p in adaptation_figures(
        result.to_json(), target, chosen, view, png, friction=friction)]
    payload["seconds"]["cli_total"] = time.perf_counter() - t0
    if as_json:
        emit_json(payload)
        return
    typer.echo(f"new mesh   {new_mesh}  ({target.n_vertices} vertices)")
    typer.echo(f"ranking    {ranking}; {len(candidates)} demo(s), k = {k}")
    for a in result.attempts:
        typer.echo(
            f"  {a.outcome:7s} demo {a.demo_id} [{a.grasp_label or '-'}] dist {a.distance:.4g} "
            f"BP {a.bp_iterations} it{' (conv)' if a.converged else ''} conf "
            f"{a.mean_confidence:.2f}  eps {a.initial_epsilon:.4f} -> {a.final_epsilon:.4f} "
            f"({a.rounds} rounds, {a.evaluations} evals)  {a.reason}"
        )
    verdict = "success" if result.success else "FAILED (best attempt shown)"
    typer.echo(f"result     {verdict}: demo {result.demo_id}")
    if result.grasp is not None:
        g = result.grasp
        typer.echo(f"epsilon_l1 {g.final_epsilon:.6f}  (initial {g.initial_epsilon:.6f})")
        for v, p, n in zip(g.vertices, g.positions, g.normals, strict=True):
            typer.echo(f"  vertex {int(v):7d}  p = [{p[0]: .4f} {p[1]: .4f} {p[2]: .4f}]  "
                       f"n = [{n[0]: .3f} {n[1]: .3f} {n[2]: .3f}]")
    _echo_gripper(payload.get("gripper"))
    for path in payload["figures"]:
        typer.echo(f"wrote      {path}")
    typer.echo(f"seconds    {payload['seconds']['cli_total']:.3f} total")


def _echo_gripper(g: dict[str, Any] | None) -> None:
    """The gripper configuration's headline and its pose in the upload's frame."""
    if not g:
        return
    if not g["valid"]:
        typer.echo(f"gripper    {g['model']}: no valid configuration ({g['failure']}: "
                   f"{g['detail']})")
        return
    opening = (f"width {g['width']:.4f} m" if g["width"] is not None
               else "joints [" + " ".join(f"{q:.3f}" for q in g["joints"]) + "]")
    typer.echo(f"gripper    {g['model']}: {opening}, eps {g['epsilon']:.4f} "
               f"({g['contact_model']}), approach "
               + "[" + " ".join(f"{x: .3f}" for x in g["upload"]["approach"]) + "]")
    typer.echo("pose       (grasp frame -> the mesh as given; x closing, z approach)")
    for row in g["upload"]["pose"]:
        typer.echo("  [" + " ".join(f"{x: .5f}" for x in row) + "]")


def _stored_candidates(db: str, target: Any, k: int) -> list[Any]:
    """The k demos of a database nearest to ``target``, with their cached features (the
    catalog's ranking and loader, as the service uses them)."""
    from service.catalog import demos as catalog
    from service.catalog.features import descriptor_bytes
    from service.catalog.index import MemoryIndex
    from service.catalog.records import Ranked
    from service.jobs.compute import pipeline_candidates
    from service.settings import Settings

    database = open_db(db)
    try:
        index = MemoryIndex.load(database)
        if len(index) == 0:
            fail(f"{database.url} holds no demos with a current descriptor")
        found = catalog.rank(database, index, descriptor_bytes(target), k)
        stored = catalog.load_candidates(database, [Ranked(c.demo_id, c.distance) for c in found],
                                         demo_samples=Settings().demo_samples)
    finally:
        database.dispose()
    return pipeline_candidates(stored)


def _adapt_on_server(server: str, api_key: str | None, new_mesh: Path, as_json: bool,
                     **options: Any) -> dict[str, Any]:
    """``adapt --server URL``: POST /adapt to a running service and show the stored result."""
    try:
        data = new_mesh.read_bytes()
    except OSError as exc:
        fail(f"cannot read {new_mesh}: {exc.strerror or exc}")
    form = {k: str(v) for k, v in options.items() if v is not None}
    out = call(server, "POST", "/adapt", api_key=api_key, timeout=900.0,
               files={"mesh": (new_mesh.name, data)}, data=form)
    if as_json:
        emit_json(out)
        return dict(out)
    result = out.get("result") or {}
    typer.echo(f"adaptation {out['id']}  {out['status']}  ({server}/adaptations/{out['id']})")
    for a in result.get("attempts", []):
        typer.echo(f"  {a['outcome']:7s} demo {a['demo_id']} [{a['grasp_label'] or '-'}] "
                   f"eps {a['initial_epsilon']:.4f} -> {a['final_epsilon']:.4f}  {a['reason']}")
    grasp = result.get("grasp")
    if grasp:
        typer.echo(f"epsilon_l1 {grasp['final_epsilon']:.6f} from demo {result['demo_id']}")
        for c in grasp["contacts"]:
            p = c["position"]
            typer.echo(f"  vertex {c['vertex']:7d}  p = [{p[0]: .4f} {p[1]: .4f} {p[2]: .4f}]")
    _echo_gripper(result.get("gripper"))
    return dict(out)
