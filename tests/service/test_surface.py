"""POST /surface (the mesh the authoring page picks contacts on) and the page at /author."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh

from tests.service.conftest import BALL_PLY, assert_problem, configure, sphere_ply


def _post(client, mesh=BALL_PLY, filename="ball.ply", **data):
    return client.post("/surface", files={"mesh": (filename, mesh)}, data=data)


def _uploaded(mesh: bytes) -> trimesh.Trimesh:
    return trimesh.load(io.BytesIO(mesh), file_type="ply", force="mesh", process=False)


def test_every_served_vertex_is_on_the_surface_with_its_outward_normal(client):
    mesh = sphere_ply(0.05, 1)  # 80 faces, edges ~0.03 m: split until 0.05 * rho = 2.5 mm
    r = _post(client, mesh=mesh, filename="s.ply")
    assert r.status_code == 200, r.text
    s = r.json()
    v, f, n = (np.array(s[k]) for k in ("vertices", "faces", "normals"))
    assert s["n_faces"] == 80 and s["n_vertices"] == 42
    assert len(f) > 80 and f.min() == 0 and f.max() == len(v) - 1 and n.shape == v.shape
    assert s["rho"] == pytest.approx(0.05, rel=1e-6) and s["center_of_mass"] == pytest.approx(
        [0, 0, 0], abs=1e-9)
    tri = v[f]
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max()
    assert longest == pytest.approx(s["spacing"]) and longest <= 0.05 * s["rho"] + 1e-12
    _, distance, _ = trimesh.proximity.closest_point(_uploaded(mesh), v)
    assert distance.max() < 1e-12
    assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-6)
    # outward: on a sphere about the origin the normal points away from the centre, and inside
    # an original face it is that face's normal, not the sphere's radial direction
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", n, radial)
    assert cos.min() > 0.9 and cos.max() == pytest.approx(1, abs=1e-6)


def test_the_served_vertices_are_valid_contacts(client):
    """A grasp of served vertices and normals goes through POST /quality unchanged."""
    s = _post(client).json()
    v, n = np.array(s["vertices"]), np.array(s["normals"])
    picks = [int(np.argmax(v @ d)) for d in ([1, 0, 0], [-1, 0, 0], [0, 0, 1])]
    grasp = {"contacts": [{"position": v[i].tolist(), "normal": n[i].tolist()} for i in picks]}
    q = client.post("/quality", files={"mesh": ("ball.ply", BALL_PLY)},
                    data={"grasp": json.dumps(grasp)}).json()
    assert q["force_closure"] and q["epsilon_l1"] > 0.1
    assert np.allclose([c["position"] for c in q["contacts"]], v[picks], atol=0)


def test_face_cap_and_spacing_options(client):
    small = sphere_ply(0.05, 1)  # 80 faces
    fine = _post(client, mesh=small, spacing="0.005", max_faces="1000").json()
    assert 1000 - 3 <= len(fine["faces"]) <= 1000  # the cap stops the splitting
    assert fine["spacing"] > 0.005 * fine["rho"]  # ... before the spacing is reached
    coarse = _post(client, mesh=small, spacing="5").json()
    assert len(coarse["faces"]) == coarse["n_faces"] == 80  # nothing to split: as uploaded
    big = _post(client, max_faces="1000").json()  # the ball has 1280 faces: served as uploaded
    assert len(big["faces"]) == big["n_faces"] == 1280


def test_surface_errors_are_problems(client):
    assert_problem(_post(client, mesh=b"solid x\nendsolid x\n", filename="x.stl"), 422,
                   "mesh-empty")
    assert_problem(_post(client, filename="mesh"), 415, "mesh-unsupported-format")
    assert_problem(_post(client, spacing="0"), 422, "validation-error")
    assert_problem(_post(client, max_faces="10"), 422, "validation-error")
    configure(client, max_upload_bytes=100)
    assert_problem(_post(client), 413, "mesh-too-large")


def test_openapi_documents_surface_with_its_problems(client):
    post = client.get("/openapi.json").json()["paths"]["/surface"]["post"]
    assert {"413", "415", "422", "503", "504"} <= set(post["responses"])
    assert "application/problem+json" in post["responses"]["415"]["content"]
    assert post["summary"]


def test_author_page_is_served_with_the_local_plotly(client):
    page = client.get("/author")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    html = page.text
    assert "__PLOTLY_JS__" not in html and "cdn" not in html.lower()
    src = html.split('id="plotly-js"')[0].rsplit('src="', 1)[1].split('"')[0]
    assert src.startswith("/static/plotly-") and client.get(src).status_code == 200
    for endpoint in ("/surface", "/quality", "/demos", "/grasps"):
        assert endpoint in html
    assert 'href="/author"' in client.get("/").text
