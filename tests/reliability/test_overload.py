"""More concurrent work than the pool admits, and work past the time limit, on a real server."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from tests.conftest import wait_until
from tests.reliability.conftest import AUTH, PEAK_RSS_BOUND, SMALL
from tests.reliability.corpus import grasp
from tests.reliability.server import Server
from tests.reliability.writes import demo_mesh, post_demo, query_mesh


@pytest.fixture(scope="module")
def small_pool(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, int]]:
    """One worker and one waiting task: capacity 2."""
    s = Server(tmp_path_factory.mktemp("overload"), {**SMALL, "GRASPDB_QUEUE_SIZE": "1"}).start()
    s.start_sampling()
    try:
        with s.client(headers=AUTH) as c:
            r = post_demo(c, 0, "base")
            assert r.status_code == 201, r.text
        yield s, r.json()["id"]
    finally:
        s.stop()


def _adapt(base: str, demo_id: int, a: int, wait: bool) -> httpx.Response:
    return httpx.post(base + "/adapt", files={"mesh": ("q.ply", query_mesh(a))},
                      data={"demo_id": str(demo_id), "wait": str(wait).lower()}, timeout=120)


def test_more_concurrent_adapts_than_the_pool_holds_get_503_with_retry_after(small_pool):
    server, demo_id = small_pool
    with ThreadPoolExecutor(6) as ex:
        answers = list(ex.map(lambda a: _adapt(server.base, demo_id, a, True), range(6)))
    statuses = Counter(r.status_code for r in answers)
    assert set(statuses) <= {200, 503}, statuses
    assert statuses[503] >= 1 and statuses[200] >= 1
    for r in answers:
        if r.status_code == 503:
            assert r.headers["content-type"].startswith("application/problem+json")
            assert int(r.headers["retry-after"]) >= 1
    assert server.peak_rss < PEAK_RSS_BOUND
    assert httpx.get(server.base + "/readyz").status_code == 200


def test_accepted_jobs_complete_and_the_rest_are_refused(small_pool):
    server, demo_id = small_pool
    answers = [_adapt(server.base, demo_id, a, False) for a in range(4)]
    statuses = Counter(r.status_code for r in answers)
    assert set(statuses) <= {202, 503} and statuses[202] >= 1, statuses
    pending = [r.headers["location"] for r in answers if r.status_code == 202]
    finished = {}

    def all_finished() -> bool:
        for loc in list(pending):
            job = httpx.get(server.base + loc).json()
            if job["status"] not in ("queued", "running"):
                finished[loc] = job["status"]
                pending.remove(loc)
        return not pending

    wait_until(all_finished, "every accepted job to finish", interval=0.3)
    assert set(finished.values()) <= {"succeeded", "failed"}, finished


def test_a_request_past_the_time_limit_is_stopped_and_the_service_recovers(small_pool):
    server, _ = small_pool
    mesh = demo_mesh(3, subdivisions=3)
    slow = json.dumps(grasp(scale=1.0003, n=16))  # epsilon_Linf of 16 contacts: far past 4 s
    try:  # the event is the service's answer; 300 s only bounds a hung service
        r = httpx.post(server.base + "/quality", files={"mesh": ("s.ply", mesh)},
                       data={"grasp": slow, "linf": "true"}, timeout=300)
    except httpx.TimeoutException:
        pytest.fail("no answer within 300 s: the 4 s CPU limit did not stop the request")
    # a 504 timeout problem (not a 200 after a long wait) says the limit stopped the work
    assert r.status_code == 504, r.text
    assert r.json()["type"].endswith("/timeout")
    assert httpx.get(server.base + "/livez").status_code == 200
    ok = httpx.post(server.base + "/quality", files={"mesh": ("s.ply", mesh)},
                    data={"grasp": json.dumps(grasp(scale=1.0003, n=3))}, timeout=60)
    assert ok.status_code == 200, ok.text
    assert ok.json()["force_closure"] is True
