"""Fixtures for the scale-out tests: the real PostgreSQL and Redis at 127.0.0.1, when they answer.

PostgreSQL tests use their own database ``graspdb_scale_test`` (created on first use) so that
they never touch the ``test`` database other suites reset; Redis tests use database 15 and a
queue name of their own per run.
"""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator

import pytest
from sqlalchemy import create_engine, text

PG_HOST = os.environ.get("GRASPDB_TEST_PG_HOST", "127.0.0.1")
PG_ADMIN_URL = f"postgresql+psycopg://postgres@{PG_HOST}:5432/test"
PG_URL = f"postgresql+psycopg://postgres@{PG_HOST}:5432/graspdb_scale_test"
REDIS_URL = os.environ.get("GRASPDB_TEST_REDIS_URL", "redis://127.0.0.1:6379/15")


def answers(host: str, port: int, timeout: float = 0.5) -> bool:
    """Whether something accepts a TCP connection at host:port within ``timeout`` s."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _pg_ready() -> str | None:
    """None when the test database is usable, else why not."""
    if not answers(PG_HOST, 5432):
        return f"PostgreSQL does not answer at {PG_HOST}:5432"
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "psycopg is not installed"
    try:
        engine = create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
        with engine.connect() as c:
            if not c.execute(text("SELECT 1 FROM pg_database WHERE datname = 'graspdb_scale_test'")
                             ).scalar():
                c.execute(text("CREATE DATABASE graspdb_scale_test"))
        engine.dispose()
    except Exception as exc:  # a server that answers but refuses us: skip, do not fail
        return f"PostgreSQL refused: {str(exc).splitlines()[0]}"
    return None


def reset_schema(url: str = PG_URL) -> None:
    engine = create_engine(url)
    with engine.begin() as c:
        c.execute(text("DROP SCHEMA public CASCADE"))
        c.execute(text("CREATE SCHEMA public"))
    engine.dispose()


@pytest.fixture(scope="session")
def pg_url() -> str:
    why = _pg_ready()
    if why:
        pytest.skip(why)
    return PG_URL


@pytest.fixture(scope="session")
def pgvector(pg_url: str) -> str:
    """The PostgreSQL URL, when the server has the pgvector extension (else skip)."""
    engine = create_engine(pg_url)
    with engine.connect() as c:
        ok = c.execute(text("SELECT 1 FROM pg_available_extensions WHERE name = 'vector'")).scalar()
    engine.dispose()
    if not ok:
        pytest.skip("the PostgreSQL server has no pgvector extension (.ci/install-pgvector.sh)")
    return pg_url


@pytest.fixture(scope="session")
def redis_url() -> str:
    host, port = "127.0.0.1", 6379
    if not answers(host, port):
        pytest.skip(f"Redis does not answer at {host}:{port}")
    pytest.importorskip("celery")
    pytest.importorskip("redis")
    return REDIS_URL


@pytest.fixture
def queue_name() -> Iterator[str]:
    yield f"graspdb-test-{uuid.uuid4().hex[:8]}"
