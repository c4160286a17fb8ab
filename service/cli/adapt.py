"""``graspdb adapt NEW_MESH``: adapt a demo grasp (or a library's) to a new mesh.

Either one demo (``--demo-mesh M --grasp G.json``) or a library folder (``--library DIR``) of
category subfolders holding meshes with their grasps beside them (``DIR/mug/a.ply`` +
``DIR/mug/a.grasp.json``, one grasp or a list). With a library or ``--db`` the demos are ranked
as the service ranks them (``GRASPDB_RETRIEVAL``: the combined two-stage ranking by default, or
SH distance), and ``--require-similar`` adapts nothing when the new mesh is novel.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from graspcore.constants import GRASP
from graspcore.errors import GraspError
from service.cli._app import Command, app, emit_json, fail, read_json, read_mesh
from service.cli._figures import (
    PngOption,
    ViewOption,
    adaptation_figures,
    check_outputs,
    server_figures,
)
from service.cli._remote import KeyOption, ServerOption, SourceDbOption, call, open_db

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


@app.command(cls=Command)
def adapt(
    new_mesh: Annotated[Path | None, typer.Argument(metavar="NEW_MESH",
        help="The new object's mesh (stl ply obj off glb); or give --cloud or --depth.")] = None,
    cloud: Annotated[Path | None, typer.Option("--cloud", metavar="CLOUD",
        help="Instead of NEW_MESH: a point cloud (.ply, .pcd, .npy (n,3)/(n,6)).")] = None,
    depth: Annotated[list[Path] | None, typer.Option("--depth", metavar="DEPTH",
        help="Instead of NEW_MESH: a depth image (.png 16-bit mm, .npy metres); repeat for "
        "several views.")] = None,
    intrinsics: Annotated[str | None, typer.Option(metavar="JSON|FILE",
        help='With --depth: JSON {"fx","fy","cx","cy"} in pixels, or a file holding it.')]
    = None,
    camera_pose: Annotated[str | None, typer.Option(metavar="JSON|FILE",
        help="With --depth: JSON 4x4 camera-to-world (OpenCV frame), or a list of one per "
        "image, or a file holding it.")] = None,
    reconstruction: Annotated[str, typer.Option(metavar="poisson|ball_pivoting",
        help="With --cloud/--depth: poisson or ball_pivoting.")] = "poisson",
    complete: Annotated[str, typer.Option(metavar="none|revolution",
        help="With --cloud/--depth: revolution completes a partial view by revolving its "
        "profile about a fitted vertical axis; contacts may then lie on inferred surface, "
        "each contact says so (observed, distance_to_observed).")] = "none",
    demo_mesh: Annotated[Path | None, typer.Option(metavar="MESH",
                                                   help="One demo mesh (with --grasp).")] = None,
    grasp: Annotated[Path | None, typer.Option(metavar="GRASP.json",
                                               help="Its grasp JSON (a grasp or a list).")] = None,
    library: Annotated[Path | None, typer.Option(metavar="DIR",
        help="Folder of category subfolders: DIR/mug/a.ply + DIR/mug/a.grasp.json.")] = None,
    k: Annotated[int, typer.Option("-k", "--k", metavar="N",
                                   help="Candidates tried (fallback).")] = 5,
    label: Annotated[str | None, typer.Option("--label", metavar="LABEL",
                                              help="Adapt only grasps with this label.")] = None,
    labels: Annotated[str | None, typer.Option(metavar="LABEL,...",
        help="Comma-separated labels in order of preference (overrides --label).")] = None,
    method: Annotated[str, typer.Option(metavar="default|thesis",
        help="default, or thesis: the thesis's algorithm as written.")] = "default",
    epsilon: Annotated[float, typer.Option(metavar="EPS",
                                           help="Quality to exceed.")] = GRASP.good_epsilon,
    friction: Annotated[float, typer.Option(metavar="MU",
                                            help="Coulomb friction mu.")] = GRASP.friction,
    upright: Annotated[str | None, typer.Option(metavar="as_is|pca|auto",
        help="auto (any pose, aligned to the best demo; the default for meshes and clouds), "
        "as_is (take it as it stands; the default for --depth, whose camera poses already "
        "stand it up) or pca (stand a lying mesh up).")
    ] = None,
    units: Annotated[str, typer.Option(metavar="auto|m|cm|mm|in",
        help="Unit of NEW_MESH: auto (metres when plausible, else cm or mm with a warning), m, "
        "cm, mm or in; results are in its own units.")] = "auto",
    keep_shape: Annotated[bool, typer.Option(help="Keep the demo grasp's shape.")] = True,
    fallback: Annotated[bool, typer.Option(help="Try the next candidate on failure.")] = True,
    seed: Annotated[int, typer.Option("--seed", metavar="SEED", help="Sampling seed.")] = 0,
    require_similar: Annotated[bool, typer.Option(
        "--require-similar", help="Adapt nothing when no demo is similar (novel upload): "
        "success false, outcome no_similar_demo.")] = False,
    gripper: Annotated[str | None, typer.Option(metavar="MODEL",
        help="Also solve this gripper's configuration: parallel_jaw, robotiq_2f85, franka_hand "
             "or three_finger (a grasp it cannot execute fails; the next is tried).")] = None,
    simulate_rank: Annotated[int, typer.Option(
        "--simulate-rank", metavar="N", min=0, max=256,
        help="Choose by simulation: N seeded MuJoCo trials of every accepted grasp's gripper "
        "configuration (needs a parallel-jaw --gripper), down the ranking until one holds in "
        "half of them; the best is reported (0: off). Decompositions are cached in "
        "$XDG_CACHE_HOME/graspdb/decompositions.")] = 0,
    simulate_geometry: Annotated[str, typer.Option(
        "--simulate-geometry", metavar="coacd|convex_hull",
        help="Collision geometry of --simulate-rank's trials: coacd (convex decomposition) "
        "or convex_hull (fast; closes cavities and handles). Local runs only.")] = "coacd",
    db: SourceDbOption = None,
    server: ServerOption = None,
    api_key: KeyOption = None,
    view: ViewOption = None,
    png: PngOption = None,
    cache_dir: Annotated[Path | None, typer.Option(metavar="DIR",
        help="Cache of --library descriptors and features (default $GRASPDB_CACHE_DIR, "
        "$XDG_CACHE_HOME/graspdb or ~/.cache/graspdb).")] = None,
    no_cache: Annotated[bool, typer.Option(
        "--no-cache", help="Recompute the --library descriptors and features.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Adapt a demo grasp to NEW_MESH: correspond, hill-climb, fall back down the ranking.

    Stage progress goes to stderr unless --json."""

    def say(message: str) -> None:
        if not as_json:
            typer.echo(f"[{time.perf_counter() - t0:6.2f} s] {message}", err=True)

    from graspcore.pipeline import AdaptParams, Candidate
    from graspcore.pipeline import adapt as run_adapt

    t0 = time.perf_counter()
    sources = sum(x is not None for x in (library, demo_mesh, db, server))
    if sources != 1:
        fail("give either --library DIR, --demo-mesh M with --grasp G.json, --db URL or "
             "--server URL" + (" (only one)" if sources > 1 else ""))
    check_outputs(view, png)
    inputs = sum(x is not None for x in (new_mesh, cloud)) + bool(depth)
    if inputs != 1:
        fail("give exactly one of NEW_MESH, --cloud FILE and --depth FILE...")
    upload = None if new_mesh is not None else _cloud_upload(
        cloud, depth or [], intrinsics, camera_pose, reconstruction, complete)
    if upright is None:
        from service.jobs.requests import default_upright

        upright = default_upright(depth=bool(depth))
    if upload is None and complete != "none":
        fail("--complete applies to --cloud and --depth only")
    if server is not None:
        out = _adapt_on_server(server, api_key, new_mesh, as_json, upload=upload, k=k,
                               label=label, epsilon=epsilon, friction=friction,
                               upright=upright, units=units, seed=seed,
                               require_similar=str(require_similar).lower(),
                               labels=labels, method=method, gripper=gripper,
                               simulate_rank=simulate_rank or None)
        server_figures(server, api_key, out["id"], view, png, quiet=as_json)
        return
    if demo_mesh is not None and grasp is None:
        fail("--demo-mesh needs --grasp G.json")
    if k < 1:
        fail(f"-k must be >= 1, got {k}")
    from graspcore.units import apply_units

    source = new_mesh or cloud or (depth or [Path("depth")])[0]
    reconstructed: Any = None
    loaded: Any = None
    if upload is None:
        assert new_mesh is not None
        target = read_mesh(new_mesh)
    else:
        loaded = _reconstruct(upload)
        reconstructed = loaded.reconstruction
        target = loaded.mesh
    try:
        metric, _ = apply_units(target, units)  # ranking on the mesh in metres
    except GraspError as exc:
        fail(f"{source}: {exc}")
    ranking = "single_demo"
    found: dict[str, Any] = {}
    folder: Path | None = None
    stats = None
    if db is not None:
        candidates, found = _stored_candidates(db, metric, k)
        ranking = f"{found['retrieval']} (database)"
    elif demo_mesh is not None:
        m = read_mesh(demo_mesh)
        assert grasp is not None
        candidates = [Candidate(demo_mesh.stem, m, _grasps(grasp, m), name=demo_mesh.name)]
    else:
        assert library is not None
        from service.cli._library import default_cache_dir, library_candidates, library_settings

        # ranked as the service ranks stored demos (GRASPDB_RETRIEVAL), the retrieval
        # features cached per demo; only the k nearest meshes are read
        _library(library)  # its one-line errors
        demo_samples, retrieval = library_settings()
        folder = None if no_cache else (cache_dir or default_cache_dir())
        try:
            ranked = library_candidates(
                library, metric, k=k, demo_samples=demo_samples, cache_dir=folder,
                mode=retrieval, read_mesh=read_mesh, read_grasps=_grasps, say=say)
        except GraspError as exc:
            fail(str(exc))
        candidates, found, stats = ranked.candidates, ranked.found, ranked.stats
        ranking = found["retrieval"]
        say(f"{stats.demos} demos ({stats.descriptors_cached} retrieval and "
            f"{stats.features_cached} correspondence features from {folder or 'no cache'})")
    if require_similar and found.get("novelty") and found["novelty"]["novel"]:
        _no_similar(new_mesh, found, ranking, as_json, t0)
        return
    try:
        wanted = None if labels is None else tuple(x.strip() for x in labels.split(","))
        params = AdaptParams(k=k, epsilon=epsilon, friction=friction, upright=upright,
                             units=units, label=label, keep_shape=keep_shape,
                             fallback=fallback, seed=seed, labels=wanted, method=method,
                             gripper=gripper, simulate_rank=simulate_rank,
                             simulate_geometry=simulate_geometry)
        observed = None if loaded is None else loaded.observed()
        say("adapting")
        cpu0 = time.process_time()
        result = run_adapt(target, candidates, params, observed=observed,
                           progress=lambda stage, f: say(f"  {stage} {f:.0%}"),
                           simulation_model=(_cached_model(simulate_geometry)
                                             if simulate_rank else None))
        pipeline_cpu = time.process_time() - cpu0
    except GraspError as exc:
        fail(str(exc))
    payload = {"success": result.success, "demo": result.demo_id, **result.to_json()}
    payload["ranking"] = ranking
    payload["outcome"] = "success" if result.success else "failed"
    payload.update(found)
    if reconstructed is not None:
        payload["reconstruction"] = reconstructed.to_json()
        from service.jobs.uploads import annotate_result

        annotate_result(payload, loaded)
    if stats is not None:
        payload["library_cache"] = {"dir": str(folder) if folder else None,
                                    **dataclasses.asdict(stats)}
    chosen = next((c.mesh for c in candidates if c.demo_id == result.demo_id), None)
    payload["figures"] = [str(p) for p in adaptation_figures(
        result.to_json(), target, chosen, view, png, friction=friction)]
    payload["seconds"]["cli_total"] = time.perf_counter() - t0
    # CPU seconds of this process (a loaded machine inflates the wall times, not these)
    payload["seconds"]["pipeline_cpu"] = pipeline_cpu
    if as_json:
        emit_json(payload)
        return
    typer.echo(f"new mesh   {source}  ({target.n_vertices} vertices"
               + (f", reconstructed by {reconstructed.method}, "
                  f"{reconstructed.observed_share:.0%} observed" if reconstructed else "")
               + ")")
    typer.echo(f"ranking    {ranking}; {len(candidates)} demo(s), k = {k}")
    if found.get("novelty"):
        n = found["novelty"]
        typer.echo(f"novelty    {n['score']:.3f} (threshold {n['threshold']:.3f}): "
                   + ("NOVEL, no stored demo is similar" if n["novel"] else "familiar"))
    for a in result.attempts:
        typer.echo(
            f"  {a.outcome:7s} demo {a.demo_id} [{a.grasp_label or '-'}] dist {a.distance:.4g} "
            f"BP {a.bp_iterations} it{' (conv)' if a.converged else ''} conf "
            f"{a.mean_confidence:.2f}  eps {a.initial_epsilon:.4f} -> {a.final_epsilon:.4f} "
            f"({a.rounds} rounds, {a.evaluations} evals)  {a.reason}"
        )
    for w in payload.get("warnings", []):
        typer.echo(f"warning    {w}")
    verdict = "success" if result.success else "FAILED (best attempt shown)"
    typer.echo(f"result     {verdict}: demo {result.demo_id}")
    if result.grasp is not None:
        g = result.grasp
        typer.echo(f"epsilon_l1 {g.final_epsilon:.6f}  (initial {g.initial_epsilon:.6f})")
        marks = (payload.get("grasp") or {}).get("contacts") or []
        for i, (v, p, n) in enumerate(zip(g.vertices, g.positions, g.normals, strict=True)):
            typer.echo(f"  vertex {int(v):7d}  p = [{p[0]: .4f} {p[1]: .4f} {p[2]: .4f}]  "
                       f"n = [{n[0]: .3f} {n[1]: .3f} {n[2]: .3f}]"
                       + _seen(marks[i] if i < len(marks) else {}))
    _echo_completion(payload.get("completion"))
    _echo_gripper(payload.get("gripper"))
    _echo_ranking(payload.get("simulation_ranking"))
    for path in payload["figures"]:
        typer.echo(f"wrote      {path}")
    typer.echo(f"seconds    {payload['seconds']['cli_total']:.3f} total")


