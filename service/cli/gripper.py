"""``graspdb gripper MESH GRASP.json --gripper NAME | --mjcf FILE``: a gripper configuration.

The same computation as ``POST /grasps/solve``: one contact grasp on a mesh turned into a
collision-free gripper pose (width or joints, pre-grasp), with a built-in model or the user's
own parallel-jaw gripper described in MJCF (:mod:`graspcore.grippers.mjcf`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from graspcore.errors import GraspError
from service.cli._app import Command, app, emit_json, fail, read_json, read_mesh


def _approach(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        value = [float(v) for v in text.split(",")]
    except ValueError:
        value = []
    if len(value) != 3 or not all(abs(v) < 1e300 for v in value) or not any(value):
        fail(f"--approach must be three numbers x,y,z (not all zero), got {text!r}")
    return value


@app.command(cls=Command)
def gripper(
    mesh: Annotated[Path, typer.Argument(metavar="MESH",
                                         help="Mesh file (stl, ply, obj, off, glb).")],
    grasp: Annotated[Path, typer.Argument(metavar="GRASP.json",
                                          help="Contact grasp JSON (one grasp; a list uses "
                                          "its first).")],
    model: Annotated[str | None, typer.Option(
        "--gripper", metavar="MODEL", help="Built-in model: robotiq_2f85, franka_hand, "
        "parallel_jaw, three_finger.")] = None,
    mjcf: Annotated[Path | None, typer.Option(
        "--mjcf", metavar="FILE.xml",
        help="Your own parallel-jaw gripper as MJCF (pad sites pad_left/pad_right, one joint "
        "actuator; see README 'Grippers').")] = None,
    approach: Annotated[str | None, typer.Option(
        "--approach", metavar="X,Y,Z",
        help="Preferred approach (palm into the object) x,y,z; default: towards the centre of "
        "mass.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
) -> None:
    """Solve a gripper configuration (pose, width or joints, pre-grasp) for a contact grasp."""
    import numpy as np

    from graspcore.grippers.mjcf import MAX_MJCF_BYTES
    from service.jobs.compute import solve_gripper

    if (model is None) == (mjcf is None):
        fail("give exactly one of --gripper NAME and --mjcf FILE")
    hint = _approach(approach)
    raw = read_json(grasp)
    first = raw[0] if isinstance(raw, list) and raw else raw
    read_mesh(mesh)  # the same one-line failure as every command for an unreadable mesh
    data = None
    if mjcf is not None:
        try:
            with mjcf.open("rb") as f:  # one byte past the limit: the check says "too large"
                data = f.read(MAX_MJCF_BYTES + 1)
        except OSError as exc:
            fail(f"cannot read {mjcf}: {exc.strerror or exc}")
    try:
        out = solve_gripper(data=mesh.read_bytes(), fmt=mesh.suffix, grasp=first,
                            limits=_limits(), gripper=model, mjcf=data, approach=hint)
    except GraspError as exc:
        fail(str(exc))
    if as_json:
        emit_json(out)
        return
    g = out["gripper"]
    typer.echo(f"gripper     {g['model']} ({g['kind']})")
    if out["model"]:
        m = out["model"]
        typer.echo(f"from MJCF   stroke {m['stroke'][0] * 1e3:.1f}-{m['stroke'][1] * 1e3:.1f} mm, "
                   f"pads {m['pad_width'] * 1e3:.1f} x {m['pad_height'] * 1e3:.1f} mm, "
                   f"joint {m['joint']}")
        for note in m["notes"]:
            typer.echo(f"  note: {note}")
    if not g["valid"]:
        typer.echo(f"no valid configuration: {g['failure']} ({g['detail']})")
        return
    opening = (f"width {g['width'] * 1e3:.1f} mm" if g["width"] is not None
               else f"joints {', '.join(f'{j:.2f}' for j in g['joints'])} rad")
    typer.echo(f"valid       {opening}, eps {g['epsilon']:.4f} ({g['contact_model']}), "
               f"{out['seconds'] * 1e3:.0f} ms")
    typer.echo("pose (grasp frame -> mesh frame, x closing, z approach):")
    for row in np.asarray(g["pose"]):
        typer.echo("  " + " ".join(f"{v:9.5f}" for v in row))


def _limits():  # noqa: ANN202 - graspcore.constants.MeshLimits
    from graspcore.constants import LIMITS

    return LIMITS
