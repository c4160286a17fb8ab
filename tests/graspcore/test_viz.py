"""Figures: self-contained HTML with the expected traces, and non-blank PNGs."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspcore import viz
from graspcore.mesh_io import mesh_from_arrays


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


def test_result_scene_from_stored_json_in_the_original_frame() -> None:
    """A pipeline result (upright=pca on a lying cup) draws from its JSON alone."""
    from scipy.spatial.transform import Rotation

    from graspcore.pipeline import AdaptParams, Candidate, adapt
    from tests.graspcore.test_pipeline import cup, rim_grasp

    demo = cup()
    rot = np.eye(4)
    rot[:3, :3] = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    lying = cup(r=0.05, h=0.09).transformed(rot)  # the pipeline stands it up, reports back
    res = adapt(lying, [Candidate("a", demo, [rim_grasp(demo)])],
                AdaptParams(demo_samples=30, new_samples=70, upright="pca"))
    assert not np.allclose(res.upright_transform, np.eye(4))
    body = json.loads(json.dumps(res.to_json()))  # what the service stores
    corr = body["correspondence"]
    dv, nv = np.array(corr["demo_vertices"]), np.array(corr["new_vertices"])
    np.testing.assert_allclose(corr["demo_points"], demo.vertices[dv])
    new_points = np.array(corr["new_points"])
    kept = nv >= 0  # -1: a vertex the pipeline added when refining a coarse mesh
    assert kept.any()
    np.testing.assert_allclose(new_points[kept], lying.vertices[nv[kept]], atol=1e-9)
    assert lying.closest_points(new_points).distance.max() < 1e-6  # original frame, on it
    assert len(corr["confidence"]) == len(dv)
    assert corr["demo_grasp"]["label"] == "rim"
    demo_contacts = [c["position"] for c in corr["demo_grasp"]["contacts"]]
    np.testing.assert_allclose(demo_contacts, rim_grasp(demo).positions)
    # the grasp lies on the lying mesh as given
    g = np.array([c["position"] for c in body["grasp"]["contacts"]])
    assert lying.closest_points(g).distance.max() < 1e-6

    scene = viz.result_scene(demo, lying, body)
    names = [c.name for c in scene.contacts]
    assert names == ["demo contacts", "adapted contacts"]
    shift = scene.meshes[1].vertices[0] - lying.vertices[0]
    np.testing.assert_allclose(scene.contacts[1].positions, g + shift)
    np.testing.assert_allclose(scene.points[1].points, new_points + shift)
    assert scene.title.startswith("success" if body["success"] else "FAILED")
    assert f"{body['epsilon_l1']:.4f}" in scene.title


def test_result_scene_without_correspondence_or_demo() -> None:
    b = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    m = mesh_from_arrays(b.vertices, b.faces)
    pos, nor = [[0.05, 0, 0], [-0.05, 0, 0]], [[1.0, 0, 0], [-1, 0, 0]]
    grasp = {"label": "pinch", "contacts": [{"position": p, "normal": n}
                                            for p, n in zip(pos, nor, strict=True)]}
    old = {"success": False, "demo_id": 3, "epsilon_l1": 0.004, "grasp": grasp}
    s = viz.result_scene(m, m, old, demo_grasps=[("pinch", np.array(pos), np.array(nor))])
    np.testing.assert_allclose(s.contacts[0].positions, pos)
    assert [c.name for c in s.contacts] == ["demo contacts", "adapted contacts"]
    assert not s.points and s.title.startswith("FAILED, eps_L1 0.0040, demo 3")
    alone = viz.result_scene(None, m, {"success": False, "grasp": None})
    assert len(alone.meshes) == 1 and not alone.contacts


def test_html_can_load_plotly_from_a_url_instead(scene) -> None:
    embedded = viz.to_html(scene)
    linked = viz.to_html(scene, plotlyjs="/static/plotly.min.js")
    assert re.findall(r"<script[^>]+src=\"([^\"]+)\"", linked) == ["/static/plotly.min.js"]
    assert len(linked) < len(embedded) - 1_000_000
    assert _figure_json(linked) == _figure_json(embedded)  # the same figure either way
    with pytest.raises(ValueError, match="plotlyjs"):
        viz.to_html(scene, plotlyjs="https://cdn.example/plotly")  # not a .js URL
    assert Path(viz.plotly_js_file()).stat().st_size > 1_000_000


# -- user strings are text, never markup or math (issue 14) -------------------------------------
HOSTILE = ["$x^$", "$\\left($", '<a href="https://evil.example/">click</a>',
           "</script><script>alert(1)</script>", "a & b"]


def _hostile_scene() -> viz.Scene:
    tm = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=16)
    mesh = mesh_from_arrays(tm.vertices, tm.faces)
    c = np.array([[0.04, 0, 0.0], [-0.04, 0.0, 0.0]])
    grasps = [(label, c, c / 0.04) for label in HOSTILE]
    return viz.demo_scene(mesh, grasps, title="demo " + " ".join(HOSTILE) + "\nsecond line")


def test_png_renders_math_text_literally() -> None:
    png = viz.to_png(_hostile_scene())  # matplotlib's math parser raised on "$x^$" before
    assert png.startswith(b"\x89PNG")
    for text in HOSTILE:
        assert "$" not in viz.matplotlib_text(text).replace(r"\$", "")


def test_html_legend_and_title_are_text_only() -> None:
    html = viz.to_html(_hostile_scene(), plotlyjs="/static/plotly.min.js")
    assert "evil.example/\">click" not in html and "<a href" not in html
    assert "<script>alert" not in html
    traces = _figure_json(html)
    names = {t.get("name") for t in traces}
    assert "&lt;a href=\"https://evil.example/\"&gt;click&lt;/a&gt;" in names
    assert "a &amp; b" in names
    title = viz.to_plotly(_hostile_scene()).layout.title.text
    assert title.endswith("<br>second line")  # the one markup kept: the line break
    assert "&lt;a href" in title and "<a" not in title


def test_text_helpers() -> None:
    assert viz.plotly_text("a<br>b\nc") == "a<br>b<br>c"
    assert viz.plotly_text("<b>x</b> & y") == "&lt;b&gt;x&lt;/b&gt; &amp; y"
    assert viz.matplotlib_text("$x^$<br>cost $5") == "\\$x^\\$\ncost \\$5"


def test_result_scene_draws_the_cloud_and_fades_the_unobserved_surface() -> None:
    """A surface reconstructed from a cloud: its unobserved faces are a separate, faded layer
    (together with the observed faces, every face once), the observed points are drawn, shifted
    like the new mesh, and thinned to MAX_CLOUD_POINTS."""
    a = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=32)
    b = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    demo, new = mesh_from_arrays(a.vertices, a.faces), mesh_from_arrays(b.vertices, b.faces)
    centers = new.vertices[new.faces].mean(axis=1)
    unobserved = centers[:, 0] < 0  # the far half was not seen
    rng = np.random.default_rng(0)
    cloud = new.vertices[new.vertices[:, 0] >= 0]
    cloud = np.repeat(cloud, 1 + viz.MAX_CLOUD_POINTS // len(cloud), axis=0) + rng.normal(
        0, 1e-4, (len(cloud) * (1 + viz.MAX_CLOUD_POINTS // len(cloud)), 3))
    body = {"success": True, "grasp": None, "epsilon_l1": 0.05}
    for demo_mesh in (demo, None):
        s = viz.result_scene(demo_mesh, new, body, face_unobserved=unobserved,
                             cloud_points=cloud)
        names = [m.name for m in s.meshes]
        seen = next(m for m in s.meshes if m.name == "new (observed)")
        faded = next(m for m in s.meshes if m.name.startswith("new (unobserved"))
        assert len(seen.faces) == int((~unobserved).sum())
        assert len(faded.faces) == int(unobserved.sum()) and faded.opacity < 1
        assert "new" not in names and "demo" not in names[1:]
        pts = next(p for p in s.points if p.name.startswith("observed points"))
        assert len(pts.points) == viz.MAX_CLOUD_POINTS and len(pts.colours) == len(pts.points)
        shift = seen.vertices[0] - new.vertices[0]
        assert np.abs(pts.points - shift).max() <= np.abs(cloud).max() + 1e-12
    html = viz.to_html(s, plotlyjs="/static/plotly.min.js")
    assert "observed points" in html and "unobserved" in html
    assert viz.to_png(s, size=(4.0, 3.0), dpi=60)[:8] == b"\x89PNG\r\n\x1a\n"
    # a mesh upload: nothing changes
    plain = viz.result_scene(demo, new, body)
    assert [m.name for m in plain.meshes][:2] == ["demo", "new"] and not plain.points