def _seen(contact: dict[str, Any]) -> str:
    """A contact's observed flag and distance to the nearest observed point (point-cloud
    input; empty for a mesh)."""
    if contact.get("observed") is None:  # a mesh (the service answers null)
        return ""
    return (f"  {'observed' if contact['observed'] else 'INFERRED'} "
            f"({contact['distance_to_observed']:.4f} to nearest observed point)")


def _echo_completion(comp: dict[str, Any] | None) -> None:
    """Point-cloud input: the completion and how many contacts are on inferred surface."""
    if not comp:
        return
    axis = ("" if comp["axis"] is None else " axis [" + " ".join(
        f"{x: .3f}" for x in comp["axis"]) + f"], {comp['revolved_share']:.0%} revolved,")
    typer.echo(f"completion {comp['method']}:{axis} {comp['contacts_inferred']} of "
               f"{comp['contacts']} contacts on inferred surface (> "
               f"{1000 * comp['observed_tolerance']:g} mm from every observed point)")


def _cached_model(method: str) -> Any:
    """The simulated object of a mesh, its decomposition cached on disk (as ``graspdb
    simulate``)."""
    from graspcore.simulation import DecompositionCache, object_model
    from service.cli.simulate import default_cache_dir

    cache = DecompositionCache(default_cache_dir())
    return lambda mesh: object_model(mesh, cache=cache, method=method)


