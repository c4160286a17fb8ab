"""Several processes on one database: demos another process stores, jobs of live siblings.

``graspdb serve --workers N`` runs N API processes, and ``graspdb demo add --db`` writes to the
database behind a running server; each process's in-memory descriptor index, start-up
clean-up and job progress must not assume it is alone.
"""

from __future__ import annotations

import subprocess
import sys
from datetime import UTC, datetime

from typer.testing import CliRunner

from service.cli import app as cli
from service.jobs import process
from service.storage import repository as repo
from service.storage.models import Adaptation, AdaptationMesh
from tests.service.conftest import REPO, sphere_ply

BALL = str(REPO / "examples" / "ball.ply")
GRASP = str(REPO / "examples" / "ball.grasp.json")


def _retrieve(client):
    r = client.post("/retrieve", files={"mesh": ("q.ply", sphere_ply(0.04))}, data={"k": "5"})
    assert r.status_code == 200, r.text
    return r.json()


def test_demos_another_process_stores_or_deletes_are_seen_by_retrieval(client) -> None:
    url = client.app.state.graspdb.settings.database_url
    assert _retrieve(client)["count"] == 0
    added = CliRunner().invoke(cli, ["demo", "add", BALL, GRASP, "--db", url, "--json"])
    assert added.exit_code == 0, added.output
    demo_id = __import__("json").loads(added.stdout)["id"]
    found = _retrieve(client)  # the server's index never saw this insert happen
    assert found["count"] == 1 and [c["demo_id"] for c in found["candidates"]] == [demo_id]
    gone = CliRunner().invoke(cli, ["demo", "delete", str(demo_id), "--db", url])
    assert gone.exit_code == 0, gone.output
    after = _retrieve(client)
    assert after["count"] == 0 and after["candidates"] == []


def test_own_and_dead_processes_are_gone_live_siblings_and_other_hosts_are_not() -> None:
    assert process.is_gone(None) and process.is_gone("") and process.is_gone("garbage")
    assert process.is_gone(process.identity())  # our pid: a predecessor's (restarted container)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        sibling = process.identity(child.pid)
        assert not process.is_gone(sibling)
        host, pid, start = sibling.rsplit(":", 2)
        if start != "0":  # with /proc: a reused pid (another start time) is another process
            assert process.is_gone(f"{host}:{pid}:{int(start) + 1}")
        assert not process.is_gone(f"another-host.example:{pid}:{start}")
    finally:
        child.kill()
        child.wait()
    assert process.is_gone(sibling)


def test_startup_cleanup_leaves_the_jobs_of_live_siblings(client) -> None:
    runtime = client.app.state.graspdb
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        owners = {"a" * 32: process.identity(child.pid),  # a live sibling's job
                  "b" * 32: None,  # no owner recorded
                  "c" * 32: "this-host-is-not-here.example:1:1"}  # another host's
        with runtime.db.write_session() as s:
            for job, owner in owners.items():
                s.add(Adaptation(id=job, status="running", mesh_format="ply",
                                 mesh=AdaptationMesh(data=b"x"),
                                 options={}, created_at=datetime.now(UTC), owner=owner))
        with runtime.db.write_session() as s:
            n = repo.interrupt_unfinished(s, error={"detail": "restarted"},
                                          is_gone=process.is_gone)
        assert n == 1
        with runtime.db.read_session() as s:
            status = {a.id: a.status for a in s.query(Adaptation)}
        assert status == {"a" * 32: "running", "b" * 32: "error", "c" * 32: "running"}
    finally:
        child.kill()
        child.wait()


def test_pool_progress_is_written_to_the_job_row(client) -> None:
    runtime = client.app.state.graspdb
    job = "d" * 32
    with runtime.db.write_session() as s:
        s.add(Adaptation(id=job, status="running", mesh_format="ply",
                         mesh=AdaptationMesh(data=b"x"),
                         options={}, created_at=datetime.now(UTC), owner=process.identity()))
    assert runtime.pool.on_progress is not None  # wired at start-up (no broker)
    runtime.pool.on_progress((job, "correspond", 0.4))
    r = client.get(f"/jobs/{job}")
    assert r.status_code == 200
    with runtime.db.read_session() as s:
        row = s.get(Adaptation, job)
        assert (row.stage, row.progress) == ("correspond", 0.4)  # what another process reads
