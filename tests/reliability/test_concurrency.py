"""Concurrent writers with concurrent /adapt clients: every 201 stored exactly once, no 5xx."""

from __future__ import annotations

import httpx

from tests.reliability.conftest import AUTH
from tests.reliability.writes import check_database, post_demo, write_burst


def test_writers_and_adapt_clients_lose_nothing(server):
    with httpx.Client(base_url=server.base, headers=AUTH, timeout=120) as c:
        base = post_demo(c, 0, "base-demo")
        assert base.status_code == 201, base.text
    burst = write_burst(server.base, writers=4, per_writer=6, headers=AUTH, adapt_clients=2,
                        adapt_demo=base.json()["id"], first_index=1)
    assert not burst.errors and not burst.bodies_5xx, (burst.errors, burst.bodies_5xx)
    # the queue (16) holds every client (6): no refusal at all
    assert dict(burst.statuses) == {201: 24}, burst.statuses
    assert len(burst.acked) == 24
    assert dict(burst.adapt_statuses).keys() == {200}, burst.adapt_refusals[:3]
    check = check_database(server.database, burst.acked)
    assert check.integrity == "ok"
    assert check.missing == [] and check.duplicates == [] and check.incomplete == []
    assert all(n == 0 for n in check.orphans.values()), check.orphans
    assert "database is locked" not in server.log()
    with httpx.Client(base_url=server.base, timeout=30) as c:
        listed = c.get("/demos", params={"category": "sphere", "limit": 200}).json()
    names = [d["name"] for d in listed["data"]]
    assert len(names) == len(set(names))
    assert set(burst.acked) <= set(names)