def _echo_ranking(rk: dict[str, Any] | None) -> None:
    """``--simulate-rank``: the picked grasp's simulated success."""
    if not rk:
        return
    row = rk.get("chosen_grasp")
    if row is None:
        typer.echo(f"simulated  no accepted grasp to rank ({rk['trials']} trials each)")
        return
    lo, hi = row["interval"]
    typer.echo(f"simulated  picked demo {row['demo_id']} [{row['label'] or '-'}]: "
               f"{row['successes']}/{row['n_trials']} = {row['rate']:.0%} "
               f"[{lo:.0%}, {hi:.0%}] {rk['sim_version']}, {len(rk['grasps'])} grasp(s) "
               f"simulated, {rk['geometry']}"
               + ("" if rk["reached_threshold"] else ", below the threshold"))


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


def _stored_candidates(db: str, target: Any, k: int) -> tuple[list[Any], dict[str, Any]]:
    """The k demos of a database most like ``target``, with their cached features (the
    catalog's ranking, GRASPDB_RETRIEVAL, and loader, as the service uses them), and the
    ranking's ``retrieval``, ``candidates`` and ``novelty``."""
    import numpy as np

    from graspcore.rerank import compute_features
    from service.catalog import demos as catalog
    from service.catalog.features import descriptor_bytes
    from service.catalog.index import MemoryIndex
    from service.catalog.records import Ranked
    from service.catalog.retrieval import RetrievalTable, retrieve
    from service.jobs.compute import pipeline_candidates
    from service.settings import Settings

    settings = Settings()
    database = open_db(db)
    try:
        index = MemoryIndex.load(database)
        if len(index) == 0:
            fail(f"{database.url} holds no demos with a current descriptor")
        vector = descriptor_bytes(target)
        found = retrieve(database, index, RetrievalTable.load(database), descriptor=vector,
                         features=compute_features(target,
                                                   descriptor=np.frombuffer(vector, "<f4")),
                         k=k, mode=settings.retrieval, alpha=settings.novelty_alpha)
        stored = catalog.load_candidates(
            database, [Ranked(c.demo_id, c.distance) for c in found.candidates],
            demo_samples=settings.demo_samples)
    finally:
        database.dispose()
    return pipeline_candidates(stored), found.to_json()


