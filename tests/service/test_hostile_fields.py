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


def test_big_integers_in_grasp_json_are_422_naming_the_field(client):
    """A 309-digit integer overflowed float() (500); past 4300 digits json.loads itself raised."""
    from tests.reliability.attacks import big_int_grasp

    r = client.post("/quality", files={"mesh": ("b.ply", BALL_PLY)},
                    data={"grasp": big_int_grasp(309)})
    body = assert_problem(r, 422, "grasp-invalid")
    assert "grasp.contacts[0].position[0]" in body["detail"] and "309 digits" in body["detail"]
    r = client.post("/quality", files={"mesh": ("b.ply", BALL_PLY)},
                    data={"grasp": big_int_grasp(5000)})
    assert_problem(r, 422, "grasp-invalid")


def test_lone_surrogate_label_is_422_before_any_work(client):
    """It was a 500 from the database insert, after the demo's features were computed."""
    g = dict(BALL_GRASP, label="\ud800")
    r = client.post("/demos", files={"mesh": ("b.ply", BALL_PLY)},
                    data={"grasps": json.dumps([g]), "name": "b", "category": "ball"})
    body = assert_problem(r, 422, "grasp-invalid")
    assert "grasps[0].label" in body["detail"] and "surrogate" in body["detail"]
    assert client.get("/demos").json()["count"] == 0


def test_math_text_and_markup_labels_render_literally(client):
    from tests.reliability.attacks import LABELS
    from tests.service.conftest import sphere_grasp, sphere_ply

    for k, key in enumerate(("math-caret", "math-left", "markup")):
        g = sphere_grasp(0.05 + 0.001 * k, label=LABELS[key])
        r = client.post("/demos", files={"mesh": ("s.ply", sphere_ply(0.05 + 0.001 * k))},
                        data={"grasps": json.dumps([g]), "name": LABELS[key], "category": "ball"})
        assert r.status_code == 201, r.text
        demo = r.json()["id"]
        html = client.get(f"/demos/{demo}/view")
        assert html.status_code == 200 and "<a href" not in html.text
        png = client.get(f"/demos/{demo}/image.png")
        assert png.status_code == 200, png.text  # matplotlib's math parser raised on "$x^$"
        assert png.content.startswith(b"\x89PNG")
