"""POST/GET/DELETE /demos and POST /demos/{id}/grasps: success and error paths."""

from __future__ import annotations

import pytest

from tests.service.conftest import (
    BALL_GRASP,
    BALL_PLY,
    assert_problem,
    configure,
    post_demo,
    sphere_grasp,
    sphere_ply,
)


def test_create_demo_stores_mesh_grasps_and_qualities(client):
    r = post_demo(client)
    assert r.status_code == 201, r.text
    demo = r.json()
    assert r.headers["location"] == f"/demos/{demo['id']}"
    assert (demo["name"], demo["category"], demo["mesh_format"]) == ("ball", "ball", "ply")
    assert demo["n_vertices"] == 642 and demo["n_faces"] == 1280 and demo["watertight"]
    assert demo["n_grasps"] == 1
    (g,) = demo["grasps"]
    # a regular tetrahedron of contacts on a sphere: DESIGN section 3's reference value
    assert g["epsilon_l1"] == pytest.approx(0.4295, abs=2e-3)
    assert g["epsilon_linf"] == pytest.approx(1.3871, abs=5e-3)
    assert g["force_closure"] is True and g["label"] == BALL_GRASP["label"]
    assert all(c["normal"] is not None for c in g["contacts"])
    # round trip: detail, list and the original bytes
    assert client.get(f"/demos/{demo['id']}").json() == demo
    mesh = client.get(f"/demos/{demo['id']}/mesh")
    assert mesh.status_code == 200 and mesh.content == BALL_PLY
    assert f"demo-{demo['id']}.ply" in mesh.headers["content-disposition"]


def test_duplicate_mesh_is_409_naming_the_existing_demo(client):
    first = post_demo(client).json()
    r = post_demo(client, name="again", category="other")
    body = assert_problem(r, 409, "demo-duplicate")
    assert body["existing"]["id"] == first["id"] and body["existing"]["name"] == "ball"
    assert f"demo {first['id']}" in body["detail"]
    assert client.get("/demos").json()["count"] == 1


def test_same_geometry_in_another_format_is_a_duplicate(client):
    import trimesh

    post_demo(client, mesh=sphere_ply(0.05), grasps=sphere_grasp(0.05))
    tm = trimesh.load(__import__("io").BytesIO(sphere_ply(0.05)), file_type="ply", process=False)
    r = post_demo(client, mesh=tm.export(file_type="off").encode(), filename="s.off",
                  grasps=sphere_grasp(0.05))
    assert_problem(r, 409, "demo-duplicate")


def test_epsilon_linf_is_stored_within_the_contact_cap(client):
    g = post_demo(client, mesh=sphere_ply(0.05), grasps=sphere_grasp(0.05)).json()["grasps"][0]
    # three equatorial contacts: DESIGN section 3's reference values
    assert g["epsilon_l1"] == pytest.approx(0.3401, abs=5e-3)
    assert g["epsilon_linf"] == pytest.approx(0.8381, abs=1e-2)
    configure(client, linf_max_contacts=2)
    g = post_demo(client, mesh=sphere_ply(0.06), grasps=sphere_grasp(0.06)).json()["grasps"][0]
    assert g["epsilon_linf"] is None and g["epsilon_l1"] > 0.3


def test_list_paginates_and_filters_by_category(client):
    for i in range(5):
        radius = 0.04 + 0.005 * i
        r = post_demo(client, mesh=sphere_ply(radius), grasps=sphere_grasp(radius),
                      name=f"s{i}", category="even" if i % 2 == 0 else "odd")
        assert r.status_code == 201, r.text
    page = client.get("/demos", params={"skip": 1, "limit": 2}).json()
    summary = {k: v for k, v in client.get(f"/demos/{page['data'][0]['id']}").json().items()
               if k != "grasps"}
    assert page["data"][0] == summary  # the listing is the detail without its grasps
    assert page["count"] == 5 and [d["name"] for d in page["data"]] == ["s1", "s2"]
    odd = client.get("/demos", params={"category": "odd"}).json()
    assert odd["count"] == 2 and {d["name"] for d in odd["data"]} == {"s1", "s3"}
    assert client.get("/demos", params={"category": "none"}).json() == {"data": [], "count": 0}
    assert_problem(client.get("/demos", params={"limit": 0}), 422, "validation-error")
    assert_problem(client.get("/demos", params={"limit": 201}), 422, "validation-error")


