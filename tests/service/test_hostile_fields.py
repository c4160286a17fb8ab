"""Regressions found by the hostile-input corpus (tests/reliability): these were 500s or 504s."""

from __future__ import annotations

import json

from service.api.forms import MAX_GRASPS
from tests.service.conftest import BALL_GRASP, BALL_PLY, assert_problem


def test_deeply_nested_grasp_json_is_422_not_500(client):
    deep = "[" * 100_000 + "]" * 100_000  # json.loads raises RecursionError, not a decode error
    r = client.post("/demos", files={"mesh": ("b.ply", BALL_PLY)},
                    data={"grasps": deep, "name": "b", "category": "ball"})
    body = assert_problem(r, 422, "grasp-invalid")
    assert "nested too deeply" in body["detail"]
    r = client.post("/quality", files={"mesh": ("b.ply", BALL_PLY)},
                    data={"grasp": '{"a":' * 50_000 + "1" + "}" * 50_000})
    assert_problem(r, 422, "grasp-invalid")


def test_too_many_grasps_is_422_before_any_work(client):
    many = [BALL_GRASP] * (MAX_GRASPS + 1)
    r = client.post("/demos", files={"mesh": ("b.ply", BALL_PLY)},
                    data={"grasps": json.dumps(many), "name": "b", "category": "ball"})
    body = assert_problem(r, 422, "grasp-invalid")
    assert str(MAX_GRASPS) in body["detail"]
    assert client.get("/demos").json()["count"] == 0
    ok = client.post("/demos", files={"mesh": ("b.ply", BALL_PLY)},
                     data={"grasps": json.dumps([BALL_GRASP] * 2), "name": "b",
                           "category": "ball"})
    assert ok.status_code == 201, ok.text
