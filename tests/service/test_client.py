"""service.client.Client against the app (through the test client's transport)."""

from __future__ import annotations

import json

import pytest
import trimesh

from service.client import Client, ProblemError
from tests.service.conftest import BALL_GRASP, BALL_PLY, REPO, sphere_grasp, sphere_ply


@pytest.fixture
def api(client):
    with Client("http://testserver", transport=client._transport) as c:
        yield c


def test_demo_round_trip_in_every_input_form(api, tmp_path):
    demo = api.add_demo(REPO / "examples" / "ball.ply", REPO / "examples" / "ball.grasp.json",
                        name="ball", category="ball")
    assert demo.name == "ball" and demo.n_grasps >= 1 and demo.grasps[0].epsilon_l1 > 0.4
    assert api.get_demo(demo.id) == demo
    assert api.get_demo_mesh(demo.id) == (REPO / "examples" / "ball.ply").read_bytes()
    page = api.list_demos(category="ball")
    assert page.count == 1 and page.data[0].id == demo.id
    with pytest.raises(ProblemError) as dup:  # same mesh as bytes + JSON text
        api.add_demo(BALL_PLY, json.dumps(BALL_GRASP), name="again", category="ball",
                     format="ply")
    assert dup.value.kind == "demo-duplicate" and dup.value.status == 409
    assert dup.value.problem["existing"]["id"] == demo.id
    api.delete_demo(demo.id)
    with pytest.raises(ProblemError) as gone:
        api.get_demo(demo.id)
    assert gone.value.kind == "not-found" and gone.value.status == 404
    sphere = trimesh.load(trimesh.util.wrap_as_stream(sphere_ply(0.05)), file_type="ply")
    other = api.add_demo(sphere, sphere_grasp(0.05), name="sphere", category="ball")
    assert other.mesh_format == "ply" and other.n_grasps == 1


def test_quality_retrieve_and_a_bad_grasp(api):
    q = api.quality(BALL_PLY, BALL_GRASP, format="ply")
    assert q.epsilon_l1 == pytest.approx(0.4295, abs=2e-3) and q.force_closure
    with pytest.raises(ProblemError) as bad:
        api.quality(BALL_PLY, '{"contacts": []}', format="ply")
    assert bad.value.kind == "grasp-invalid" and "contacts" in bad.value.detail
    assert api.retrieve(BALL_PLY, format="ply", k=3).count == 0  # an empty database
    with pytest.raises(ProblemError) as invalid:
        api.retrieve(BALL_PLY, format="ply", k=0)
    assert invalid.value.kind == "validation-error"
    assert invalid.value.problem["errors"][0]["loc"] == ["body", "k"]


def test_adapt_waits_or_polls_with_progress(api):
    for kwargs in ({}, {"progress": lambda job: None}):  # no demos: the same problem both ways
        with pytest.raises(ProblemError) as none:
            api.adapt(sphere_ply(0.05), format="ply", **kwargs)
        assert none.value.kind == "no-demos" and none.value.status == 409
    api.add_demo(sphere_ply(0.05), sphere_grasp(0.05), name="s", category="ball", format="ply")
    query = sphere_ply(0.045)
    found = api.retrieve(query, format="ply", k=3)
    assert found.count == 1
    done = api.adapt(query, format="ply", k=3)
    assert done.status in ("succeeded", "failed") and done.result is not None
    seen = []
    polled = api.adapt(query, format="ply", k=3, progress=seen.append, poll_interval=0.05)
    assert seen and seen[-1].status == polled.status and seen[-1].id == polled.id
    assert polled.result is not None and polled.success == done.success
    assert api.get_adaptation(polled.id) == polled
    job = api.adapt(query, format="ply", wait=False)
    assert job.id and job.adaptation == f"/adaptations/{job.id}"
    assert api.wait(job).id == job.id
    with pytest.raises(ProblemError) as missing:
        api.get_job("0" * 32)
    assert missing.value.kind == "not-found"
