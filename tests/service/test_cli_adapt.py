"""Tests of ``graspdb adapt`` (single demo and library folder)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from graspcore.mesh_io import export_mesh
from service.cli import app
from tests.graspcore.test_pipeline import cup, rim_grasp

runner = CliRunner()


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("adapt")
    demo, new = cup(), cup(r=0.045)
    (d / "demo.ply").write_bytes(export_mesh(demo, "ply"))
    (d / "new.ply").write_bytes(export_mesh(new, "ply"))
    (d / "g.json").write_text(json.dumps(rim_grasp(demo).to_json()))
    lib = d / "lib" / "cup"
    lib.mkdir(parents=True)
    (lib / "a.ply").write_bytes(export_mesh(demo, "ply"))
    (lib / "a.grasp.json").write_text(json.dumps([rim_grasp(demo).to_json()]))
    return {"dir": d, "demo": d / "demo.ply", "new": d / "new.ply", "grasp": d / "g.json",
            "lib": d / "lib"}


def test_adapt_single_demo_json(files: dict[str, Path]) -> None:
    r = runner.invoke(app, ["adapt", str(files["new"]), "--demo-mesh", str(files["demo"]),
                            "--grasp", str(files["grasp"]), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["success"] is True and out["epsilon_l1"] > 0.01 and out["demo"] == "demo"
    assert len(out["grasp"]["contacts"]) == 3
    assert all(len(c["position"]) == 3 and len(c["normal"]) == 3
               for c in out["grasp"]["contacts"])
    n = np.array([c["normal"] for c in out["grasp"]["contacts"]])
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    assert out["attempts"][0]["outcome"] == "success"


def test_adapt_library(files: dict[str, Path]) -> None:
    r = runner.invoke(app, ["adapt", str(files["new"]), "--library", str(files["lib"]),
                            "-k", "2", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["demo_id"] == "cup/a" and out["success"] is True
    assert out["ranking"].startswith(("descriptor", "folder_order"))


@pytest.mark.parametrize("args, message", [
    (["--demo-mesh", "DEMO"], "--grasp"),
    ([], "either --library"),
    (["--library", "NOPE"], "not a directory"),
    (["--demo-mesh", "DEMO", "--grasp", "DEMO"], "not valid JSON"),
])
def test_bad_input_exits_2_with_one_line(files: dict[str, Path], args, message) -> None:
    args = [str(files["demo"]) if a == "DEMO" else str(files["dir"] / a) if a == "NOPE" else a
            for a in args]
    r = runner.invoke(app, ["adapt", str(files["new"]), *args])
    assert r.exit_code == 2
    assert message in r.output and "Traceback" not in r.output


def test_adapt_with_a_gripper(files: dict[str, Path]) -> None:
    base = ["adapt", str(files["new"]), "--demo-mesh", str(files["demo"]), "--grasp",
            str(files["grasp"]), "--gripper", "parallel_jaw"]
    r = runner.invoke(app, [*base, "--json"])
    assert r.exit_code == 0, r.output
    g = json.loads(r.stdout)["gripper"]
    assert g["model"] == "parallel_jaw" and g["valid"] and 0 < g["width"] <= 0.1
    pose = np.array(g["upload"]["pose"])
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
    r = runner.invoke(app, base)
    assert r.exit_code == 0, r.output
    assert "gripper    parallel_jaw: width" in r.output and "pose       (grasp frame" in r.output
    r = runner.invoke(app, [*base[:-1], "vacuum"])
    assert r.exit_code == 2 and "gripper" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_adapt_from_a_gripper_grasp_file(tmp_path: Path) -> None:
    from tests.service.test_demo_gripper import TOP, box_ply

    (tmp_path / "demo.ply").write_bytes(box_ply(0.04, 0.04, 0.1))
    (tmp_path / "new.ply").write_bytes(box_ply(0.05, 0.045, 0.11))
    (tmp_path / "g.json").write_text(json.dumps([TOP]))
    r = runner.invoke(app, ["adapt", str(tmp_path / "new.ply"), "--demo-mesh",
                            str(tmp_path / "demo.ply"), "--grasp", str(tmp_path / "g.json"),
                            "--gripper", "robotiq_2f85", "--json"])
    assert r.exit_code == 0, r.output
    g = json.loads(r.stdout)["gripper"]
    assert g["valid"] and g["approach"][2] < -0.9  # from above, as the demo's gripper
    (tmp_path / "bad.json").write_text(json.dumps({"gripper": {"model": "robotiq_2f85",
                                                               "pose": [[1, 0, 0, 0]]}}))
    r = runner.invoke(app, ["adapt", str(tmp_path / "new.ply"), "--demo-mesh",
                            str(tmp_path / "demo.ply"), "--grasp", str(tmp_path / "bad.json")])
    assert r.exit_code == 2 and "gripper.pose" in r.output and "Traceback" not in r.output
