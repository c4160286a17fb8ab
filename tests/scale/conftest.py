"""Fixtures for the scale-out tests: the real PostgreSQL (and its pgvector) and Redis.

PostgreSQL is the server of ``GRASPDB_TEST_DATABASE_URL`` (default
``postgresql+psycopg://postgres@127.0.0.1:5432/test``); these tests use their own database on it,
``graspdb_scale_<that database>`` (``graspdb_scale_test`` by default; created on first use), so
that they never touch the database other suites reset, and two runs given two test databases
(``.ci/run`` makes one per run) do not reset each other's. Redis is ``GRASPDB_TEST_REDIS_URL``
(default database 15 at 127.0.0.1:6379), with a queue name of its own per test.

A component that does not answer skips the tests that need it, or fails them under
``GRASPDB_TEST_STRICT=1`` (``tests.conftest.require``); a server that answers and then
misbehaves is an error, never a skip.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from urllib.parse import urlsplit

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from tests.conftest import answers, require, require_postgres

PG_ADMIN_URL = os.environ.get("GRASPDB_TEST_DATABASE_URL",
                              "postgresql+psycopg://postgres@127.0.0.1:5432/test")
SCALE_DB = f"graspdb_scale_{make_url(PG_ADMIN_URL).database or 'postgres'}"
PG_URL = make_url(PG_ADMIN_URL).set(database=SCALE_DB).render_as_string(hide_password=False)
REDIS_URL = os.environ.get("GRASPDB_TEST_REDIS_URL", "redis://127.0.0.1:6379/15")


def reset_schema(url: str = PG_URL) -> None:
    engine = create_engine(url)
    with engine.begin() as c:
        c.execute(text("DROP SCHEMA public CASCADE"))
        c.execute(text("CREATE SCHEMA public"))
    engine.dispose()


@pytest.fixture(scope="session")
def pg_url() -> str:
    """The URL of ``SCALE_DB`` on the test server (created when missing)."""
    engine = create_engine(require_postgres(PG_ADMIN_URL), isolation_level="AUTOCOMMIT")
    try:
        with engine.connect() as c:
            if not c.execute(text("SELECT 1 FROM pg_database WHERE datname = :d"),
                             {"d": SCALE_DB}).scalar():
                quoted = c.dialect.identifier_preparer.quote(SCALE_DB)
                c.execute(text(f"CREATE DATABASE {quoted}"))
    finally:
        engine.dispose()
    return PG_URL


@pytest.fixture(scope="session")
def pgvector(pg_url: str) -> str:
    """The PostgreSQL URL, when the server has the pgvector extension (see require())."""
    engine = create_engine(pg_url)
    try:
        with engine.connect() as c:
            ok = c.execute(text("SELECT 1 FROM pg_available_extensions WHERE name = 'vector'")
                           ).scalar()
    finally:
        engine.dispose()
    if not ok:
        require("pgvector", "the PostgreSQL server has no pgvector extension "
                            "(.ci/install-pgvector.sh builds it)")
    return pg_url


@pytest.fixture(scope="session")
def redis_url() -> str:
    """The Redis URL for the Celery broker, when Redis answers there (see require())."""
    u = urlsplit(REDIS_URL)
    host, port = u.hostname or "127.0.0.1", u.port or 6379
    if not answers(host, port):
        require("redis", f"Redis does not answer at {host}:{port}")
    try:
        import celery  # noqa: F401
        import redis  # noqa: F401
    except ImportError as exc:
        require("redis", f"{exc.name} is not installed (pip install -e '.[test]')")
    return REDIS_URL


@pytest.fixture
def queue_name() -> Iterator[str]:
    yield f"graspdb-test-{uuid.uuid4().hex[:8]}"
