"""What ``graspdb serve`` tells its user: "starting" first, the migration and the seeding
logged, "serving on" once it answers; a busy port is one line and exit 2 at once; console logs
without terminal colour codes (JSON when not on a terminal, readable text when asked); and a
job's progress never goes backwards."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import time

import pytest

from service.api.observability import JsonFormatter, TextFormatter, uvicorn_log_config
from tests.reliability.server import Server
from tests.service.conftest import REPO

pytestmark = [pytest.mark.sqlite, pytest.mark.slow]

STAGES = {"queued": 0, "retrieve": 1, "load": 2, "features": 3, "correspond": 4, "adapt": 4,
          "done": 5}
"""An adaptation job's stages in order (each candidate tried is corresponded then adapted: the
pipeline's fallback alternates those two, its fraction still grows)."""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("serve-feedback")
    seed = root / "seed"
    shutil.copytree(REPO / "seed_data" / "library" / "mug", seed / "mug")
    srv = Server(root / "data", env={"GRASPDB_SEED_DIR": str(seed), "GRASPDB_DEMO_SAMPLES": "20"})
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


def test_startup_messages_come_in_order_and_logs_carry_no_colour_codes(server: Server) -> None:
    log = server.log()
    starting = log.index("graspdb: starting http://127.0.0.1:")
    migrating = log.index("migrating the database")
    seeding = log.index("seeding 3 demos from")
    seeded = log.index("seeded 3 demos")
    serving = log.index(f"graspdb: serving on {server.base}")
    assert starting < migrating < seeding < seeded < serving
    assert "\x1b[" not in log and "color_message" not in log
    records = [json.loads(line) for line in log.splitlines() if line.startswith("{")]
    assert records and all({"ts", "level", "logger", "msg"} <= set(r) for r in records)


def test_a_busy_port_is_one_line_and_exit_2_before_any_startup(server: Server,
                                                               tmp_path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO), "GRASPDB_PORT": str(server.port),
           "GRASPDB_HOST": "127.0.0.1", "GRASPDB_DATA_DIR": str(tmp_path / "other"),
           "GRASPDB_SEED_DIR": str(REPO / "seed_data" / "library")}
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "service.cli", "serve"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("graspdb: error: port ")
    assert "already in use" in lines[0] and "--port" in lines[0]
    assert not (tmp_path / "other").exists()  # nothing migrated, nothing seeded
    assert time.monotonic() - t0 < 120  # bounded; the real check is the untouched data dir


def test_job_progress_is_monotone_by_stage(server: Server) -> None:
    new = (REPO / "seed_data" / "library" / "mug").glob("*.ply")
    mesh = next(iter(sorted(new))).read_bytes()
    seen: list[tuple[str, str, float]] = []
    with server.client() as c:
        r = c.post("/adapt", files={"mesh": ("new.ply", mesh)}, data={"wait": "false", "k": "2"})
        assert r.status_code == 202, r.text
        job = r.json()["id"]
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            j = c.get(f"/jobs/{job}").json()
            seen.append((j["status"], j["stage"], j["progress"]))
            if j["status"] not in ("queued", "running"):
                break
            time.sleep(0.05)
    assert seen[-1][0] in ("succeeded", "failed") and seen[-1][1:] == ("done", 1.0), seen
    progress = [p for _, _, p in seen]
    assert progress == sorted(progress), seen  # never backwards
    order = [STAGES.get(s) for _, s, _ in seen]
    assert None not in order, f"a stage outside {STAGES}: {seen}"
    assert order == sorted(order), seen  # stages never go back either


def test_text_log_lines_are_readable_and_redacted() -> None:
    record = logging.makeLogRecord({
        "name": "graspdb.access", "levelname": "INFO", "levelno": 20,
        "msg": "GET /demos 200 key=%s", "args": ("s3cret-key",), "route": "/demos",
        "color_message": "\x1b[1mGET\x1b[0m"})
    line = TextFormatter(keys=["s3cret-key"]).format(record)
    assert "info    graspdb.access: GET /demos 200 key=***" in line and "route=/demos" in line
    assert "\x1b" not in line and "color_message" not in line and "\n" not in line
    body = json.loads(JsonFormatter().format(record))
    assert "color_message" not in body and body["route"] == "/demos"
    config = uvicorn_log_config("info", ["k"], "text")
    assert config["handlers"]["default"]["formatter"] == "text"
    with pytest.raises(ValueError):
        uvicorn_log_config("info", [], "yaml")
