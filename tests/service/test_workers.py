"""The bounded process pool: time limits (504) and overload refusals (503 + Retry-After)."""

from __future__ import annotations

import json

import pytest

from service.jobs.pool import WorkerPool
from tests.service.conftest import BALL_GRASP, BALL_PLY, assert_problem, configure, post_demo


def _quality(client):
    return client.post("/quality", files={"mesh": ("b.ply", BALL_PLY)},
                       data={"grasp": json.dumps(BALL_GRASP)})


def test_time_limit_is_504_and_the_worker_is_free_again(client):
    configure(client, cpu_timeout=0.001)
    body = assert_problem(_quality(client), 504, "timeout")
    assert "0.001 s" in body["detail"]
    assert_problem(post_demo(client), 504, "timeout")
    assert client.get("/demos").json()["count"] == 0  # nothing stored half-way
    configure(client, cpu_timeout=30.0)
    assert _quality(client).status_code == 200


def test_full_pool_refuses_with_503_and_retry_after(client):
    pool = client.app.state.graspdb.pool
    held = []
    try:
        while True:
            held.append(pool.reserve())
    except Exception as exc:  # the Problem raised once capacity is used up
        assert "busy" in str(exc)
    assert len(held) == pool.capacity
    r = _quality(client)
    assert_problem(r, 503, "overloaded")
    assert int(r.headers["retry-after"]) >= 1
    # demo writes have their own lane: a full compute pool does not hold them up ...
    assert post_demo(client).status_code == 201
    writes = client.app.state.graspdb.write_pool
    assert writes is not None and writes is not pool
    held_writes = []
    try:
        while True:
            held_writes.append(writes.reserve())
    except Exception as exc:
        assert "busy" in str(exc)
    # ... which has its own bound (503 with Retry-After), leaving the compute pool alone
    r = post_demo(client, name="second")
    assert_problem(r, 503, "overloaded")
    assert int(r.headers["retry-after"]) >= 1
    for slot in held + held_writes:
        slot.release()
    assert _quality(client).status_code == 200


def test_pool_validates_its_size():
    with pytest.raises(ValueError, match="pool size"):
        WorkerPool(0, 1)


def _swallows_the_first_timeout(seconds: float) -> str:
    """Like library code with ``except BaseException: pass`` around a slow step."""
    import time

    swallowed = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            time.sleep(0.01)
        except BaseException:  # noqa: BLE001  (what trimesh does in places)
            swallowed += 1
            if swallowed == 1:
                continue
            raise
    return f"ran to the end ({swallowed} timeouts swallowed)"


def test_time_limit_holds_when_library_code_swallows_one_timeout():
    from service.problems import Problem

    pool = WorkerPool(1, 1)
    try:
        with pool.reserve(), pytest.raises(Problem, match="longer than 0.2 s"):
            pool.run_sync(_swallows_the_first_timeout, seconds=3.0, timeout=0.2)
        with pool.reserve():  # the worker is free again
            assert pool.run_sync(_swallows_the_first_timeout, seconds=0.05, timeout=5.0).startswith(
                "ran to the end")
    finally:
        pool.close()


def test_one_breakage_seen_by_several_job_threads_replaces_the_pool_once():
    """Jobs wait for the pool from several threads; each may see the same broken executor."""
    pool = WorkerPool(1, 0)
    try:
        broken = pool._executor  # noqa: SLF001
        pool._replace(broken)  # noqa: SLF001  (the first thread to notice)
        fresh = pool._executor  # noqa: SLF001
        assert fresh is not broken
        pool._replace(broken)  # noqa: SLF001  (a second thread, same breakage)
        assert pool._executor is fresh  # noqa: SLF001
        with pool.reserve():
            assert pool.run_sync(_swallows_the_first_timeout, seconds=0.01, timeout=5.0)
    finally:
        pool.close()
