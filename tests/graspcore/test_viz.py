"""Figures: self-contained HTML with the expected traces, and non-blank PNGs."""

from __future__ import annotations

import io
import json
import re

import numpy as np
import pytest
import trimesh

from graspcore import viz
from graspcore.mesh_io import mesh_from_arrays

pytest.importorskip("plotly")
pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def scene() -> viz.Scene:
    a = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=32)
    b = trimesh.creation.cone(radius=0.05, height=0.12, sections=32)
    demo, new = mesh_from_arrays(a.vertices, a.faces), mesh_from_arrays(b.vertices, b.faces)
    dp = demo.vertices[::5][:20]
    npts = new.vertices[new.nearest_vertices(dp)]
    c = np.array([[0.04, 0, 0.04], [-0.02, 0.0346, 0.04], [-0.02, -0.0346, 0.04]])
    n = c * [1, 1, 0]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return viz.adaptation_scene(demo, new, demo_points=dp, new_points=npts, demo_contacts=c,
                                demo_normals=n, new_contacts=c * 0.9, new_normals=n,
                                title="eps_l1 0.05: success")


def _figure_json(html: str) -> list[dict]:
    m = re.search(r"Plotly\.newPlot\(\s*\"graspdb-view\",\s*(\[.*?\])\s*,\s*\{", html, re.S)
    assert m, "the page must call Plotly.newPlot on its div"
    return json.loads(m.group(1))


def test_html_is_self_contained_with_expected_traces(scene) -> None:
    html = viz.to_html(scene)
    assert not re.search(r"<script[^>]+src=", html), "no external scripts: it must work offline"
    traces = _figure_json(html)
    names = [t.get("name") for t in traces]
    assert names.count("demo") == 1 and names.count("new") == 1
    assert "demo samples" in names and "assigned new-mesh points" in names
    assert "demo contacts" in names and "adapted contacts" in names
    cones = [t for t in traces if str(t.get("name", "")).endswith("cone")]
    assert len(cones) == 6  # one per contact, demo and adapted
    samples = next(t for t in traces if t["name"] == "demo samples")
    assigned = next(t for t in traces if t["name"] == "assigned new-mesh points")
    assert samples["marker"]["color"] == assigned["marker"]["color"]  # matching colours
    assert "eps_l1 0.05" in html


def test_new_mesh_is_beside_the_demo(scene) -> None:
    demo, new = scene.meshes
    assert new.vertices[:, 0].min() > demo.vertices[:, 0].max()
    assert new.vertices[:, 2].min() == pytest.approx(demo.vertices[:, 2].min())


def test_png_is_an_image_and_not_blank(scene) -> None:
    import matplotlib.image

    png = viz.to_png(scene)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(io.BytesIO(png), format="png")
    assert img.shape[0] >= 300 and img.shape[1] >= 500
    rgb = img[..., :3]
    background = (rgb > 0.98).all(axis=2)
    assert 0.03 < 1 - background.mean() < 0.9, "the figure must draw something, not fill all"
    assert rgb.reshape(-1, 3).std(axis=0).max() > 0.05


def test_demo_scene_lists_each_grasp() -> None:
    b = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    m = mesh_from_arrays(b.vertices, b.faces)
    g = [("top", np.array([[0.05, 0, 0], [-0.05, 0, 0]]), np.array([[1.0, 0, 0], [-1, 0, 0]]))]
    s = viz.demo_scene(m, g, title="box")
    assert [c.name for c in s.contacts] == ["top"]
    assert "top" in viz.to_html(s)


def test_mismatched_points_are_refused() -> None:
    b = trimesh.creation.box()
    m = mesh_from_arrays(b.vertices, b.faces)
    with pytest.raises(ValueError):
        viz.adaptation_scene(m, m, demo_points=np.zeros((3, 3)), new_points=np.zeros((2, 3)))
