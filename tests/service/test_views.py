"""The browser page, demo and adaptation views (HTML) and images (PNG)."""

from __future__ import annotations

import base64
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

from tests.service.conftest import assert_problem, post_demo, sphere_grasp, sphere_ply

LIBRARY = Path(__file__).resolve().parents[2] / "seed_data" / "library"


def traces(html: str) -> list[dict]:
    m = re.search(r"Plotly\.newPlot\(\s*\"graspdb-view\",\s*(\[.*?\])\s*,\s*\{", html, re.S)
    assert m, "the page must call Plotly.newPlot on its div"
    return json.loads(m.group(1))


def values(v: list | dict) -> np.ndarray:
    """A plotly trace array: a list, or plotly 6's {"dtype", "bdata": base64}."""
    if isinstance(v, dict):
        return np.frombuffer(base64.b64decode(v["bdata"]), dtype=v["dtype"])
    return np.asarray(v)


def image(png: bytes) -> np.ndarray:
    import matplotlib.image

    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]


def drawn_fraction(rgb: np.ndarray) -> float:
    """Fraction of pixels that are not (near) white background."""
    return float(1 - (rgb > 0.98).all(axis=2).mean())


def plotly_from_service(client, html: str) -> None:
    """The page's one script source is this service's versioned plotly.js, served for a year."""
    srcs = re.findall(r"<script[^>]+src=\"([^\"]+)\"", html)
    assert len(srcs) == 1 and re.fullmatch(r"/static/plotly-[0-9.]+\.min\.js", srcs[0]), srcs
    assert len(html) < 500_000, "plotly.js is not embedded in every view"
    js = client.get(srcs[0])
    assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
    assert "immutable" in js.headers["cache-control"]
    assert len(js.content) > 1_000_000 and b"plotly" in js.content[:2000].lower()


def test_index_page_is_plain_html_calling_the_json_endpoints(client) -> None:
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    assert not re.search(r"<script[^>]+src=", page), "no external scripts, no build step"
    for endpoint in ("/demos?limit=", "/adapt", "/jobs/", "/adaptations/", "/image.png",
                     "/view"):
        assert endpoint in page
    assert 'type="file"' in page


def test_demo_thumbnail_and_view(client) -> None:
    grasp = sphere_grasp(label="equator")
    demo = post_demo(client, mesh=sphere_ply(), filename="s.ply", grasps=[grasp]).json()
    r = client.get(f"/demos/{demo['id']}/image.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    rgb = image(r.content)
    assert rgb.shape[:2] == (208, 208)
    assert 0.05 < drawn_fraction(rgb) < 0.95
    assert rgb.reshape(-1, 3).std(axis=0).max() > 0.05
    again = client.get(f"/demos/{demo['id']}/image.png",
                       headers={"If-None-Match": r.headers["etag"]})
    assert again.status_code == 304
    large = client.get(f"/demos/{demo['id']}/image.png", params={"size": "large"})
    assert image(large.content).shape[:2] == (550, 990)
    assert large.headers["etag"] != r.headers["etag"]

    html = client.get(f"/demos/{demo['id']}/view").text
    plotly_from_service(client, html)
    t = traces(html)
    assert [x["name"] for x in t].count("demo") == 1
    assert [x["name"] for x in t].count("equator") == 1  # the grasp's contacts
    assert len([x for x in t if x["name"] == "equator cone"]) == 3


def test_missing_demo_and_adaptation_views_are_404(client) -> None:
    assert_problem(client.get("/demos/999/image.png"), 404, "not-found")
    assert_problem(client.get("/demos/999/view"), 404, "not-found")
    assert_problem(client.get(f"/adaptations/{'0' * 32}/image.png"), 404, "not-found")


def test_adaptation_view_and_image_show_the_correspondence(client) -> None:
    src = LIBRARY / "mug"
    grasps = json.loads((src / "mug_2007_00.grasp.json").read_text())
    demo = post_demo(client, mesh=(src / "mug_2007_00.ply").read_bytes(), filename="m.ply",
                     grasps=grasps, name="mug0", category="mug")
    assert demo.status_code == 201, demo.text
    r = client.post("/adapt", files={"mesh": ("new.ply", (src / "mug_2007_01.ply").read_bytes())},
                    data={"k": "1"})
    assert r.status_code == 200, r.text
    a = r.json()
    corr = a["result"]["correspondence"]
    assert corr is not None and len(corr["demo_points"]) == len(corr["new_points"]) > 10

    html = client.get(f"/adaptations/{a['id']}/view").text
    plotly_from_service(client, html)
    t = {x["name"]: x for x in traces(html)}
    for name in ("demo", "new", "demo samples", "assigned new-mesh points", "demo contacts",
                 "adapted contacts"):
        assert name in t, name
    demo_x = values(t["demo samples"]["x"])
    np.testing.assert_allclose(demo_x, np.array(corr["demo_points"])[:, 0])
    n_contacts = len(a["result"]["grasp"]["contacts"])
    assert len(values(t["adapted contacts"]["x"])) == n_contacts
    eps = f"{a['result']['epsilon_l1']:.4f}"
    assert eps in html and ("success" if a["success"] else "FAILED") in html

    png = client.get(f"/adaptations/{a['id']}/image.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    rgb = image(png.content)
    assert rgb.shape[:2] == (550, 990)
    assert 0.03 < drawn_fraction(rgb) < 0.9
    small = image(client.get(f"/adaptations/{a['id']}/image.png?size=small").content)
    assert small.shape[:2] == (208, 208)


def test_adaptation_view_draws_cones_with_the_requested_friction(client) -> None:
    src = LIBRARY / "glass"
    grasps = json.loads((src / "glass_2007_00.grasp.json").read_text())
    assert post_demo(client, mesh=(src / "glass_2007_00.ply").read_bytes(), filename="g.ply",
                     grasps=grasps, name="g0", category="glass").status_code == 201
    r = client.post("/adapt", files={"mesh": ("new.ply", (src / "glass_2007_01.ply").read_bytes())},
                    data={"k": "1", "friction": "0.4"})
    assert r.status_code == 200, r.text
    html = client.get(f"/adaptations/{r.json()['id']}/view").text
    cones = [t for t in traces(html) if t.get("name") == "adapted contacts cone"]
    assert cones
    for c in cones:
        p = np.stack([values(c["x"]), values(c["y"]), values(c["z"])], axis=1)
        apex, ring = p[0], p[1:]
        height = np.linalg.norm(ring.mean(axis=0) - apex)
        radius = np.linalg.norm(ring - ring.mean(axis=0), axis=1).mean()
        assert radius / height == pytest.approx(0.4, rel=1e-6)  # half-angle atan(mu)
