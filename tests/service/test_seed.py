"""Seeding: a fresh service seeds itself once; `graspdb seed DIR` is idempotent."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from graspcore.constants import LIMITS
from service.api.app import create_app
from service.catalog.seeding import scan_library, seed_library
from service.jobs.compute import prepare_demo
from service.storage.db import Database
from tests.service.conftest import make_settings, sphere_grasp, sphere_ply


@pytest.fixture
def library(tmp_path):
    root = tmp_path / "lib"
    for category, radius in (("ball", 0.04), ("ball", 0.05), ("marble", 0.02)):
        folder = root / category
        folder.mkdir(parents=True, exist_ok=True)
        stem = f"r{int(radius * 1000)}"
        (folder / f"{stem}.ply").write_bytes(sphere_ply(radius))
        (folder / f"{stem}.grasp.json").write_text(json.dumps([sphere_grasp(radius)]))
    (root / "marble" / "orphan.ply").write_bytes(sphere_ply(0.03))  # no grasps: ignored
    (root / "marble" / "notes.txt").write_text("not a mesh")
    return root


def test_scan_library_finds_mesh_grasp_pairs(library):
    items = scan_library(library)
    assert [(i.category, i.name) for i in items] == [("ball", "r40"), ("ball", "r50"),
                                                     ("marble", "r20")]


def test_fresh_service_seeds_itself_once(library, tmp_path):
    settings = make_settings(tmp_path, seed_dir=library)
    with TestClient(create_app(settings)) as c:
        demos = c.get("/demos").json()
        assert demos["count"] == 3
        assert {d["category"] for d in demos["data"]} == {"ball", "marble"}
        assert all(d["n_grasps"] == 1 and "grasps" not in d for d in demos["data"])
        for d in demos["data"]:
            assert c.get(f"/demos/{d['id']}").json()["grasps"][0]["force_closure"]
        first = demos["data"][0]["id"]
        assert c.delete(f"/demos/{first}").status_code == 204
    with TestClient(create_app(settings)) as c:  # restart: not seeded again
        assert c.get("/demos").json()["count"] == 2


def test_seed_library_is_idempotent_and_reports_failures(library, tmp_path):
    from service.storage import migrate

    (library / "ball" / "bad.ply").write_bytes(b"ply\nnot really")
    (library / "ball" / "bad.grasp.json").write_text(json.dumps(sphere_grasp()))
    db = Database(f"sqlite:///{tmp_path / 's.sqlite3'}")
    migrate.upgrade(db.engine)

    def prepare(**kwargs):
        return prepare_demo(limits=LIMITS, demo_samples=20, linf_max_contacts=2, **kwargs)

    kwargs = dict(prepare=prepare)
    first = seed_library(db, library, **kwargs)
    assert sorted(first.added) == ["ball/r40", "ball/r50", "marble/r20"]
    assert [f[0] for f in first.failed] == ["ball/bad"]
    again = seed_library(db, library, **kwargs)
    assert again.added == [] and sorted(again.skipped) == sorted(first.added)
    db.dispose()


def test_cli_seed_loads_a_folder(library, tmp_path):
    from typer.testing import CliRunner

    from service.cli import app

    url = f"sqlite:///{tmp_path / 'cli.sqlite3'}"
    r = CliRunner().invoke(app, ["seed", str(library), "--db", url, "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout[r.stdout.index("{"):])
    assert len(out["added"]) == 3
    r = CliRunner().invoke(app, ["seed", str(library), "--db", url, "--json"])
    assert len(json.loads(r.stdout[r.stdout.index("{"):])["skipped"]) == 3
    r = CliRunner().invoke(app, ["seed", str(tmp_path / "nowhere"), "--db", url])
    assert r.exit_code == 2 and "does not exist" in r.output
