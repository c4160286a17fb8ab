"""A worker process that dies between tasks must not turn the next request into a 500."""

from __future__ import annotations

import json
import os
import signal
import time

from tests.service.conftest import BALL_GRASP, BALL_PLY


def _quality(client):
    return client.post("/quality", files={"mesh": ("b.ply", BALL_PLY)},
                       data={"grasp": json.dumps(BALL_GRASP)})


def test_worker_killed_while_idle_is_replaced_and_the_request_served(client):
    pool = client.app.state.graspdb.pool
    assert _quality(client).status_code == 200
    processes = list(pool._executor._processes.values())  # noqa: SLF001
    assert processes
    for p in processes:
        os.kill(p.pid, signal.SIGKILL)
    for p in processes:
        p.join(timeout=10)
    deadline = time.monotonic() + 10  # the executor notices the death and marks itself broken
    while not pool._executor._broken and time.monotonic() < deadline:  # noqa: SLF001
        time.sleep(0.05)
    assert pool._executor._broken  # noqa: SLF001
    r = _quality(client)  # was a 500: submit() raised BrokenProcessPool outside the handler
    assert r.status_code == 200, r.text
    assert _quality(client).status_code == 200
