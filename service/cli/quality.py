"""``graspdb quality MESH GRASP.json``: Ferrari-Canny quality of one grasp."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from graspcore.constants import GRASP
from graspcore.errors import GraspError
from service.cli._app import Command, app, emit_json, fail, read_json, read_mesh
from service.cli._remote import KeyOption, ServerOption, call


@app.command(cls=Command)
def quality(
    mesh: Annotated[Path, typer.Argument(metavar="MESH",
                                         help="Mesh file (stl, ply, obj, off, glb).")],
    grasp: Annotated[Path, typer.Argument(metavar="GRASP.json",
                                          help="Grasp JSON (one grasp; a list uses its first).")],
    friction: Annotated[float, typer.Option(metavar="MU",
                                            help="Coulomb friction coefficient mu.")] = (
        GRASP.friction
    ),
    cone_edges: Annotated[int, typer.Option(metavar="K", help="Friction-cone generators k.")] = (
        GRASP.cone_edges
    ),
    linf: Annotated[bool, typer.Option(help="Also compute the L-infinity quality.")] = True,
    server: ServerOption = None,
    api_key: KeyOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Ferrari-Canny quality (L1, L-infinity, force closure) of a grasp on a mesh."""
    from graspcore.grasp import parse_grasps
    from graspcore.quality import evaluate_grasp

    if server:
        _quality_on_server(server, api_key, mesh, grasp, friction, cone_edges, linf, as_json)
        return
    m = read_mesh(mesh)
    try:
        g = parse_grasps(read_json(grasp), where=grasp.name)[0]
        g.check_on_surface(m)
        q = evaluate_grasp(
            m, g.positions, g.normals, friction=friction, cone_edges=cone_edges, linf=linf
        )
    except GraspError as exc:
        fail(str(exc))
    payload = {
        "epsilon_l1": q.epsilon_l1,
        "epsilon_linf": q.epsilon_linf,
        "force_closure": q.force_closure,
        "good": q.good,
        "reason": q.reason,
        "center_of_mass": q.center_of_mass,
        "torque_scale": q.torque_scale,
        "friction": q.friction,
        "cone_edges": q.cone_edges,
        "contacts": [
            {"position": p, "normal": n} for p, n in zip(q.positions, q.normals, strict=True)
        ],
        "seconds": q.seconds,
    }
    if as_json:
        emit_json(payload)
        return
    typer.echo(f"mesh          {mesh}  ({m.n_vertices} vertices, {m.n_faces} faces)")
    typer.echo(f"contacts      {len(q.positions)}   mu = {q.friction:g}, k = {q.cone_edges}")
    typer.echo(f"epsilon_l1    {q.epsilon_l1:.6f}")
    if q.epsilon_linf is not None:
        typer.echo(f"epsilon_linf  {q.epsilon_linf:.6f}")
    verdict = "yes" if q.force_closure else f"no ({q.reason})"
    typer.echo(f"force closure {verdict}; good (eps_l1 > {GRASP.good_epsilon}): "
               f"{'yes' if q.good else 'no'}")


def _quality_on_server(server: str, api_key: str | None, mesh: Path, grasp: Path,
                       friction: float, cone_edges: int, linf: bool, as_json: bool) -> None:
    """``quality --server URL``: the same computation by a running service (POST /quality)."""
    import json

    raw = read_json(grasp)
    first = raw[0] if isinstance(raw, list) and raw else raw
    try:
        data = mesh.read_bytes()
    except OSError as exc:
        fail(f"cannot read {mesh}: {exc.strerror or exc}")
    payload = call(server, "POST", "/quality", api_key=api_key,
                   files={"mesh": (mesh.name, data)},
                   data={"grasp": json.dumps(first), "friction": str(friction),
                         "cone_edges": str(cone_edges), "linf": str(linf).lower()})
    if as_json:
        emit_json(payload)
        return
    typer.echo(f"server        {server}")
    typer.echo(f"epsilon_l1    {payload['epsilon_l1']:.6f}")
    if payload["epsilon_linf"] is not None:
        typer.echo(f"epsilon_linf  {payload['epsilon_linf']:.6f}")
    verdict = "yes" if payload["force_closure"] else f"no ({payload['reason']})"
    typer.echo(f"force closure {verdict}; good: {'yes' if payload['good'] else 'no'}")
