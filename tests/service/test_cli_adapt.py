"""Tests of ``graspdb adapt`` (single demo and library folder)."""

from __future__ import annotations

import dataclasses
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


@pytest.fixture(autouse=True)
def cache_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The --library cache of each test in its own folder, never the user's."""
    monkeypatch.setenv("GRASPDB_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("mode", ["combined", "sh"])
def test_library_cache_is_reused_and_keyed_by_content(files: dict[str, Path], cache_dir: Path,
                                                      tmp_path: Path, mode: str,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    # the cache serves both rankings (the retrieval features of every demo are cached)
    monkeypatch.setenv("GRASPDB_RETRIEVAL", mode)

    lib = tmp_path / "lib"
    shutil.copytree(files["lib"], lib)
    (lib / "cup" / "b.ply").write_bytes(export_mesh(cup(r=0.06), "ply"))
    (lib / "cup" / "b.grasp.json").write_text(json.dumps([rim_grasp(cup(r=0.06)).to_json()]))

    def run(*extra: str) -> dict:
        r = runner.invoke(app, ["adapt", str(files["new"]), "--library", str(lib), "-k", "1",
                                "--json", *extra])
        assert r.exit_code == 0, r.output
        return json.loads(r.stdout)

    import graspcore.mesh_io

    parsed: list[int] = []
    load_mesh = graspcore.mesh_io.load_mesh

    def counting_load_mesh(*args: object, **kwargs: object) -> object:
        parsed.append(1)
        return load_mesh(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(graspcore.mesh_io, "load_mesh", counting_load_mesh)
    fresh = run("--no-cache")
    assert fresh["library_cache"] == {"dir": None, "demos": 2, "descriptors_cached": 0,
                                      "features_cached": 0}
    assert not cache_dir.exists()
    parsed.clear()
    cold = run()
    assert len(parsed) == 3  # the new mesh and both demos
    parsed.clear()
    warm = run()
    assert len(parsed) == 1  # only the new mesh: the chosen demo's cleaned mesh is cached
    assert cold["library_cache"]["dir"] == str(cache_dir)
    assert (cold["library_cache"]["descriptors_cached"], cold["library_cache"]["features_cached"]
            ) == (0, 0)
    assert (warm["library_cache"]["descriptors_cached"], warm["library_cache"]["features_cached"]
            ) == (2, 1)
    assert len(list((cache_dir / "library").glob("*.features.npz"))) == 1
    assert warm["ranking"] == mode and len(warm["candidates"]) == 2
    assert warm["novelty"]["novel"] is False

    def answer(out: dict) -> dict:
        """The result without its timings."""
        drop = ("seconds", "library_cache", "figures")
        grasp = {k: v for k, v in out["grasp"].items() if k != "seconds"}
        alignment = out.get("alignment")  # upright=auto (the default) times its alignment
        if alignment is not None:
            alignment = {k: v for k, v in alignment.items() if k != "seconds"}
        return {**{k: v for k, v in out.items() if k not in drop}, "grasp": grasp,
                "alignment": alignment,
                "grasps": len(out["grasps"]),
                "attempts": [{k: v for k, v in a.items() if "seconds" not in k}
                             for a in out["attempts"]]}

    for out in (cold, warm):  # the cache changes the time, not the answer
        assert answer(out) == answer(fresh)
    # a changed grasp file is a new key: its entry is recomputed, the other one still cached
    g = lib / "cup" / "b.grasp.json"
    g.write_text(g.read_text() + "\n")
    assert run()["library_cache"]["descriptors_cached"] == 1
    # a damaged entry is recomputed, not an error
    for f in (cache_dir / "library").glob("*.npz"):
        f.write_bytes(b"not npz")
    assert run()["library_cache"]["descriptors_cached"] == 0


def test_cached_mesh_is_the_mesh_read_from_the_file(tmp_path: Path) -> None:
    from graspcore.mesh_io import load_mesh
    from graspcore.rerank import compute_features
    from service.cli._library import _cached_mesh, _entry_bytes, _read_entry

    m = load_mesh(export_mesh(cup(), "ply"), "ply")
    path = tmp_path / "e.npz"
    path.write_bytes(_entry_bytes(compute_features(m), [rim_grasp(m)], m))
    assert _read_entry(path) is not None
    back = _cached_mesh(path)
    assert back is not None
    for name in ("vertices", "faces", "vertex_normals", "face_areas"):
        np.testing.assert_array_equal(getattr(back, name), getattr(m, name))
    assert back.watertight == m.watertight and back.rho == m.rho
    path.write_bytes(b"damaged")
    assert _cached_mesh(path) is None and _read_entry(path) is None


def test_library_cache_keeps_a_gripper_grasps_approach() -> None:
    from service.cli._library import _grasp_from_json, _grasp_json

    demo = cup()
    g = rim_grasp(demo)
    with_approach = dataclasses.replace(g, approach=np.array([0.0, 0.0, -1.0]))
    for grasp in (g, with_approach):
        back = _grasp_from_json(json.loads(json.dumps(_grasp_json(grasp))))
        np.testing.assert_array_equal(back.positions, grasp.positions)
        np.testing.assert_array_equal(back.normals, grasp.normals)
        assert back.label == grasp.label
        assert (back.approach is None) == (grasp.approach is None)
    np.testing.assert_array_equal(
        _grasp_from_json(_grasp_json(with_approach)).approach, [0.0, 0.0, -1.0])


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
    assert out["ranking"] == "combined" and out["outcome"] == "success"
    assert out["candidates"][0]["demo_id"] == "cup/a" and out["novelty"]["novel"] is False
    assert out["attempts"][0]["distance"] == pytest.approx(out["candidates"][0]["distance"])


def test_adapt_library_require_similar_refuses_a_distractor(files: dict[str, Path]) -> None:
    import trimesh

    rod = files["dir"] / "rod.ply"
    rod.write_bytes(export_mesh(trimesh.creation.box(extents=(0.4, 0.02, 0.02)), "ply"))
    r = runner.invoke(app, ["adapt", str(rod), "--library", str(files["lib"]),
                            "--require-similar", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["success"] is False and out["outcome"] == "no_similar_demo"
    assert out["novelty"]["novel"] is True and out["attempts"] == []
    text = runner.invoke(app, ["adapt", str(rod), "--library", str(files["lib"]),
                               "--require-similar"])
    assert text.exit_code == 0 and "no_similar_demo" in text.stdout
    # the familiar new cup is adapted with the flag
    ok = runner.invoke(app, ["adapt", str(files["new"]), "--library", str(files["lib"]),
                             "--require-similar", "--json"])
    assert ok.exit_code == 0 and json.loads(ok.stdout)["success"] is True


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


def test_adapt_method_thesis_and_labels(files: dict[str, Path]) -> None:
    base = ["adapt", str(files["new"]), "--demo-mesh", str(files["demo"]),
            "--grasp", str(files["grasp"])]
    r = runner.invoke(app, [*base, "--method", "thesis", "--labels", "rim", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["method"] == "thesis" and out["grasp"]["regions"] == []
    bad = runner.invoke(app, [*base, "--method", "kim"])
    assert bad.exit_code == 2 and "method" in bad.output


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


def test_adapt_with_simulate_rank(files: dict[str, Path], tmp_path: Path,
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("mujoco")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))  # never the user's cache
    base = ["adapt", str(files["new"]), "--demo-mesh", str(files["demo"]), "--grasp",
            str(files["grasp"]), "--gripper", "parallel_jaw", "--simulate-rank", "2",
            "--simulate-geometry", "convex_hull"]
    r = runner.invoke(app, [*base, "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    rk = out["simulation_ranking"]
    assert rk["trials"] == 2 and rk["geometry"] == "convex_hull" and rk["sim_version"]
    assert rk["chosen_grasp"] == rk["grasps"][rk["chosen"]]
    assert rk["chosen_grasp"]["rate"] == max(g["rate"] for g in rk["grasps"])
    again = runner.invoke(app, [*base, "--json"])  # the same seed, the same answer
    assert json.loads(again.stdout)["simulation_ranking"] == rk
    r = runner.invoke(app, base)
    assert r.exit_code == 0 and "simulated  picked demo" in r.output, r.output
    r = runner.invoke(app, [*base[:6], "--simulate-rank", "2"])  # no gripper
    assert r.exit_code == 2 and "simulate_rank" in r.output and "Traceback" not in r.output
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


@pytest.mark.parametrize("env", [
    {}, {"GRASPDB_DEMO_SAMPLES": "60"}, {"GRASPDB_DEMO_SAMPLES": "10"},
    {"GRASPDB_DEMO_SAMPLES": "75", "GRASPDB_RETRIEVAL": "sh"}, {"GRASPDB_RETRIEVAL": "shd"},
    {"GRASPDB_RETRIEVAL": "combined"}, {"GRASPDB_DEMO_SAMPLES": " 70 "},
    {"GRASPDB_DEMO_SAMPLES": "070"}, {"GRASPDB_DEMO_SAMPLES": "+70"},
    {"graspdb_retrieval": "sh"}, {"Graspdb_Demo_Samples": "80"},
    {"GRASPDB_DEMO_SAMPLES": "9"}, {"GRASPDB_DEMO_SAMPLES": ""},
    {"GRASPDB_DEMO_SAMPLES": "x"}, {"GRASPDB_RETRIEVAL": "SH"}, {"GRASPDB_RETRIEVAL": "d2"},
])
def test_library_settings_are_the_services(env: dict[str, str],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The library commands' light reading of GRASPDB_DEMO_SAMPLES / GRASPDB_RETRIEVAL gives
    what Settings() gives, values and errors alike."""
    import os

    from service.cli._library import library_settings
    from service.settings import Settings

    for k in list(os.environ):
        if k.upper().startswith("GRASPDB_"):
            monkeypatch.delenv(k)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    try:
        s = Settings()
        want: object = (s.demo_samples, s.retrieval)
    except Exception as exc:  # noqa: BLE001 - the same error type is what is compared
        want = type(exc)
    try:
        got: object = library_settings()
    except Exception as exc:  # noqa: BLE001
        got = type(exc)
    assert got == want


def test_library_settings_defaults_are_the_services() -> None:
    from service.cli._library import DEFAULT_DEMO_SAMPLES, DEFAULT_RETRIEVAL
    from service.settings import Settings

    assert Settings.model_fields["demo_samples"].default == DEFAULT_DEMO_SAMPLES
    assert Settings.model_fields["retrieval"].default == DEFAULT_RETRIEVAL


def test_library_novelty_is_novelty_publics_json_form() -> None:
    from graspcore.rerank import compute_features
    from service.catalog.retrieval import rank_library
    from service.schemas import NoveltyPublic

    feats = [compute_features(cup(r=r)) for r in (0.04, 0.05, 0.06)]
    for library in (feats, feats[:1]):  # the local rule, and the global one of a single demo
        _, novelty = rank_library(compute_features(cup(r=0.045)), library, None)
        assert novelty is not None and novelty["rule"] == ("local" if len(library) > 1
                                                           else "global")
        assert NoveltyPublic(**novelty).model_dump(mode="json") == novelty
        assert json.loads(json.dumps(novelty)) == novelty


def test_a_warm_library_adapt_imports_no_service_stack(files: dict[str, Path],
                                                       tmp_path: Path) -> None:
    """A warm ``adapt --library`` imports neither pydantic (settings, response models) nor
    SQLAlchemy nor FastAPI."""
    import os
    import subprocess
    import sys

    from tests.service.conftest import REPO

    code = ("import sys; from service.cli._app import main\n"
            f"sys.argv = ['graspdb', 'adapt', {str(files['new'])!r}, '--library', "
            f"{str(files['lib'])!r}, '-k', '1', '--json']\n"
            "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print('HEAVY', sorted(m for m in ('pydantic', 'pydantic_settings', 'sqlalchemy', "
            "'fastapi', 'starlette') if m in sys.modules), file=sys.stderr)")
    env = {"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin",
           "GRASPDB_CACHE_DIR": str(tmp_path / "cache"), "HOME": str(tmp_path)}
    env.update({k: v for k, v in os.environ.items() if k.startswith(("OMP_", "OPENBLAS_"))})
    for _ in range(2):  # cold, then warm
        r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                           text=True, timeout=300, env=env)
        assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["library_cache"]["descriptors_cached"] == 1
    assert "HEAVY []" in r.stderr, r.stderr