def _no_similar(new_mesh: Path | None, found: dict[str, Any], ranking: str, as_json: bool,
                t0: float) -> None:
    """``--require-similar`` and the upload is novel: report it, adapt nothing."""
    payload = {"success": False, "outcome": "no_similar_demo", "demo": None, "demo_id": None,
               "epsilon_l1": None, "grasp": None, "grasps": [], "attempts": [],
               "ranking": ranking, **found,
               "seconds": {"cli_total": time.perf_counter() - t0}}
    if as_json:
        emit_json(payload)
        return
    n = found["novelty"]
    typer.echo(f"new mesh   {new_mesh if new_mesh is not None else '(point cloud)'}")
    typer.echo(f"novelty    {n['score']:.3f} (threshold {n['threshold']:.3f}): NOVEL")
    typer.echo("result     no_similar_demo: no stored demo is similar; nothing adapted")


def _json_option(text: str, name: str) -> Any:
    """A JSON option given inline or as the path of a file holding it."""
    try:
        if not text.lstrip().startswith(("{", "[")):  # not inline JSON: a file
            text = Path(text).read_text()
        return json.loads(text)
    except (OSError, ValueError) as exc:
        fail(f"--{name}: not JSON nor a readable JSON file: {exc}")


def _cloud_upload(cloud: Path | None, depth: list[Path], intrinsics: str | None,
                  camera_pose: str | None, reconstruction: str, complete: str = "none"
                  ) -> Any:
    """The point-cloud input, as the service stores it (``uploads.CloudUpload``)."""
    from service.jobs.uploads import CloudUpload, check_depth_cameras

    def read(p: Path) -> tuple[bytes, str]:
        try:
            return p.read_bytes(), p.suffix.lower().lstrip(".")
        except OSError as exc:
            fail(f"cannot read {p}: {exc.strerror or exc}")

    if reconstruction not in ("poisson", "ball_pivoting"):
        fail(f"--reconstruction must be poisson or ball_pivoting, got {reconstruction!r}")
    if complete not in ("none", "revolution"):
        fail(f"--complete must be none or revolution, got {complete!r}")
    if cloud is not None:
        return CloudUpload("cloud", (read(cloud),), reconstruction=reconstruction,
                           complete=complete)
    if intrinsics is None or camera_pose is None:
        fail("--depth needs --intrinsics and --camera-pose")
    import numpy as np

    intr = _json_option(intrinsics, "intrinsics")
    poses = _json_option(camera_pose, "camera-pose")
    try:
        values = tuple(float(intr[k]) for k in ("fx", "fy", "cx", "cy"))
        arr = np.asarray(poses, dtype=np.float64)
        arr = arr[None] if arr.shape == (4, 4) else arr
        if arr.shape != (len(depth), 4, 4):
            fail(f"--camera-pose must hold one 4x4 matrix per depth image ({len(depth)}), "
                 f"got shape {arr.shape}")
        check_depth_cameras(values, list(arr))
    except GraspError as exc:
        fail(str(exc))
    except (KeyError, TypeError, ValueError) as exc:
        fail(f"--intrinsics/--camera-pose: {exc}")
    return CloudUpload("depth", tuple(read(p) for p in depth),
                       intrinsics=(values[0], values[1], values[2], values[3]),
                       poses=tuple(tuple(tuple(float(x) for x in row) for row in p)
                                   for p in arr),
                       reconstruction=reconstruction, complete=complete)


