"""Adaptation jobs on Celery workers with the real Redis (tests.scale.conftest.redis_url).

Workers are real ``graspdb worker`` processes (``python -m service.cli worker``) sharing one
queue and one database with the API under test.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.jobs import store
from service.jobs.status import FINISHED as FINISHED_STATUSES
from service.jobs.status import JobStatus
from service.settings import Settings
from service.storage import migrate
from service.storage.db import Database
from service.storage.models import Adaptation, AdaptationMesh
from tests.conftest import BACKEND_PARAMS
from tests.scale.conftest import reset_schema
from tests.service.conftest import make_settings, post_demo, sphere_grasp, sphere_ply

REPO = Path(__file__).resolve().parents[2]
FINISHED = tuple(sorted(s.value for s in FINISHED_STATUSES))


class Worker:
    """One ``graspdb worker --concurrency 1`` process and its log."""

    def __init__(self, name: str, env: dict[str, str], log: Path) -> None:
        self.name, self.log = name, log
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "worker", "--concurrency", "1",
             "--hostname", f"{name}@%h", "--log-level", "INFO"],
            env=env, cwd=REPO, stdout=log.open("w"), stderr=subprocess.STDOUT,
            start_new_session=True)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_ready(self, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if " ready." in self.text():
                return
            if self.proc.poll() is not None:
                raise AssertionError(f"worker {self.name} exited:\n{self.text()[-2000:]}")
            time.sleep(0.1)
        raise AssertionError(f"worker {self.name} not ready:\n{self.text()[-2000:]}")

    def children(self) -> list[int]:
        out = []
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    stat = (d / "stat").read_text()
                except OSError:
                    continue
                if int(stat.rsplit(")", 1)[1].split()[1]) == self.proc.pid:
                    out.append(int(d.name))
        return out

    def received(self) -> int:
        return sum(1 for line in self.text().splitlines()  # one "received" line per delivery
                   if "Task graspdb.adapt[" in line and line.endswith("] received"))

    def kill_child(self) -> None:
        for pid in self.children():
            os.kill(pid, signal.SIGKILL)

    def kill_all(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill_all()
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)  # no orphaned pool child
        except ProcessLookupError:
            pass


@pytest.fixture(params=BACKEND_PARAMS)
def backend_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "postgresql":
        url: str = request.getfixturevalue("pg_url")
        reset_schema(url)
        return url
    return f"sqlite:///{(tmp_path / 'jobs.sqlite3').as_posix()}"


@pytest.fixture
def stack(backend_url: str, redis_url: str, queue_name: str, tmp_path: Path
          ) -> Iterator[dict[str, Any]]:
    """Settings, the workers' environment and a worker factory (workers stopped afterwards)."""
    overrides: dict[str, Any] = {"database_url": backend_url, "broker_url": redis_url,
                                 "broker_queue": queue_name, "adapt_timeout": 30.0,
                                 "cpu_timeout": 20.0, "visibility_timeout": 120.0}
    settings = make_settings(tmp_path, **overrides)
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPDB_")}
    env.update({"PYTHONPATH": str(REPO), "GRASPDB_SEED_DIR": "",
                **{f"GRASPDB_{k.upper()}": str(v) for k, v in overrides.items()}})
    started: list[Worker] = []

    def start(name: str, **extra: Any) -> Worker:
        w = Worker(name, {**env, **{f"GRASPDB_{k.upper()}": str(v) for k, v in extra.items()}},
                   tmp_path / f"{name}.log")
        started.append(w)
        return w

    yield {"settings": settings, "start": start}
    for w in started:
        w.stop()


def seed(client: TestClient) -> None:
    for r in (0.05, 0.08):
        assert post_demo(client, mesh=sphere_ply(r, 3), grasps=[sphere_grasp(r)], name=f"s{r}",
                         category="ball").status_code == 201


