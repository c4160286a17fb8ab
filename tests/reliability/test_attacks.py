"""Issue 14's memory attacks, small, against a real server whose processes run under RLIMIT_AS.

The limit (``LIMIT``, every process of the server's group, the pool's workers included) is what
keeps the test machine safe: a regression that makes a worker run away ends in that worker
(MemoryError, a 5xx here), never on the machine. The server-side parts of the issue (storage
quotas, time limits, hardening) are measured by ``bench/attacks.py``, not asserted here yet.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from bench.attacks import check_memory_limit
from tests.reliability import attacks
from tests.reliability.conftest import AUTH, PEAK_RSS_BOUND, SMALL
from tests.reliability.server import Server

LIMIT = 3000 << 20


@pytest.fixture(scope="module")
def limited(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    # what is under test is memory, not time: a generous CPU limit, so a loaded machine's slower
    # descriptor is not a 504 (the time limits are measured by bench/attacks.py)
    env = {**SMALL, "GRASPDB_CPU_TIMEOUT": "120"}
    s = Server(tmp_path_factory.mktemp("limited"), env, memory_limit=LIMIT).start()
    s.start_sampling(0.1)
    try:
        yield s
    finally:
        s.stop()


def test_every_server_process_runs_under_the_limit(limited: Server) -> None:
    assert "RLIMIT_AS 3000 MiB" in check_memory_limit(limited, LIMIT)


@pytest.mark.parametrize("n", [6000, 20000])
def test_one_edge_fan_is_refused_within_the_memory_bound(limited: Server, n: int) -> None:
    """6,000 triangles sharing an edge took 3.4 GB in the descriptor before the work limits,
    then 1.8 GB (and 200,000 of them 504 after 15 s) in the retrieval silhouettes: they count
    their work first and refuse a surface folded over itself."""
    data = attacks.fan_ply(n)
    r = httpx.post(limited.base + "/retrieve", files={"mesh": ("fan.ply", data)}, timeout=120)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["type"].endswith("/mesh-too-complex")
    assert "WorkLimits.silhouette_tests" in body["detail"] and "folded" in body["detail"]
    assert limited.peak_rss < PEAK_RSS_BOUND


@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_polygon_face_is_refused_before_triangulating(limited: Server, fmt: str) -> None:
    data = attacks.ngon_obj(1_000_000) if fmt == "obj" else attacks.ngon_ply(1_000_000)
    r = httpx.post(limited.base + "/retrieve", files={"mesh": (f"ngon.{fmt}", data)},
                   headers=AUTH, timeout=120)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["type"].endswith("/mesh-too-many-faces")
    assert "999998 triangles" in body["detail"] and "20000" in body["detail"]
    assert limited.peak_rss < PEAK_RSS_BOUND


def test_server_is_healthy_after_the_attacks(limited: Server, tmp_path: Path) -> None:
    assert httpx.get(limited.base + "/livez", timeout=10).status_code == 200
    assert limited.alive()