def _reconstruct(upload: Any) -> Any:
    """The point-cloud upload read, completed (``--complete``) and reconstructed, as the
    service does it (``uploads.LoadedUpload``; exit 2 on a PointCloudError)."""
    from service.jobs.uploads import reconstruct_upload

    try:
        return reconstruct_upload(upload)
    except GraspError as exc:
        fail(str(exc))


def _adapt_on_server(server: str, api_key: str | None, new_mesh: Path | None, as_json: bool,
                     *, upload: Any = None, **options: Any) -> dict[str, Any]:
    """``adapt --server URL``: POST /adapt to a running service and show the stored result."""
    form = {k: str(v) for k, v in options.items() if v is not None}
    files: Any
    if upload is None:
        assert new_mesh is not None
        try:
            data = new_mesh.read_bytes()
        except OSError as exc:
            fail(f"cannot read {new_mesh}: {exc.strerror or exc}")
        files = {"mesh": (new_mesh.name, data)}
    elif upload.kind == "cloud":
        files = {"cloud": (f"cloud.{upload.files[0][1]}", upload.files[0][0])}
    else:
        files = [("depth", (f"view{i}.{fmt}", data)) for i, (data, fmt) in
                 enumerate(upload.files)]
        form["intrinsics"] = json.dumps(dict(zip(("fx", "fy", "cx", "cy"), upload.intrinsics,
                                                 strict=True)))
        form["camera_pose"] = json.dumps([list(map(list, p)) for p in upload.poses])
    if upload is not None:
        form["reconstruction"] = upload.reconstruction
        form["complete"] = upload.complete
    out = call(server, "POST", "/adapt", api_key=api_key, timeout=900.0, files=files,
               data=form)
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
            typer.echo(f"  vertex {c['vertex']:7d}  p = [{p[0]: .4f} {p[1]: .4f} {p[2]: .4f}]"
                       + _seen(c))
    _echo_completion(result.get("completion"))
    for w in result.get("warnings", []):
        typer.echo(f"warning    {w}")
    _echo_gripper(result.get("gripper"))
    _echo_ranking(result.get("simulation_ranking"))
    return dict(out)
