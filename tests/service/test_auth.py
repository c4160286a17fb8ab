"""API keys: write endpoints need one when keys are set; optionally every endpoint."""

from __future__ import annotations

import pytest

from tests.service.conftest import BALL_GRASP, assert_problem, configure, post_demo

KEY = "s3cret-key"


@pytest.fixture
def keyed(client):
    configure(client, api_keys=["other", KEY])
    return client


def test_writes_need_a_key(keyed):
    body = assert_problem(post_demo(keyed), 401, "unauthorized")
    assert "X-API-Key" in body["detail"]
    assert_problem(post_demo(keyed, headers={"X-API-Key": "wrong"}), 401, "unauthorized")
    assert_problem(post_demo(keyed, headers={"Authorization": f"Basic {KEY}"}), 401,
                   "unauthorized")
    assert keyed.get("/demos").json()["count"] == 0


@pytest.mark.parametrize("headers", [{"Authorization": f"Bearer {KEY}"}, {"X-API-Key": KEY},
                                     {"authorization": f"bearer {KEY}"}])
def test_either_header_is_accepted(keyed, headers):
    demo = post_demo(keyed, headers=headers)
    assert demo.status_code == 201, demo.text
    did = demo.json()["id"]
    assert_problem(keyed.post(f"/demos/{did}/grasps", json=BALL_GRASP), 401, "unauthorized")
    assert keyed.post(f"/demos/{did}/grasps", json=BALL_GRASP, headers=headers).status_code == 201
    assert_problem(keyed.delete(f"/demos/{did}"), 401, "unauthorized")
    assert keyed.delete(f"/demos/{did}", headers=headers).status_code == 204


def test_reads_stay_open_unless_required(keyed):
    assert keyed.get("/demos").status_code == 200
    configure(keyed, require_key_for_reads=True)
    assert_problem(keyed.get("/demos"), 401, "unauthorized")
    assert keyed.get("/demos", headers={"X-API-Key": KEY}).status_code == 200
    assert keyed.get("/livez").status_code == 200  # probes stay open
    assert keyed.get("/readyz").status_code == 200


def test_no_keys_configured_means_open(client):
    assert post_demo(client).status_code == 201
