"""``graspdb simulate``: the CLI contract (JSON output, contact grasps solved first, the on-disk
decomposition cache, exit 2 with one line on bad input)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from service.cli import app

pytest.importorskip("mujoco")
R = 0.03


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def mesh_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "cylinder.stl"
    trimesh.creation.cylinder(radius=R, height=0.10, sections=48).export(path)
    return path


def side_pose() -> list[list[float]]:
    """Closing along y, approaching along +x, through the cylinder's axis."""
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 2] = [0, 1, 0], [1, 0, 0]
    pose[:3, 1] = np.cross(pose[:3, 2], pose[:3, 0])
    return pose.tolist()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return tmp_path / "xdg" / "graspdb" / "decompositions"


def write(tmp_path, name, obj):
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return p


def test_gripper_grasp_json_runs_and_the_decomposition_is_cached(tmp_path, mesh_file, cache):
    g = write(tmp_path, "g.json", {"model": "franka_hand", "pose": side_pose(), "width": 2 * R})
    args = ("simulate", mesh_file, "--grasp", g, "--gripper", "franka_hand", "--trials", 3,
            "--seed", 1, "--method", "convex_hull", "--json")
    first = run(*args)
    assert first.exit_code == 0, first.output
    out = json.loads(first.stdout)
    assert out["sim_version"] == "sim-1" and out["n_trials"] == 3 and len(out["trials"]) == 3
    assert out["successes"] == 3 and out["rate"] == 1.0, out["failures"]
    lo, hi = out["wilson_interval"]
    assert 0.0 < lo < 1.0 and hi == 1.0
    assert out["robust_quality"]["p_force_closure"] == 1.0
    assert out["decomposition"]["from_cache"] is False and not out["solved"]
    assert len(list(cache.glob("*.npz"))) == 1  # under $XDG_CACHE_HOME/graspdb/decompositions
    second = json.loads(run(*args).stdout)
    assert second["decomposition"]["from_cache"] is True
    assert [t["displacement"] for t in second["trials"]] == \
        [t["displacement"] for t in out["trials"]]  # same seed, same trials


def test_contact_grasp_is_solved_for_the_gripper_first(tmp_path, mesh_file, cache):
    g = write(tmp_path, "c.json", {"contacts": [
        {"position": [0.0, R, 0.0], "normal": [0.0, 1.0, 0.0]},
        {"position": [0.0, -R, 0.0], "normal": [0.0, -1.0, 0.0]}]})
    r = run("simulate", mesh_file, "--grasp", g, "--gripper", "robotiq_2f85", "--trials", 2,
            "--method", "convex_hull", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["solved"] is True and out["gripper"] == "robotiq_2f85"
    assert out["grasp"]["valid"] and abs(out["grasp"]["width"] - 2 * R) < 0.01
    text = run("simulate", mesh_file, "--grasp", g, "--gripper", "robotiq_2f85", "--trials", 1,
               "--method", "convex_hull")
    assert text.exit_code == 0 and "success" in text.stdout and "solved" in text.stdout


@pytest.mark.parametrize(("grasp", "gripper", "needle"), [
    ({"pose": side_pose(), "width": 0.06}, "no_such_gripper", "unknown gripper"),
    ({"pose": side_pose(), "width": 0.06}, "three_finger", "parallel-jaw"),
    ({"pose": [[1, 0], [0, 1]], "width": 0.06}, "franka_hand", "4x4"),
    ({"pose": side_pose(), "width": -1}, "franka_hand", "width"),
    ({"pose": side_pose(), "width": 0.06, "model": "robotiq_2f85"}, "franka_hand", "model"),
    ({"pose": side_pose(), "width": 0.5}, "franka_hand", "stroke"),
    ({"contacts": [{"position": [1.0, 1.0, 1.0]}, {"position": [1.0, 0.0, 1.0]}]},
     "franka_hand", "surface"),
    ([], "franka_hand", "grasp"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, mesh_file, cache, grasp, gripper, needle):
    g = write(tmp_path, "bad.json", grasp)
    r = run("simulate", mesh_file, "--grasp", g, "--gripper", gripper, "--trials", 1,
            "--method", "convex_hull")
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("graspdb: error:"), r.stderr
    assert needle in lines[0], lines[0]


def test_missing_files_and_bad_options_exit_2(tmp_path, mesh_file, cache):
    g = write(tmp_path, "g.json", {"pose": side_pose(), "width": 0.06})
    assert run("simulate", tmp_path / "none.stl", "--grasp", g, "--gripper",
               "franka_hand").exit_code == 2
    assert run("simulate", mesh_file, "--grasp", tmp_path / "none.json", "--gripper",
               "franka_hand").exit_code == 2
    assert run("simulate", mesh_file, "--grasp", g, "--gripper", "franka_hand",
               "--method", "vhacd").exit_code == 2
    assert run("simulate", mesh_file, "--grasp", g, "--gripper", "franka_hand",
               "--trials", 0).exit_code == 2


def test_png_filmstrip_or_the_reason(tmp_path, mesh_file, cache):
    g = write(tmp_path, "g.json", {"pose": side_pose(), "width": 2 * R})
    png = tmp_path / "strip.png"
    r = run("simulate", mesh_file, "--grasp", g, "--gripper", "franka_hand", "--trials", 1,
            "--method", "convex_hull", "--png", png, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    if out["png"] is None:
        assert any(n.startswith("rendering unavailable") for n in out["notes"])
        assert not png.exists()
    else:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out["filmstrip"]
