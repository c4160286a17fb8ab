"""``graspdb gripper``: a gripper configuration for a contact grasp, built-in or MJCF."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from service.cli import app

TWO_SLIDES = Path(__file__).parents[2] / "examples" / "two_slides_gripper.xml"


def _run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    tm = trimesh.creation.box(extents=[0.05, 0.05, 0.1])
    tm.apply_translation([0, 0, 0.05])
    mesh = tmp_path / "box.ply"
    tm.export(mesh)
    grasp = tmp_path / "pinch.json"
    grasp.write_text(json.dumps({"contacts": [
        {"position": [0.025, 0, 0.08], "normal": [1, 0, 0]},
        {"position": [-0.025, 0, 0.08], "normal": [-1, 0, 0]}]}))
    return mesh, grasp


def test_built_in_and_mjcf_grippers(files):
    mesh, grasp = files
    r = _run("gripper", mesh, grasp, "--gripper", "robotiq_2f85", "--approach", "0,0,-1",
             "--json")
    assert r.exit_code == 0, r.output
    g = json.loads(r.output)["gripper"]
    assert g["valid"] and g["width"] == pytest.approx(0.05, abs=1e-3)
    np.testing.assert_allclose(np.array(g["pose"])[:3, 2], [0, 0, -1], atol=1e-6)
    r = _run("gripper", mesh, grasp, "--mjcf", TWO_SLIDES)
    assert r.exit_code == 0, r.output
    assert "mjcf:two_slides" in r.output and "stroke 0.0-80.0 mm" in r.output
    assert "valid       width 50.0 mm" in r.output


def test_bad_input_is_one_line_exit_2(files, tmp_path):
    mesh, grasp = files
    bad = tmp_path / "bad.xml"
    bad.write_text(TWO_SLIDES.read_text().replace("<worldbody>",
                                                  '<worldbody><include file="/etc/passwd"/>'))
    big = tmp_path / "big.xml"
    big.write_text(TWO_SLIDES.read_text() + " " * 300_000)
    for args, needle in [
        (("--mjcf", bad), "<include> is not accepted"),
        (("--mjcf", big), "bytes; at most"),
        (("--mjcf", tmp_path / "none.xml"), "cannot read"),
        ((), "exactly one of --gripper"),
        (("--gripper", "robotiq_3f"), "unknown gripper"),
        (("--gripper", "franka_hand", "--approach", "0,0"), "--approach"),
    ]:
        r = _run("gripper", mesh, grasp, *args)
        assert r.exit_code == 2, (args, r.output)
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, r.output)
