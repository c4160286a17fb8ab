"""Shared test machinery: components that may be missing, per-backend markers and their tally.

Some tests need a component outside Python: a PostgreSQL server (``GRASPDB_TEST_DATABASE_URL``),
its pgvector extension, Redis for the Celery workers, Chromium with chromedriver, or the real
meshes in ``../shared/meshes``. They ask for it through :func:`require`, which *skips* the test
on a laptop without the component and *fails* it under ``GRASPDB_TEST_STRICT=1`` (set by
``.ci/run``), so CI cannot go green by skipping.

Each test is marked with the backends it ran on (``sqlite``, ``postgresql``, ``pgvector``,
``celery``, ``browser``, ``realmesh``): from its fixtures' parameters (:data:`BACKEND_PARAMS`),
from the fixtures it uses (:data:`FIXTURE_BACKENDS`) or by an explicit mark. At the end the
number of *passed* tests per backend and the number of skipped tests are printed, and written as
JSON to the file named by ``GRASPDB_TEST_REPORT`` when that is set (``.ci/run`` reads it).
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", REPO.parent / "shared" / "meshes"))
STRICT = os.environ.get("GRASPDB_TEST_STRICT", "") == "1"
"""Whether a missing component fails the tests that need it (``.ci/run``) instead of skipping."""

COMPONENTS = {
    "postgresql": "a PostgreSQL server at GRASPDB_TEST_DATABASE_URL",
    "pgvector": "the pgvector extension in that PostgreSQL (.ci/install-pgvector.sh)",
    "redis": "Redis with celery[redis] installed, for the Celery workers",
    "chromium": "chromium, chromedriver and selenium, for the browser test",
    "realmesh": "the real meshes in ../shared/meshes (or GRASPDB_SHARED_MESHES)",
}
BACKENDS = ("sqlite", "postgresql", "pgvector", "celery", "browser", "realmesh")
"""Markers whose passed tests are counted (``.ci/run`` fails when one count is zero)."""
FIXTURE_BACKENDS = {"pg_url": "postgresql", "pgvector": "pgvector", "redis_url": "celery"}
"""A test using one of these fixtures (directly or through others) runs on that backend."""
BACKEND_PARAMS = [pytest.param("sqlite", marks=pytest.mark.sqlite, id="sqlite"),
                  pytest.param("postgresql", marks=pytest.mark.postgresql, id="postgresql")]
"""Parameters of a database-backend fixture; each marks the tests that use it."""
T = TypeVar("T")


def require(component: str, reason: str) -> NoReturn:
    """Stop the current test because ``component`` is missing: skip it, or fail it in strict mode.

    Parameters
    ----------
    component : str
        One of :data:`COMPONENTS`.
    reason : str
        What is missing, in one line (e.g. "PostgreSQL does not answer at 127.0.0.1:5432").
    """
    if component not in COMPONENTS:
        raise ValueError(f"unknown component {component!r}; one of {sorted(COMPONENTS)}")
    if STRICT:
        pytest.fail(f"{component} is required (GRASPDB_TEST_STRICT=1): {reason}", pytrace=False)
    pytest.skip(f"{component} missing: {reason}")


def answers(host: str, port: int, timeout: float = 1.0) -> bool:
    """Whether something accepts a TCP connection at host:port within ``timeout`` s."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def require_postgres(url: str) -> str:
    """``url`` when a PostgreSQL server accepts connections at its host and port, else require().

    Only "nothing to connect to" counts as missing: an unset URL or a closed port. A server that
    answers and then refuses (authentication, a missing database) is an error of the test run,
    raised where the connection is made.
    """
    if not url:
        require("postgresql", "GRASPDB_TEST_DATABASE_URL is not set")
    from sqlalchemy.engine import make_url

    u = make_url(url)
    host, port = u.host or "127.0.0.1", int(u.port or 5432)
    if not answers(host, port):
        require("postgresql", f"PostgreSQL does not answer at {host}:{port}")
    try:
        import psycopg  # noqa: F401
    except ImportError:
        require("postgresql", "psycopg is not installed (pip install -e '.[test]')")
    return url


def shared_mesh(relpath: str) -> Path:
    """Path of a real mesh under ../shared/meshes (the test needs ``realmesh``: see require())."""
    p = SHARED_MESHES / relpath
    if not p.exists():
        require("realmesh", f"{relpath} not found under {SHARED_MESHES}")
    return p


# -- backend markers and the tally of passed tests -------------------------------------------
_BACKENDS_OF: dict[str, tuple[str, ...]] = {}
_PASSED: Counter[str] = Counter()
_OUTCOMES: Counter[str] = Counter()
_SKIPS: list[str] = []


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        for fixture, marker in FIXTURE_BACKENDS.items():
            if fixture in names:
                item.add_marker(marker)
        marks = {m.name for m in item.iter_markers()}
        _BACKENDS_OF[item.nodeid] = tuple(b for b in BACKENDS if b in marks)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if hasattr(report, "wasxfail") and report.skipped:  # a known failure, marked xfail(strict)
        _OUTCOMES["xfailed"] += 1
        return
    if report.skipped:
        _OUTCOMES["skipped"] += 1
        where = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        _SKIPS.append(f"{report.nodeid}: {where}")
    elif report.failed:
        _OUTCOMES["failed" if report.when == "call" else "error"] += 1
    elif report.when == "call":
        _OUTCOMES["passed"] += 1
        _PASSED.update(_BACKENDS_OF.get(report.nodeid, ()))


def tally() -> dict[str, Any]:
    """Passed tests per backend, outcome counts and the skip reasons of this session."""
    return {"strict": STRICT, "passed_per_backend": {b: _PASSED[b] for b in BACKENDS},
            "outcomes": {k: _OUTCOMES[k] for k in ("passed", "failed", "error", "skipped",
                                                       "xfailed")},
            "skips": list(_SKIPS)}


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    if config.option.collectonly:
        return
    t = tally()
    per = ", ".join(f"{b} {n}" for b, n in t["passed_per_backend"].items())
    outcomes = ", ".join(f"{k} {n}" for k, n in t["outcomes"].items())
    terminalreporter.write_line(f"graspdb: passed per backend: {per}; {outcomes}"
                                + (" (strict)" if STRICT else ""))
    out = os.environ.get("GRASPDB_TEST_REPORT")
    if out:
        Path(out).write_text(json.dumps(t, indent=1) + "\n")


def wait_until(poll: Callable[[], T | None], what: str, *, timeout: float = 300.0,
               interval: float = 0.2) -> T:
    """Call ``poll`` until it returns a truthy value and return that; fail after ``timeout`` s.

    An event-based wait: the test states what it waits for, never how long that should take
    (speed belongs in bench/). The timeout is generous, a bound for a hung system only, and
    failing it names the event.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = poll()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}", pytrace=False)
        time.sleep(interval)
