"""``graspdb correspond`` command line."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from graspcore.mesh_io import export_mesh
from service.cli import app
from tests.graspcore.test_features import blob, rot_z

runner = CliRunner()


def test_correspond_json(tmp_path):
    m = blob(3)
    (tmp_path / "a.ply").write_bytes(export_mesh(m, "ply"))
    (tmp_path / "b.ply").write_bytes(export_mesh(m.transformed(rot_z(1.0)), "ply"))
    res = runner.invoke(app, ["correspond", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"),
                              "--demo-samples", "20", "--new-samples", "50", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    demo = np.array(out["demo_points"])
    new = np.array(out["new_points"])
    assert demo.shape == new.shape == (20, 3)
    assert len(out["confidence"]) == 20
    assert isinstance(out["iterations"], int) and isinstance(out["converged"], bool)
    assert "total" in out["seconds"]
    truth = demo @ rot_z(1.0)[:3, :3].T
    assert np.median(np.linalg.norm(new - truth, axis=1)) < 0.1 * np.sqrt(m.area)


def test_correspond_spectral(tmp_path):
    m = blob(3)
    (tmp_path / "a.ply").write_bytes(export_mesh(m, "ply"))
    (tmp_path / "b.ply").write_bytes(export_mesh(m.transformed(rot_z(1.0)), "ply"))
    res = runner.invoke(app, ["correspond", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"),
                              "--demo-samples", "20", "--new-samples", "50", "--spectral",
                              "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert "zoomout" in out["seconds"] and "refine" in out["seconds"]
    demo, new = np.array(out["demo_points"]), np.array(out["new_points"])
    truth = demo @ rot_z(1.0)[:3, :3].T
    assert np.mean(np.linalg.norm(new - truth, axis=1) <= 0.05 * np.sqrt(m.area)) >= 0.9


def test_correspond_bad_input_exits_2(tmp_path):
    m = blob(2)
    (tmp_path / "a.ply").write_bytes(export_mesh(m, "ply"))
    res = runner.invoke(app, ["correspond", str(tmp_path / "a.ply"), str(tmp_path / "x.ply")])
    assert res.exit_code == 2 and "cannot read" in res.output
    res = runner.invoke(app, ["correspond", str(tmp_path / "a.ply"), str(tmp_path / "a.ply"),
                              "--new-samples", "100000"])
    assert res.exit_code == 2 and "exceeds" in res.output
    (tmp_path / "bad.ply").write_bytes(b"ply\nnonsense")
    res = runner.invoke(app, ["correspond", str(tmp_path / "a.ply"), str(tmp_path / "bad.ply")])
    assert res.exit_code == 2 and "Traceback" not in res.output
