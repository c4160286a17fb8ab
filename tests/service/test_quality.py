"""POST /quality."""

from __future__ import annotations

import json

import pytest

from tests.service.conftest import (
    BALL_GRASP,
    BALL_PLY,
    assert_problem,
    configure,
    sphere_grasp,
    sphere_ply,
)


def _post(client, mesh=BALL_PLY, filename="ball.ply", grasp=BALL_GRASP, **data):
    return client.post("/quality", files={"mesh": (filename, mesh)},
                       data={"grasp": json.dumps(grasp), **data})


def test_quality_matches_the_reference_values(client):
    r = _post(client)
    assert r.status_code == 200, r.text
    q = r.json()
    assert q["epsilon_l1"] == pytest.approx(0.4295, abs=2e-3)
    assert q["force_closure"] and q["good"] and q["reason"] == "ok"
    assert q["epsilon_linf"] == pytest.approx(1.3871, abs=5e-3)
    assert q["friction"] == 0.8 and q["cone_edges"] == 8 and len(q["contacts"]) == 4


def test_quality_linf_on_request_and_friction_option(client):
    q = _post(client, mesh=sphere_ply(0.05), filename="s.ply", grasp=sphere_grasp(0.05)).json()
    assert q["epsilon_linf"] == pytest.approx(0.8381, abs=1e-2)
    low = _post(client, mesh=sphere_ply(0.05), filename="s.ply", grasp=sphere_grasp(0.05),
                friction="0.2", linf="false").json()
    assert low["epsilon_linf"] is None and 0 < low["epsilon_l1"] < q["epsilon_l1"]
    configure(client, linf_max_contacts=2)
    auto = _post(client, mesh=sphere_ply(0.05), filename="s.ply", grasp=sphere_grasp(0.05)).json()
    assert auto["epsilon_linf"] is None


def test_format_field_overrides_a_missing_suffix(client):
    assert _post(client, filename="mesh", format="ply").status_code == 200
    assert_problem(_post(client, filename="mesh"), 415, "mesh-unsupported-format")
    assert_problem(_post(client, filename="ball.ply", format="dae"), 415,
                   "mesh-unsupported-format")


def test_quality_errors(client):
    assert_problem(_post(client, mesh=b"ply\nformat ascii 1.0\nelement vertex 3\ngarbage"), 422,
                   "mesh-unparsable")
    assert_problem(_post(client, mesh=b"   "), 422, "mesh-empty")
    body = assert_problem(_post(client, grasp={"contacts": [{"position": [0, 0, "a"]}] * 3}),
                          422, "grasp-invalid")
    assert "grasp.contacts[0].position[2]" in body["detail"]
    assert_problem(_post(client, grasp=[BALL_GRASP, BALL_GRASP]), 422, "grasp-invalid")
    assert_problem(_post(client, friction="-1"), 422, "validation-error")


def test_grasp_as_a_file_part_or_a_string_field(client):
    """``curl -F grasp=@file`` (a file part) and ``-F 'grasp=<file'`` (a string) are the same."""
    as_string = _post(client).json()
    r = client.post("/quality", files={"mesh": ("ball.ply", BALL_PLY),
                                       "grasp": ("ball.grasp.json", json.dumps(BALL_GRASP))})
    assert r.status_code == 200, r.text
    assert r.json()["epsilon_l1"] == as_string["epsilon_l1"]
    bad = client.post("/quality", files={"mesh": ("ball.ply", BALL_PLY),
                                         "grasp": ("g.json", b"\xff\xfe not json")})
    assert "-F grasp=@grasp.json" in assert_problem(bad, 422, "grasp-invalid")["detail"]
    not_json = assert_problem(client.post("/quality", files={"mesh": ("ball.ply", BALL_PLY)},
                                          data={"grasp": "{not json"}), 422, "grasp-invalid")
    assert "-F grasp=@grasp.json" in not_json["detail"]
    missing = client.post("/quality", files={"mesh": ("ball.ply", BALL_PLY)})
    assert "-F grasp=@grasp.json" in assert_problem(missing, 422, "validation-error")["detail"]
