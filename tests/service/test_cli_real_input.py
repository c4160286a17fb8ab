"""``graspdb adapt`` with real input: --upright auto, --units, --cloud / --depth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from graspcore.mesh_io import export_mesh
from service.cli import app
from tests.graspcore.test_pipeline import cup, rim_grasp

runner = CliRunner()


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("real_input")
    demo = cup()
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xz", [100, 30], degrees=True).as_matrix()
    turned = cup(r=0.045).transformed(t)
    (d / "demo.ply").write_bytes(export_mesh(demo, "ply"))
    (d / "turned.ply").write_bytes(export_mesh(turned, "ply"))
    (d / "g.json").write_text(json.dumps(rim_grasp(demo).to_json()))
    mm = cup(r=0.045).transformed(np.diag([1000.0, 1000.0, 1000.0, 1.0]))
    (d / "mm.ply").write_bytes(export_mesh(mm, "ply"))
    return {"dir": d, "demo": d / "demo.ply", "turned": d / "turned.ply", "grasp": d / "g.json",
            "mm": d / "mm.ply"}


def _adapt(files: dict[str, Path], new: Path, *extra: str):
    return runner.invoke(app, ["adapt", str(new), "--demo-mesh", str(files["demo"]),
                               "--grasp", str(files["grasp"]), "--json", *extra])


def test_upright_auto_on_a_turned_cup(files: dict[str, Path]) -> None:
    r = _adapt(files, files["turned"], "--upright", "auto")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["success"] is True
    assert out["alignment"]["tilt_deg"] > 45  # the cup lay on its side
    as_is = json.loads(_adapt(files, files["turned"], "--upright", "as_is").stdout)
    assert as_is["alignment"] is None


def test_upright_auto_is_the_default(files: dict[str, Path]) -> None:
    """Without --upright the turned cup is aligned (auto), and an upright one is left upright."""
    turned = json.loads(_adapt(files, files["turned"]).stdout)
    assert turned["success"] is True and turned["alignment"]["tilt_deg"] > 45
    upright = json.loads(_adapt(files, files["demo"]).stdout)
    assert upright["success"] is True and upright["alignment"]["tilt_deg"] < 5


def test_unknown_upright_is_exit_2(files: dict[str, Path]) -> None:
    r = _adapt(files, files["turned"], "--upright", "sideways")
    assert r.exit_code == 2 and "upright" in r.output


def test_units_auto_reads_millimetres_and_answers_in_them(files: dict[str, Path]) -> None:
    r = _adapt(files, files["mm"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["success"] and out["units"]["unit"] == "mm" and out["warnings"]
    assert max(abs(c["position"][0]) for c in out["grasp"]["contacts"]) > 30  # mm, not m
    plain = runner.invoke(app, ["adapt", str(files["mm"]), "--demo-mesh", str(files["demo"]),
                                "--grasp", str(files["grasp"])])
    assert "warning    coordinates read as millimetres" in plain.stdout


def test_implausible_units_are_exit_2_with_one_line(files: dict[str, Path]) -> None:
    r = _adapt(files, files["mm"], "--units", "m")
    assert r.exit_code == 2 and "implausible object size" in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_depth_images_on_the_command_line(files: dict[str, Path]) -> None:
    pc = pytest.importorskip("graspcore.pointcloud")
    try:
        pc.open3d()
    except Exception:  # noqa: BLE001
        pytest.skip("the pointcloud extra (Open3D) is not installed")
    new = cup(r=0.045)
    poses = pc.ring_poses(new.area_centroid, distance=0.5, n=8, elevation_deg=30.0)[[0, 4]]
    paths = []
    for i, p in enumerate(poses):
        path = files["dir"] / f"view{i}.png"
        path.write_bytes(pc.encode_depth_png(pc.render_depth(new, pc.BENCH_CAMERA, p,
                                                             noise=0.001, seed=i)))
        paths.append(path)
    cam = pc.BENCH_CAMERA
    intr = json.dumps({"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy})
    args = ["adapt", "--demo-mesh", str(files["demo"]), "--grasp", str(files["grasp"]),
            "--json", "--intrinsics", intr, "--camera-pose",
            json.dumps([p.tolist() for p in poses])]
    for path in paths:
        args += ["--depth", str(path)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["reconstruction"]["method"] == "poisson" and out["grasp"] is not None
    assert out.get("alignment") is None  # --depth is taken as it stands unless --upright says
    p = np.array([c["position"] for c in out["grasp"]["contacts"]])
    assert new.closest_points(p).distance.max() < 0.03
    bad = runner.invoke(app, args[:-2] + ["--camera-pose", "[[1, 0], [0, 1]]"])
    assert bad.exit_code == 2 and "camera-pose" in bad.output
    both = runner.invoke(app, ["adapt", str(files["mm"]), "--cloud", str(paths[0]),
                               "--demo-mesh", str(files["demo"]), "--grasp",
                               str(files["grasp"])])
    assert both.exit_code == 2 and "exactly one" in both.output
