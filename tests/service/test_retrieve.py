"""POST /retrieve: ranking by descriptor distance, kept in step with demo writes."""

from __future__ import annotations

import pytest
import trimesh

from tests.service.conftest import assert_problem, post_demo, sphere_grasp, sphere_ply


def box_ply(extents=(0.06, 0.06, 0.12)) -> bytes:
    return trimesh.creation.box(extents=extents).export(file_type="ply")


def box_grasp(extents=(0.06, 0.06, 0.12)):
    x = extents[0] / 2
    return {"label": "side", "contacts": [
        {"position": [x, 0, 0], "normal": [1, 0, 0]},
        {"position": [-x, 0.01, 0], "normal": [-1, 0, 0]},
        {"position": [-x, -0.01, 0], "normal": [-1, 0, 0]}]}


def _retrieve(client, mesh, filename="q.ply", **data):
    return client.post("/retrieve", files={"mesh": (filename, mesh)}, data=data)


@pytest.fixture
def stored(client):
    ids = {}
    for name, mesh, grasp, cat in (
        ("sphere", sphere_ply(0.05, 3), sphere_grasp(0.05), "ball"),
        ("box", box_ply(), box_grasp(), "box"),
        ("flat", box_ply((0.12, 0.12, 0.02)), box_grasp((0.12, 0.12, 0.02)), "box"),
    ):
        r = post_demo(client, mesh=mesh, grasps=grasp, name=name, category=cat)
        assert r.status_code == 201, r.text
        assert r.json()["descriptor_cached"] and r.json()["features_cached"]
        ids[name] = r.json()["id"]
    return ids


def test_identical_mesh_ranks_first_at_distance_zero(client, stored):
    r = _retrieve(client, box_ply(), k="3")
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["count"] == 3 and len(out["candidates"]) == 3
    first = out["candidates"][0]
    assert first["demo_id"] == stored["box"] and first["distance"] == pytest.approx(0, abs=1e-5)
    distances = [c["distance"] for c in out["candidates"]]
    assert distances == sorted(distances)


def test_rotation_and_scale_leave_the_ranking(client, stored):
    tm = trimesh.creation.icosphere(subdivisions=3, radius=0.08)
    tm.apply_transform(trimesh.transformations.rotation_matrix(0.7, [1, 1, 0]))
    out = _retrieve(client, tm.export(file_type="ply"), k="1").json()
    assert out["candidates"][0]["demo_id"] == stored["sphere"]


def test_k_category_and_deletion(client, stored):
    out = _retrieve(client, box_ply(), k="1", category="ball").json()
    assert [c["demo_id"] for c in out["candidates"]] == [stored["sphere"]]
    assert client.delete(f"/demos/{stored['box']}").status_code == 204
    out = _retrieve(client, box_ply(), k="5").json()
    assert stored["box"] not in [c["demo_id"] for c in out["candidates"]] and out["count"] == 2


def test_empty_database_gives_no_candidates(client):
    out = _retrieve(client, box_ply()).json()
    assert out["candidates"] == [] and out["count"] == 0


def test_retrieve_errors(client):
    assert_problem(_retrieve(client, box_ply(), filename="q.dae"), 415, "mesh-unsupported-format")
    assert_problem(_retrieve(client, b"OFF\n3 1 0\n0 0 0\n1 0\n", filename="q.off"), 422,
                   "mesh-unparsable")
    assert_problem(_retrieve(client, box_ply(), k="0"), 422, "validation-error")
