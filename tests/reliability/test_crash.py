"""SIGKILL the server in the middle of a write burst, restart it, and check what survived."""

from __future__ import annotations

import threading
import time

import httpx

from tests.reliability.conftest import AUTH, SMALL
from tests.reliability.server import Server
from tests.reliability.writes import Burst, check_database, pending_job, post_demo, write_burst


def test_sigkill_mid_burst_loses_no_acknowledged_demo(tmp_path):
    server = Server(tmp_path, SMALL).start()
    try:
        with server.client(headers=AUTH) as c:
            base = c.post("/demos", files={"mesh": ("m.ply", b"")}, data={})  # warm-up 422
            assert base.status_code == 422
            base = post_demo(c, 0, "base-demo")
            assert base.status_code == 201, base.text
        burst, stop = Burst(), threading.Event()
        runner = threading.Thread(target=write_burst, kwargs=dict(
            base=server.base, writers=4, per_writer=10, headers=AUTH, adapt_clients=1,
            adapt_demo=base.json()["id"], adapt_wait=False, adapt_max=3, retries=20, stop=stop,
            out=burst, timeout=60))
        runner.start()
        deadline = time.monotonic() + 60
        while len(burst.acked) < 6 and time.monotonic() < deadline and runner.is_alive():
            time.sleep(0.05)
        assert 6 <= len(burst.acked) < 40, "the kill must land in the middle of the burst"
        pending = [pending_job(server.base, base.json()["id"], a) for a in range(3)]
        server.kill()  # SIGKILL to uvicorn and its workers, mid-write, jobs pending
        stop.set()
        runner.join(timeout=90)
        assert not runner.is_alive()
        acked = dict(burst.acked)
        assert burst.bodies_5xx == []
    finally:
        server.stop()

    restarted = Server(tmp_path, SMALL).start()
    try:
        check = check_database(restarted.database, acked)
        assert check.integrity == "ok"
        assert check.missing == [] and check.incomplete == [] and check.duplicates == []
        assert all(n == 0 for n in check.orphans.values()), check.orphans
        assert check.unfinished_jobs == 0
        with httpx.Client(base_url=restarted.base, timeout=30, headers=AUTH) as c:
            assert burst.jobs, "some adaptation jobs were pending at the kill"
            # One worker runs the jobs in turn; the kill follows the last job's 202 at once, far
            # sooner than any job can finish, so that one was pending. Earlier ones may have
            # finished on a fast machine; whatever was left unfinished is failed on restart.
            rows = [c.get(f"/adaptations/{job}").json() for job in pending]
            assert rows[-1]["status"] == "error", rows[-1]
            for row in rows:
                assert row["status"] in ("succeeded", "failed", "timeout", "error"), row
                if row["status"] == "error":
                    assert "restarted" in row["error"]["detail"], row
            for job in burst.jobs:
                j = c.get(f"/jobs/{job}").json()
                assert j["status"] not in ("queued", "running"), j
                row = c.get(f"/adaptations/{job}").json()
                if row["status"] == "error":
                    assert row["error"]["detail"], row
            assert post_demo(c, 999, "after-restart").status_code == 201
            assert c.get("/demos", params={"limit": 1}).json()["count"] == check.demos + 1
    finally:
        restarted.stop()
