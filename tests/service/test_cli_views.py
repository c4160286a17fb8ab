"""``graspdb adapt ... --view/--png`` and ``graspdb demo show ID --view/--png``."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

from typer.testing import CliRunner

from service.cli import app
from tests.service.conftest import REPO, route_server

MUG = REPO / "seed_data" / "library" / "mug"
runner = CliRunner()


def trace_names(html: str) -> list[str]:
    m = re.search(r"Plotly\.newPlot\(\s*\"graspdb-view\",\s*(\[.*?\])\s*,\s*\{", html, re.S)
    assert m, "the page must call Plotly.newPlot on its div"
    return [t.get("name") for t in json.loads(m.group(1))]


def drawn_png(path: Path) -> float:
    import matplotlib.image

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    rgb = matplotlib.image.imread(io.BytesIO(data), format="png")[..., :3]
    assert rgb.shape[:2] == (550, 990)
    return float(1 - (rgb > 0.98).all(axis=2).mean())


def test_adapt_writes_view_and_png(tmp_path: Path) -> None:
    html, png = tmp_path / "a.html", tmp_path / "a.png"
    r = runner.invoke(app, ["adapt", str(MUG / "mug_2007_01.ply"), "--demo-mesh",
                            str(MUG / "mug_2007_00.ply"), "--grasp",
                            str(MUG / "mug_2007_00.grasp.json"), "--view", str(html),
                            "--png", str(png), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["figures"] == [str(html), str(png)]
    text = html.read_text()
    assert not re.search(r"<script[^>]+src=", text)
    names = trace_names(text)
    for name in ("demo", "new", "demo samples", "assigned new-mesh points", "demo contacts",
                 "adapted contacts"):
        assert name in names
    assert names.count("adapted contacts cone") == len(out["grasp"]["contacts"])
    assert f"{out['epsilon_l1']:.4f}" in text
    assert 0.03 < drawn_png(png) < 0.9


def test_adapt_refuses_an_unwritable_output_before_computing(tmp_path: Path) -> None:
    r = runner.invoke(app, ["adapt", str(MUG / "mug_2007_01.ply"), "--demo-mesh",
                            str(MUG / "mug_2007_00.ply"), "--grasp",
                            str(MUG / "mug_2007_00.grasp.json"),
                            "--png", str(tmp_path / "none" / "a.png")])
    assert r.exit_code == 2
    assert "cannot write" in r.output and len(r.output.strip().splitlines()) == 1


def test_demo_show_view_from_a_database(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'cli.sqlite3'}"
    added = runner.invoke(app, ["demo", "add", str(MUG / "mug_2007_00.ply"),
                                str(MUG / "mug_2007_00.grasp.json"), "--category", "mug",
                                "--db", url, "--json"])
    assert added.exit_code == 0, added.output
    demo = json.loads(added.stdout)
    html, png = tmp_path / "d.html", tmp_path / "d.png"
    r = runner.invoke(app, ["demo", "show", str(demo["id"]), "--db", url, "--view", str(html),
                            "--png", str(png)])
    assert r.exit_code == 0, r.output
    assert f"wrote {html}" in r.output
    names = trace_names(html.read_text())
    labels = [g["label"] for g in demo["grasps"]]
    assert names.count("demo") == 1
    assert [n for n in names if n in labels] == labels  # each stored grasp's contacts
    assert drawn_png(png) > 0.02
    missing = runner.invoke(app, ["demo", "show", "999", "--db", url, "--view", str(html)])
    assert missing.exit_code == 2


def test_adapt_and_demo_show_against_a_server(client, monkeypatch, tmp_path: Path) -> None:
    """--server: the figures come from the service's /view and /image.png endpoints."""
    route_server(client, monkeypatch)
    added = runner.invoke(app, ["demo", "add", str(MUG / "mug_2007_00.ply"),
                                str(MUG / "mug_2007_00.grasp.json"), "--server", "http://svc",
                                "--json"])
    assert added.exit_code == 0, added.output
    html, png = tmp_path / "a.html", tmp_path / "a.png"
    r = runner.invoke(app, ["adapt", str(MUG / "mug_2007_01.ply"), "--server", "http://svc",
                            "-k", "1", "--view", str(html), "--png", str(png)])
    assert r.exit_code == 0, r.output
    assert f"wrote      {html}" in r.output
    assert "adapted contacts" in trace_names(html.read_text())
    assert 0.03 < drawn_png(png) < 0.9
    shown = tmp_path / "d.html"
    demo_id = json.loads(added.stdout)["id"]
    r = runner.invoke(app, ["demo", "show", str(demo_id), "--server", "http://svc", "--view",
                            str(shown)])
    assert r.exit_code == 0, r.output
    assert trace_names(shown.read_text()).count("demo") == 1
