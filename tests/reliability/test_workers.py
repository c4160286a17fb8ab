"""``graspdb serve --workers 2``: two API processes on one SQLite database behave as one service.

Each new connection goes to either process (the kernel spreads them over the shared socket), so
many fresh connections reach both: a demo stored through one is a retrieval candidate in both,
and a job started in one is reported by both.
"""

from __future__ import annotations

import re
import time

import httpx

from tests.reliability.conftest import AUTH, SMALL
from tests.reliability.server import Server
from tests.service.conftest import sphere_grasp, sphere_ply


def retrieve_count(metrics: str) -> float:
    """``graspdb_http_requests_total`` of the successful POST /retrieve requests."""
    total = 0.0
    for line in metrics.splitlines():
        if line.startswith("graspdb_http_requests_total{") and 'route="/retrieve"' in line \
                and 'status="200"' in line and 'method="POST"' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_two_api_processes_share_demos_and_jobs(tmp_path) -> None:
    server = Server(tmp_path, SMALL, args=("--workers", "2")).start()
    try:
        with server.client(headers=AUTH) as c:
            r = c.post("/demos", files={"mesh": ("s.ply", sphere_ply(0.05))},
                       data={"grasps": __import__("json").dumps([sphere_grasp()]),
                             "name": "ball", "category": "ball"})
            assert r.status_code == 201, r.text
            demo_id = r.json()["id"]
        for _ in range(16):  # a fresh connection each time
            r = httpx.post(server.base + "/retrieve", headers={**AUTH, "Connection": "close"},
                           files={"mesh": ("q.ply", sphere_ply(0.04))}, timeout=60)
            assert r.status_code == 200, r.text
            assert r.json()["count"] == 1
            assert [x["demo_id"] for x in r.json()["candidates"]] == [demo_id]
        r = httpx.post(server.base + "/adapt", headers=AUTH, timeout=60,
                       files={"mesh": ("n.ply", sphere_ply(0.045))},
                       data={"wait": "false", "demo_id": str(demo_id)})
        assert r.status_code == 202, r.text
        job = r.headers["location"]
        deadline, seen = time.monotonic() + 120, []
        while time.monotonic() < deadline:
            j = httpx.get(server.base + job, headers={**AUTH, "Connection": "close"}, timeout=30)
            assert j.status_code == 200, j.text  # every process knows the job
            seen.append(j.json()["status"])
            if seen[-1] not in ("queued", "running"):
                break
            time.sleep(0.05)
        assert seen[-1] == "succeeded", seen
        assert "error" not in seen
        pids = set()
        for _ in range(6):  # each scrape reaches one process and reports both
            m = httpx.get(server.base + "/metrics", headers={**AUTH, "Connection": "close"},
                          timeout=30)
            assert m.status_code == 200
            text = m.text
            assert retrieve_count(text) == 16.0, text[:2000]
            pids |= set(re.findall(r'graspdb_pool_workers\{pid="(\d+)"\}', text))
        assert pids, "the pool gauges name the scraped process"
    finally:
        server.stop()
    assert server.proc is not None and "Traceback" not in server.log()