def submit(client: TestClient, mesh: bytes, **form: str) -> str:
    r = client.post("/adapt", files={"mesh": ("new.ply", mesh)}, data={"wait": "false", **form})
    assert r.status_code == 202, r.text
    assert r.headers["location"] == f"/jobs/{r.json()['id']}"
    return str(r.json()["id"])


def poll(client: TestClient, job: str, until: tuple[str, ...] = FINISHED,
         timeout: float = 60.0, step: float = 0.1) -> dict[str, Any]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        body: dict[str, Any] = client.get(f"/jobs/{job}").json()
        if body["status"] in until:
            return body
        time.sleep(step)
    raise AssertionError(f"job {job} still {body['status']} after {timeout} s")


def row(settings: Settings, job: str) -> Adaptation:
    db = Database(settings.database_url)
    try:
        with db.read_session() as s:
            found = s.get(Adaptation, job)
            assert found is not None
            return found
    finally:
        db.dispose()


@pytest.mark.slow  # two worker processes start (~5 s on a loaded machine) and run 8 jobs
def test_two_workers_share_one_queue(stack: dict[str, Any]) -> None:
    settings = stack["settings"]
    with TestClient(create_app(settings)) as client:
        assert client.app.state.graspdb.broker is not None  # type: ignore[attr-defined]
        seed(client)
        workers = [stack["start"]("w1"), stack["start"]("w2")]
        for w in workers:
            w.wait_ready()
        jobs = [submit(client, sphere_ply(0.05 + 0.004 * i, 3)) for i in range(6)]
        done = [poll(client, j) for j in jobs]
        assert [d["status"] for d in done] == ["succeeded"] * 6
        for j in jobs:
            stored = client.get(f"/adaptations/{j}").json()
            assert stored["success"] is True and stored["demo_id"] is not None
            assert len(stored["result"]["grasp"]["contacts"]) == 3
        assert all(w.received() >= 1 for w in workers), [w.received() for w in workers]
        assert sum(w.received() for w in workers) == 6  # each job delivered exactly once
        # wait=true answers with the stored result, computed by a worker
        r = client.post("/adapt", files={"mesh": ("new.ply", sphere_ply(0.062, 3))})
        assert r.status_code == 200, r.text
        assert r.json()["status"] == "succeeded"
        assert r.headers["location"] == f"/adaptations/{r.json()['id']}"
        # an error inside the job is the same problem document as in-process
        r = client.post("/adapt", files={"mesh": ("new.ply", sphere_ply(0.05, 3))},
                        data={"category": "nothing-here"})
        assert r.status_code == 409 and r.json()["type"].endswith("/no-demos")


def test_job_survives_an_api_restart(stack: dict[str, Any]) -> None:
    settings = stack["settings"]
    with TestClient(create_app(settings)) as client:
        seed(client)
        job = submit(client, sphere_ply(0.06, 3))  # no worker yet: it waits in Redis
    with TestClient(create_app(settings)) as client:  # a restarted (or another) API node
        assert client.get(f"/jobs/{job}").json()["status"] == "queued"
        stack["start"]("w1").wait_ready()
        assert poll(client, job)["status"] == "succeeded"


@pytest.mark.slow
@pytest.mark.parametrize("backend_url", ["sqlite"], indirect=True)
def test_killed_worker_child_is_retried(stack: dict[str, Any]) -> None:
    settings = stack["settings"]
    with TestClient(create_app(settings)) as client:
        seed(client)
        w = stack["start"]("w1")
        w.wait_ready()
        job = submit(client, sphere_ply(0.06, 5))  # 10k vertices: seconds of work
        poll(client, job, until=("running", *FINISHED), step=0.02)
        w.kill_child()
        body = poll(client, job, timeout=90)
        assert body["status"] == "succeeded"
        assert row(settings, job).attempts == 2
        assert w.received() == 2


