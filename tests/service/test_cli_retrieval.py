"""``graspdb descriptor`` and ``graspdb retrieve`` through the typer app."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from graspcore.mesh_io import export_mesh
from service.cli import app

runner = CliRunner()


def _write(path: Path, tm: trimesh.Trimesh) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(export_mesh(tm, path.suffix.lstrip(".")))
    return path


@pytest.fixture()
def library(tmp_path: Path) -> Path:
    lib = tmp_path / "lib"
    _write(lib / "box" / "a.ply", trimesh.creation.box(extents=[1, 0.6, 0.3]))
    _write(lib / "box" / "b.stl", trimesh.creation.box(extents=[1, 0.65, 0.28]))
    _write(lib / "torus" / "a.ply", trimesh.creation.torus(1.0, 0.25))
    _write(lib / "cone" / "a.obj", trimesh.creation.cone(radius=0.5, height=1.4))
    (lib / "box" / "a.grasp.json").write_text("{}")  # not a mesh: ignored
    return lib


def test_descriptor_json(tmp_path: Path) -> None:
    mesh = _write(tmp_path / "s.ply", trimesh.creation.icosphere(subdivisions=3))
    res = runner.invoke(app, ["descriptor", str(mesh), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    values = np.array(out["values"])
    assert values.shape == (32, 16) and out["shape"] == [32, 16]
    assert np.linalg.norm(values) == pytest.approx(1.0, abs=1e-5)
    assert (values[:, 0] ** 2).sum() >= 0.999 and out["seconds"] > 0
    ref = runner.invoke(app, ["descriptor", str(mesh), "--distance", "voxel", "--json"])
    assert ref.exit_code == 0 and "voxel" in json.loads(ref.stdout)["version"]


def test_retrieve_ranks_the_same_category_first(tmp_path: Path, library: Path) -> None:
    tm = trimesh.creation.box(extents=[1, 0.62, 0.3])
    tm.apply_transform(trimesh.transformations.rotation_matrix(0.7, [1, 2, 3]))
    tm.apply_scale(0.2)
    query = _write(tmp_path / "q.off", tm)
    res = runner.invoke(app, ["retrieve", str(query), "--library", str(library), "-k", "3",
                              "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    ranked = out["candidates"]
    assert out["retrieval"] == "combined" and len(ranked) == 3
    assert [r["category"] for r in ranked[:2]] == ["box", "box"]
    s = [r["score"] for r in ranked]
    assert s == sorted(s) and ranked[0]["distance"] < 0.1
    assert all(r["stage2_score"] is not None and "silhouette" in r["terms"] for r in ranked)
    assert {Path(r["path"]).name for r in ranked[:2]} == {"a.ply", "b.stl"}
    assert set(out["novelty"]) >= {"score", "threshold", "novel"}
    text = runner.invoke(app, ["retrieve", str(query), "--library", str(library)])
    assert text.exit_code == 0 and "box" in text.stdout and "novelty" in text.stdout


def test_retrieve_sh_mode_keeps_the_descriptor_order(tmp_path: Path, library: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GRASPDB_RETRIEVAL", "shd")  # the name for it works too
    query = _write(tmp_path / "q.ply", trimesh.creation.box(extents=[0.2, 0.124, 0.06]))
    res = runner.invoke(app, ["retrieve", str(query), "--library", str(library), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    d = [r["distance"] for r in out["candidates"]]
    assert out["retrieval"] == "sh" and d == sorted(d) and len(d) == 4
    assert all(r["score"] == r["distance"] and r["stage2_score"] is None
               for r in out["candidates"])


def test_bad_input_exits_2_with_one_line(tmp_path: Path, library: Path) -> None:
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a mesh")
    cases = [
        ["descriptor", str(tmp_path / "missing.ply")],
        ["descriptor", str(bad), "--json"],
        ["descriptor", str(library / "box" / "a.ply"), "--distance", "exact"],
        ["retrieve", str(bad), "--library", str(library)],
        ["retrieve", str(library / "box" / "a.ply"), "--library", str(tmp_path / "nolib")],
        ["retrieve", str(library / "box" / "a.ply"), "--library", str(library), "-k", "0"],
    ]
    for args in cases:
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert len(res.stderr.strip().splitlines()) == 1 and "error" in res.stderr
