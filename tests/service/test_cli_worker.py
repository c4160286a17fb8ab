"""graspdb worker: refuses to start without a broker or on an unmigrated database (exit 2)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from service.cli import app

CLEAN = {"GRASPDB_BROKER_URL": None, "GRASPDB_DATABASE_URL": None}  # restored after each run


@pytest.fixture(autouse=True)
def _fresh_settings():
    from service.settings import get_settings

    yield
    get_settings.cache_clear()  # the command cached settings of its own


def run(*args: str, env: dict[str, str | None]) -> object:
    return CliRunner().invoke(app, list(args), env={**CLEAN, **env})


def test_no_broker_exits_2_with_one_line(tmp_path):
    r = run("worker", "--db", f"sqlite:///{tmp_path / 'w.sqlite3'}",
            env={"GRASPDB_BROKER_URL": ""})
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines() == [
        "graspdb: error: no broker: pass --broker redis://HOST:6379/0 or set GRASPDB_BROKER_URL"]


def test_unmigrated_database_exits_2(tmp_path):
    r = run("worker", "--db", f"sqlite:///{tmp_path / 'w.sqlite3'}", "--broker",
            "redis://127.0.0.1:1/0", env={})
    assert r.exit_code == 2
    assert "run `graspdb db upgrade` first" in r.stderr and len(r.stderr.strip().splitlines()) == 1