@pytest.mark.parametrize("backend_url", ["sqlite"], indirect=True)
def test_job_whose_worker_dies_every_time_ends_in_error(stack: dict[str, Any]) -> None:
    settings = stack["settings"]
    with TestClient(create_app(settings)) as client:
        seed(client)
        w = stack["start"]("w1", task_retries=1)
        w.wait_ready()
        job = submit(client, sphere_ply(0.06, 5))
        for attempt in (1, 2):
            poll(client, job, until=("running", *FINISHED), step=0.02)
            assert row(settings, job).attempts == attempt
            w.kill_child()
            end = time.monotonic() + 30
            while row(settings, job).attempts == attempt and time.monotonic() < end:
                time.sleep(0.05)
        body = poll(client, job, timeout=30)
        assert body["status"] == "error"
        stored = client.get(f"/adaptations/{job}").json()
        assert "died during each of 2 attempts" in stored["error"]["detail"]
        assert row(settings, job).attempts == 3  # the third delivery recorded and refused it


@pytest.mark.slow
@pytest.mark.parametrize("backend_url", ["sqlite"], indirect=True)
def test_whole_worker_killed_another_takes_over(stack: dict[str, Any]) -> None:
    # the short limits are the workers' (cpu_timeout covers the query's descriptor and retrieval
    # features, ~1.5 s at load 14); the API keeps its own cpu_timeout for preparing the seeded
    # demos in its pool, which a loaded machine can take longer than that to do
    settings = stack["settings"].model_copy(update={"visibility_timeout": 22.0,
                                                    "adapt_timeout": 5.0})
    extra = {"visibility_timeout": 22.0, "adapt_timeout": 5.0, "cpu_timeout": 4.0}
    with TestClient(create_app(settings)) as client:
        seed(client)
        w1 = stack["start"]("w1", **extra)
        w1.wait_ready()
        job = submit(client, sphere_ply(0.06, 5))
        poll(client, job, until=("running", *FINISHED), step=0.02)
        w1.kill_all()  # main process and pool child: the message stays unacknowledged
        w2 = stack["start"]("w2", **extra)
        w2.wait_ready()
        body = poll(client, job, timeout=60)
        assert body["status"] == "succeeded"
        assert row(settings, job).attempts == 2 and w2.received() == 1


def test_lost_message_is_marked_when_read(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, job_deadline=70.0, adapt_timeout=20.0, cpu_timeout=10.0)
    db = Database(settings.database_url)
    migrate.upgrade(db.engine)
    with db.write_session() as s:
        for job, age in (("a" * 32, 120), ("b" * 32, 10)):
            s.add(Adaptation(id=job, status="queued", mesh_format="ply",
                             mesh=AdaptationMesh(data=b""),
                             options={}, created_at=datetime.now(UTC) - timedelta(seconds=age)))
    with db.read_session() as s:
        old, new = s.get(Adaptation, "a" * 32), s.get(Adaptation, "b" * 32)
    assert store.expire_if_lost(settings, db, old).status == "error"
    assert store.expire_if_lost(settings, db, new).status == "queued"
    with db.read_session() as s:
        stored = s.get(Adaptation, "a" * 32)
        assert stored.status == "error" and "lost" in stored.error["detail"]
    db.dispose()


def test_visibility_and_deadline_must_exceed_the_longest_job(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="job_deadline"):
        make_settings(tmp_path, adapt_timeout=100.0, cpu_timeout=10.0, job_deadline=100.0)
    with pytest.raises(ValueError, match="visibility_timeout"):
        make_settings(tmp_path, broker_url="redis://127.0.0.1:6379/15", adapt_timeout=100.0,
                      cpu_timeout=10.0, visibility_timeout=100.0)
    # an adaptation with simulate_rank=N and simulate=N: the query, the adaptation with its
    # ranking trials, the mesh facts and the trials
    with pytest.raises(ValueError, match="visibility_timeout"):
        make_settings(tmp_path, broker_url="redis://127.0.0.1:6379/15", adapt_timeout=100.0,
                      cpu_timeout=10.0, visibility_timeout=140.0)
    ok = make_settings(tmp_path, broker_url="redis://127.0.0.1:6379/15", adapt_timeout=100.0,
                       cpu_timeout=10.0, visibility_timeout=140.5)
    assert ok.longest_job == 140.0
    assert ok.adapt_call_timeout(0) == 100.0 and ok.adapt_call_timeout(4) == 110.0
    from service.jobs.broker import make_celery

    assert make_celery(ok).conf.task_time_limit > ok.longest_job  # the runner's limits first
    with pytest.raises(ValueError, match="job_deadline"):
        make_settings(tmp_path, adapt_timeout=100.0, cpu_timeout=10.0, job_deadline=135.0)
    assert make_settings(tmp_path).broker_url == ""  # no broker: the in-process pool