def test_delete_demo_removes_it_and_its_grasps(client):
    demo = post_demo(client).json()
    assert client.delete(f"/demos/{demo['id']}").status_code == 204
    assert_problem(client.get(f"/demos/{demo['id']}"), 404, "not-found")
    assert_problem(client.get(f"/demos/{demo['id']}/mesh"), 404, "not-found")
    assert_problem(client.delete(f"/demos/{demo['id']}"), 404, "not-found")
    # the same mesh can be stored again once deleted
    assert post_demo(client).status_code == 201


def test_unknown_ids_are_404_problems(client):
    for path in ("/demos/999", "/demos/999/mesh"):
        assert_problem(client.get(path), 404, "not-found")
    assert_problem(client.post("/demos/999/grasps", json=BALL_GRASP), 404, "not-found")
    assert_problem(client.get("/no/such/route"), 404, "not-found")
    assert_problem(client.get("/demos/abc"), 422, "validation-error")


def test_add_grasp_computes_its_quality_and_counts_it(client):
    demo = post_demo(client, mesh=sphere_ply(0.05), grasps=sphere_grasp(0.05)).json()
    two = {"label": "antipodal", "contacts": [
        {"position": [0.05, 0, 0]}, {"position": [-0.05, 0, 0]}]}
    r = client.post(f"/demos/{demo['id']}/grasps", json=two)
    assert r.status_code == 201, r.text
    g = r.json()
    # two hard contacts never give force closure (DESIGN section 3)
    assert g["epsilon_l1"] == 0 and g["force_closure"] is False and g["label"] == "antipodal"
    assert g["contacts"][0]["normal"][0] > 0.95  # the outward normal, taken from the mesh
    detail = client.get(f"/demos/{demo['id']}").json()
    assert detail["n_grasps"] == 2 and [x["label"] for x in detail["grasps"]] == ["pinch",
                                                                                "antipodal"]
    assert detail["grasps"][0]["epsilon_l1"] == pytest.approx(0.3401, abs=5e-3)


@pytest.mark.parametrize(
    ("grasps", "field"),
    [
        ({"contacts": [{"position": [0, 0, 0.05]}]}, "grasps.contacts has 1 contacts"),
        ([{"contacts": [{"position": [0, 0]}, {"position": [0, 0, 1]}]}],
         "grasps[0].contacts[0].position"),
        ({"contacts": [{"position": [0, 0, 0.05], "normal": [0, 0, "x"]},
                       {"position": [0, 0, 0.0]}]}, "grasps.contacts[0].normal[2]"),
        ([], "grasps must be a grasp object"),
    ],
)
def test_wrong_grasp_json_is_422_naming_the_field(client, grasps, field):
    body = assert_problem(post_demo(client, grasps=grasps), 422, "grasp-invalid")
    assert field in body["detail"]


def test_grasp_not_json_and_contact_off_surface(client):
    r = client.post("/demos", files={"mesh": ("ball.ply", BALL_PLY)},
                    data={"grasps": "{not json", "name": "b", "category": "c"})
    assert "grasps is not valid JSON" in assert_problem(r, 422, "grasp-invalid")["detail"]
    far = {"contacts": [{"position": [1, 1, 1]}, {"position": [0, 0, 0.08]}]}
    body = assert_problem(post_demo(client, grasps=far), 422, "contact-off-surface")
    assert "grasps[0].contacts[0].position" in body["detail"] or "contacts[0]" in body["detail"]
    assert client.get("/demos").json()["count"] == 0  # nothing half-stored


def test_add_grasp_validation_names_the_field(client):
    demo = post_demo(client).json()
    r = client.post(f"/demos/{demo['id']}/grasps", json={"contacts": [{"position": [0, 0]}]})
    body = assert_problem(r, 422, "validation-error")
    assert any("contacts" in [str(x) for x in e["loc"]] for e in body["errors"])


def test_missing_form_fields_are_422(client):
    r = client.post("/demos", files={"mesh": ("ball.ply", BALL_PLY)}, data={"name": "x"})
    body = assert_problem(r, 422, "validation-error")
    missing = {e["loc"][-1] for e in body["errors"]}
    assert {"grasps", "category"} <= missing


def test_grasps_as_a_json_file_part(client):
    """``curl -F mesh=@ball.ply -F grasps=@ball.grasp.json`` (the README's first example)."""
    import json

    r = client.post("/demos", files={"mesh": ("ball.ply", BALL_PLY),
                                     "grasps": ("ball.grasp.json", json.dumps([BALL_GRASP]))},
                    data={"name": "ball", "category": "ball"})
    assert r.status_code == 201, r.text
    assert r.json()["n_grasps"] == 1
    assert client.delete(f"/demos/{r.json()['id']}").status_code == 204
