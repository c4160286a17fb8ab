"""One real server (uvicorn on a free loopback port, temporary SQLite, no seed) per module.

Small limits keep the hostile inputs cheap: 20,000 faces, 60,000 vertices, 4 MB uploads, a 4 s
CPU time limit; one worker and 16 queued tasks (test_overload starts its own server with a
queue of 1).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.reliability.server import Server

KEY = "test-key-9f8e7d6c5b4a"
AUTH = {"X-API-Key": KEY}
SMALL = {"GRASPDB_MAX_FACES": "20000", "GRASPDB_MAX_VERTICES": "60000",
         "GRASPDB_MAX_UPLOAD_BYTES": "4000000", "GRASPDB_CPU_TIMEOUT": "4",
         "GRASPDB_ADAPT_TIMEOUT": "60", "GRASPDB_POOL_SIZE": "1", "GRASPDB_QUEUE_SIZE": "16",
         "GRASPDB_DEMO_SAMPLES": "20", "GRASPDB_API_KEYS": f"other-key,{KEY}"}
PEAK_RSS_BOUND = 1_500_000_000
"""Bytes the server's process group (uvicorn, forkserver, worker) may use at its peak."""


def start(tmp: Path, **env: str) -> Server:
    return Server(tmp, {**SMALL, **env}).start()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = start(tmp_path_factory.mktemp("server"))
    s.start_sampling()
    try:
        yield s
    finally:
        s.stop()