def test_a_frozen_delivery_that_wakes_up_writes_nothing(tmp_path: Path) -> None:
    """Delivery 1 froze past the visibility timeout and delivery 2 took the job over."""
    settings = make_settings(tmp_path)
    db = Database(settings.database_url)
    migrate.upgrade(db.engine)
    job = "c" * 32
    with db.write_session() as s:
        s.add(Adaptation(id=job, status="queued", mesh_format="ply",
                         mesh=AdaptationMesh(data=b"x"),
                         options={"k": 1}, created_at=datetime.now(UTC)))
    first = store.claim(db, job, max_attempts=3)
    second = store.claim(db, job, max_attempts=3)
    assert first is not None and second is not None
    assert (first.attempt, second.attempt) == (1, 2)

    store.RowProgress(db, 1).put_nowait((job, "correspond", 0.5))
    assert (row(settings, job).stage, row(settings, job).progress) == ("retrieve", 0.0)
    store.RowProgress(db, 2).put_nowait((job, "adapt", 0.7))
    assert (row(settings, job).stage, row(settings, job).progress) == ("adapt", 0.7)

    assert not store.finish(db, job, attempt=1, status=JobStatus.SUCCEEDED, success=True)
    assert row(settings, job).status == "running"  # the stale outcome was dropped
    assert store.finish(db, job, attempt=2, status=JobStatus.FAILED, success=False)
    assert store.finish(db, job, attempt=1, status=JobStatus.SUCCEEDED,
                        success=True) is False  # and stays dropped once finished
    done = row(settings, job)
    assert (done.status, done.success, done.stage) == ("failed", False, "done")
    db.dispose()


def test_simulation_job_runs_on_a_celery_worker(stack: dict[str, Any]) -> None:
    """POST /simulate goes through the same queue and task; the worker dispatches on the row's
    kind, reports ``trial i of N`` into the row and stores the decomposition in the database."""
    import json

    import numpy as np
    import trimesh

    from service.catalog import simulation as sim_catalog

    pytest.importorskip("mujoco")
    settings = stack["settings"]
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 2] = [0, 1, 0], [1, 0, 0]
    pose[:3, 1] = np.cross(pose[:3, 2], pose[:3, 0])
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48).export(file_type="stl")
    with TestClient(create_app(settings)) as client:
        stack["start"]("w1", sim_decomposition="convex_hull").wait_ready()
        r = client.post("/simulate", files={"mesh": ("c.stl", mesh)}, data={
            "grasp": json.dumps({"pose": pose.tolist(), "width": 0.06}),
            "gripper": "franka_hand", "trials": "3", "filmstrip": "false", "wait": "false"})
        assert r.status_code == 202, r.text
        job = r.json()["id"]
        done = poll(client, job, timeout=120.0)
        assert done["status"] == "succeeded" and done["kind"] == "simulate", done
        body = client.get(f"/simulations/{job}").json()
        assert body["result"]["n_trials"] == 3 and body["result"]["successes"] == 3
        assert body["result"]["decomposition"]["method"] == "convex_hull"
        db = Database(settings.database_url)
        try:
            h = body["result"]["decomposition"]["mesh_hash"]
            assert sim_catalog.count_decompositions(db, h) == 1
        finally:
            db.dispose()
