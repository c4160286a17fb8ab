"""The worker pool's bounds (issue 14, phase 2): limits count from the start of the work, the
queue has its own bound, a time-out fails only its own task, a per-worker memory limit."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest

from service.jobs import pool as pool_module
from service.jobs.pool import WorkerPool
from service.problems import Problem


def _sleep(seconds: float, mark: str = "") -> str:
    time.sleep(seconds)
    if mark:
        Path(mark).write_text("ran")
    return f"slept {seconds}"


def _stuck(seconds: float) -> str:
    """Like native code that never returns to the interpreter: the timer cannot interrupt it."""
    import signal

    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
    time.sleep(seconds)
    return "woke up"


def _allocate(mib: int) -> int:
    return len(bytearray(mib * 1024 * 1024))


def _in_thread(pool: WorkerPool, fn: Any, timeout: float, **kwargs: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            with pool.reserve():
                out["result"] = pool.run_sync(fn, timeout=timeout, **kwargs)
        except Problem as exc:
            out["problem"] = exc

    out["thread"] = threading.Thread(target=run)
    out["thread"].start()
    return out


def _wait_started(pool: WorkerPool, n: int = 1, task: Any = None) -> None:
    """Until ``n`` tasks of the pool have started (a worker announced them)."""
    end = time.monotonic() + 30
    while sum(ev.is_set() for ev, _ in list(pool._starts.values())) < n:  # noqa: SLF001
        assert time.monotonic() < end, f"no task started {pool._starts} {task}"  # noqa: SLF001
        time.sleep(0.01)


@pytest.fixture
def short_grace(monkeypatch):
    monkeypatch.setattr(pool_module, "GRACE_SECONDS", 0.2)


def test_waiting_for_a_worker_does_not_count_against_the_time_limit(short_grace):
    pool = WorkerPool(1, 2, queue_timeout=30.0)
    try:
        pool.warm()
        long = _in_thread(pool, _sleep, 5.0, seconds=1.5)
        _wait_started(pool, task=long)
        short = _in_thread(pool, _sleep, 0.5, seconds=0.01)  # waits ~1.2 s > 0.5 + 0.2 s
        for t in (long, short):
            t["thread"].join(30)
        assert long.get("result") == "slept 1.5", long
        assert short.get("result") == "slept 0.01", short
    finally:
        pool.close()


def test_the_queue_wait_has_its_own_bound_and_the_task_never_runs(tmp_path, short_grace):
    pool = WorkerPool(1, 2, queue_timeout=2.0, retry_after=7)
    mark = tmp_path / "ran"
    try:
        pool.warm()
        long = _in_thread(pool, _sleep, 10.0, seconds=4.5)
        _wait_started(pool, task=long)
        queued = _in_thread(pool, _sleep, 5.0, seconds=0.01, mark=str(mark))
        queued["thread"].join(30)
        problem = queued.get("problem")
        assert problem is not None and problem.kind == "overloaded", queued
        assert problem.headers["Retry-After"] == "7" and "GRASPDB_QUEUE_TIMEOUT" in str(problem)
        long["thread"].join(30)
        assert long.get("result") == "slept 4.5"
        with pool.reserve():  # the worker reached the expired task after the long one
            pool.run_sync(_sleep, timeout=5.0, seconds=0.01)
        assert not mark.exists()
    finally:
        pool.close()


def test_a_stuck_task_times_out_alone_its_neighbour_finishes(short_grace):
    pool = WorkerPool(2, 2, queue_timeout=30.0)
    try:
        pool.warm()
        neighbour = _in_thread(pool, _sleep, 20.0, seconds=1.0)
        _wait_started(pool, task=neighbour)
        stuck = _in_thread(pool, _stuck, 0.3, seconds=30.0)
        for t in (stuck, neighbour):
            t["thread"].join(60)
        assert stuck.get("problem") is not None and stuck["problem"].kind == "timeout", stuck
        assert neighbour.get("result") == "slept 1.0", neighbour
    finally:
        pool.close()


def _sleep_logged(seconds: float, log: str) -> int:
    """Sleep, appending this worker's pid to ``log`` when starting and when done."""
    import os

    with open(log, "a") as f:
        f.write(f"start {os.getpid()}\n")
    time.sleep(seconds)
    with open(log, "a") as f:
        f.write(f"done {os.getpid()}\n")
    return os.getpid()


def test_killing_a_stuck_worker_leaves_the_other_workers_tasks_alone(tmp_path, short_grace):
    """One task's kill affects only that task: the task running beside it is neither
    interrupted nor run again (same worker, started once), and a task queued meanwhile runs
    on the replacement worker."""
    pool = WorkerPool(2, 2, queue_timeout=30.0)
    log = tmp_path / "neighbour.log"
    try:
        pool.warm()
        neighbour = _in_thread(pool, _sleep_logged, 30.0, seconds=3.0, log=str(log))
        _wait_started(pool, task=neighbour)
        lanes_before = [lane.executor for lane in pool._lanes]  # noqa: SLF001
        stuck = _in_thread(pool, _stuck, 0.3, seconds=30.0)
        stuck["thread"].join(60)
        assert stuck.get("problem") is not None and stuck["problem"].kind == "timeout", stuck
        queued = _in_thread(pool, _sleep, 30.0, seconds=0.01)
        for t in (neighbour, queued):
            t["thread"].join(60)
        pid = neighbour.get("result")
        assert isinstance(pid, int), neighbour
        assert log.read_text().split("\n")[:-1] == [f"start {pid}", f"done {pid}"]
        assert queued.get("result") == "slept 0.01", queued
        lanes_after = [lane.executor for lane in pool._lanes]  # noqa: SLF001
        replaced = [a is not b for a, b in zip(lanes_before, lanes_after, strict=True)]
        assert replaced.count(True) == 1  # only the stuck task's lane
    finally:
        pool.close()


def test_a_worker_over_its_memory_limit_fails_its_task_with_a_problem():
    pool = WorkerPool(1, 0, memory_mb=2048)
    try:
        with pool.reserve(), pytest.raises(Problem) as info:
            pool.run_sync(_allocate, timeout=30.0, mib=4096)
        assert info.value.kind == "memory-limit" and info.value.status == 422
        assert "2048 MiB" in str(info.value) and "GRASPDB_WORKER_MEMORY" in str(info.value)
        with pool.reserve():  # the same worker goes on
            assert pool.run_sync(_allocate, timeout=30.0, mib=16) == 16 * 1024 * 1024
    finally:
        pool.close()


def test_a_memory_error_outside_the_pool_is_the_memory_limit_problem():
    """A Celery worker runs the task in its own process (under the same RLIMIT_AS)."""
    from service.jobs.runner import outcome_of
    from service.jobs.status import JobStatus

    status, problem = outcome_of(MemoryError(), "a" * 32)
    assert status == JobStatus.ERROR and problem.kind == "memory-limit"
    assert problem.instance == "/adaptations/" + "a" * 32


def _niceness() -> int:
    import os

    return os.nice(0)


def test_the_workers_run_at_the_niceness_asked_for():
    """GRASPDB_POOL_NICE: the compute pool's workers yield the CPU to the API process and the
    writes' lane; a pool without it runs at the parent's priority."""
    import os

    here = os.nice(0)
    for added in (0, 3):
        pool = WorkerPool(1, 0, nice=added)
        try:
            with pool.reserve():
                assert pool.run_sync(_niceness, timeout=30.0) == min(19, here + added)
        finally:
            pool.close()
