"""graspdb db / demo commands against a database and against a running service."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from service.cli import app
from service.storage import migrate
from tests.service.conftest import REPO, route_server

BALL = str(REPO / "examples" / "ball.ply")
GRASP = str(REPO / "examples" / "ball.grasp.json")


@pytest.fixture
def url(tmp_path):
    return f"sqlite:///{tmp_path / 'cli.sqlite3'}"


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_db_upgrade_and_current(url):
    r = run("db", "upgrade", "--db", url, "--json")
    head = migrate.head_revision()
    assert r.exit_code == 0 and json.loads(r.stdout)["revision"] == head
    r = run("db", "current", "--db", url, "--json")
    assert json.loads(r.stdout) == {"database_url": url, "revision": head, "head": head}


def test_demo_add_list_show_delete(url):
    r = run("demo", "add", BALL, GRASP, "--category", "ball", "--db", url, "--json")
    assert r.exit_code == 0, r.output
    demo = json.loads(r.stdout)
    assert demo["n_grasps"] == 1 and demo["category"] == "ball" and demo["name"] == "ball"
    dup = run("demo", "add", BALL, GRASP, "--db", url)
    assert dup.exit_code == 2 and f"already stored as demo {demo['id']}" in dup.output
    listed = json.loads(run("demo", "list", "--db", url, "--json").stdout)
    assert listed["count"] == 1
    shown = json.loads(run("demo", "show", demo["id"], "--db", url, "--json").stdout)
    assert shown["grasps"][0]["epsilon_l1"] == pytest.approx(0.4295, abs=2e-3)
    assert run("demo", "delete", demo["id"], "--db", url).exit_code == 0
    missing = run("demo", "show", demo["id"], "--db", url)
    assert missing.exit_code == 2 and "no demo" in missing.output


def test_demo_add_bad_input_is_one_line_exit_2(url, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"contacts": []}')
    r = run("demo", "add", BALL, bad, "--db", url)
    assert r.exit_code == 2 and "contacts" in r.output and "Traceback" not in r.output
    r = run("demo", "add", tmp_path / "none.ply", GRASP, "--db", url)
    assert r.exit_code == 2


def test_demo_commands_against_a_server(client, monkeypatch):
    """--server talks HTTP: route httpx to the in-process app."""
    route_server(client, monkeypatch)
    r = run("demo", "add", BALL, GRASP, "--server", "http://svc", "--json")
    assert r.exit_code == 0, r.output
    did = json.loads(r.stdout)["id"]
    assert json.loads(run("demo", "list", "--server", "http://svc", "--json").stdout)["count"] == 1
    dup = run("demo", "add", BALL, GRASP, "--server", "http://svc")
    assert dup.exit_code == 2 and "409" in dup.output
    assert run("demo", "delete", did, "--server", "http://svc").exit_code == 0
    gone = run("demo", "show", did, "--server", "http://svc")
    assert gone.exit_code == 2 and "404" in gone.output


def test_retrieve_against_a_database(url):
    assert run("demo", "add", BALL, GRASP, "--db", url).exit_code == 0
    r = run("retrieve", BALL, "--db", url, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    (hit,) = out["candidates"]
    assert hit["name"] == "ball" and hit["distance"] == pytest.approx(0, abs=1e-5)
    assert out["retrieval"] == "combined" and hit["score"] == pytest.approx(0, abs=1e-4)
    assert out["novelty"]["rule"] == "global"  # one demo: no neighbourhood to measure by
    assert out["novelty"]["novel"] is False
    both = run("retrieve", BALL, "--db", url, "--server", "http://x")
    assert both.exit_code == 2 and "at most one" in both.output


def test_quality_against_a_server(client, monkeypatch):
    route_server(client, monkeypatch)
    r = run("quality", BALL, GRASP, "--server", "http://svc", "--json")
    assert r.exit_code == 0, r.output
    local = json.loads(run("quality", BALL, GRASP, "--json").stdout)
    remote = json.loads(r.stdout)
    assert remote["epsilon_l1"] == pytest.approx(local["epsilon_l1"], abs=1e-9)
    assert remote["epsilon_linf"] == pytest.approx(local["epsilon_linf"], abs=1e-9)


def test_adapt_against_a_database_and_a_server(url, client, monkeypatch, tmp_path):
    import trimesh

    lib = REPO / "seed_data" / "library"
    new = str(lib / "mug" / "mug_2007_01.ply")
    r = run("demo", "add", lib / "mug" / "mug_2007_00.ply", lib / "mug" / "mug_2007_00.grasp.json",
            "--category", "mug", "--db", url)
    assert r.exit_code == 0, r.output
    out = json.loads(run("adapt", new, "--db", url, "-k", "1", "--json").stdout)
    assert out["success"] and out["ranking"] == "combined (database)"
    assert out["candidates"][0]["name"] == "mug_2007_00" and out["novelty"]["novel"] is False
    rod = tmp_path / "rod.ply"  # a long thin box: like nothing stored
    rod.write_bytes(trimesh.creation.box(extents=(0.4, 0.02, 0.02)).export(file_type="ply"))
    refused = json.loads(run("adapt", rod, "--db", url, "--require-similar", "--json").stdout)
    assert refused["outcome"] == "no_similar_demo" and refused["attempts"] == []
    assert refused["success"] is False and refused["novelty"]["novel"] is True

    route_server(client, monkeypatch)
    no_demo = run("adapt", new, "--server", "http://svc")
    assert no_demo.exit_code == 2 and "409" in no_demo.output
    r = run("demo", "add", lib / "mug" / "mug_2007_00.ply", lib / "mug" / "mug_2007_00.grasp.json",
            "--server", "http://svc")
    assert r.exit_code == 0, r.output
    remote = json.loads(run("adapt", new, "--server", "http://svc", "-k", "1", "--json").stdout)
    assert remote["status"] == "succeeded"
    both = run("adapt", new, "--db", url, "--server", "http://svc")
    assert both.exit_code == 2 and "only one" in both.output


def test_version():
    r = run("--version")
    assert r.exit_code == 0 and r.output.startswith("graspdb ") and r.output.split()[1][0].isdigit()
