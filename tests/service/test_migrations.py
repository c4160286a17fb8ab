"""Alembic: fresh upgrade to head, downgrade/upgrade round trip, and models == migrations."""

from __future__ import annotations

import pytest
from alembic import command
from sqlalchemy import inspect, text

from service.storage import migrate
from service.storage.db import make_engine
from tests.conftest import BACKEND_PARAMS, require_postgres
from tests.service.conftest import PG_URL, reset_postgres

TABLES = {"demos", "demo_meshes", "grasps", "demo_features", "adaptations", "adaptation_meshes",
          "service_state", "decompositions", "alembic_version"}


@pytest.fixture(params=BACKEND_PARAMS)
def engine(request, tmp_path):
    if request.param == "postgresql":
        reset_postgres(require_postgres(PG_URL))
        e = make_engine(PG_URL)
    else:
        e = make_engine(f"sqlite:///{tmp_path / 'm.sqlite3'}")
    yield e
    e.dispose()
    if request.param == "postgresql":
        reset_postgres(PG_URL)


def _check(engine) -> None:
    with engine.connect() as connection:
        cfg = migrate.config()
        cfg.attributes["connection"] = connection
        command.check(cfg)  # raises when the models and the migrations differ


def test_fresh_upgrade_head_then_check(engine):
    migrate.upgrade(engine)
    assert set(inspect(engine).get_table_names()) == TABLES
    assert migrate.current_revision(engine) == migrate.head_revision() == "0009"
    _check(engine)


def test_named_constraints(engine):
    migrate.upgrade(engine)
    insp = inspect(engine)
    assert insp.get_pk_constraint("demos")["name"] in ("pk_demos", None)  # SQLite drops pk names
    assert [u["name"] for u in insp.get_unique_constraints("demos")] == ["uq_demos_content_hash"]
    fks = {fk["name"] for fk in insp.get_foreign_keys("grasps")}
    assert fks == {"fk_grasps_demo_id_demos"}


def test_downgrade_upgrade_round_trip(engine):
    migrate.upgrade(engine)
    with engine.begin() as c:
        c.execute(text("INSERT INTO service_state (key, value) VALUES ('x', 'y')"))
    migrate.downgrade(engine, "base")
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    assert migrate.current_revision(engine) is None
    migrate.upgrade(engine)
    assert set(inspect(engine).get_table_names()) == TABLES
    _check(engine)


def test_sqlite_pragmas_and_immediate_writes(tmp_path):
    from service.storage.db import Database

    db = Database(f"sqlite:///{tmp_path / 'p.sqlite3'}")
    migrate.upgrade(db.engine)
    with db.read_session() as s:
        assert s.execute(text("PRAGMA journal_mode")).scalar() == "wal"
        assert s.execute(text("PRAGMA foreign_keys")).scalar() == 1
        assert s.execute(text("PRAGMA busy_timeout")).scalar() >= 1000
    statements = []
    from sqlalchemy import event

    @event.listens_for(db.engine, "before_cursor_execute")
    def _log(conn, cursor, statement, *args):
        statements.append(statement)

    with db.write_session() as s:
        s.execute(text("INSERT INTO service_state (key, value) VALUES ('a', 'b')"))
    with db.read_session() as s:
        s.execute(text("SELECT 1"))
    assert "BEGIN IMMEDIATE" in statements
    assert statements.count("BEGIN IMMEDIATE") == 1 and "BEGIN" in statements
    # foreign keys are enforced: a grasp for a missing demo is refused
    with pytest.raises(Exception, match="FOREIGN KEY"), db.write_session() as s:
        s.execute(text("INSERT INTO grasps (demo_id, label, contacts, epsilon_l1, force_closure,"
                       " created_at) VALUES (999, '', '[]', 0, 0, '2026-01-01')"))
    db.dispose()


def test_0002_moves_the_meshes_and_back(engine):
    """Data survives the 0001 -> 0002 upgrade (blob moved out of demos) and the downgrade."""
    migrate.upgrade(engine, "0001")
    with engine.begin() as c:
        c.execute(text(
            "INSERT INTO demos (id, name, category, mesh_format, mesh_bytes, content_hash,"
            " n_vertices, n_faces, n_grasps, watertight, created_at) VALUES (7, 'a', 'c', 'ply',"
            " :b, 'h', 3, 1, 0, false, '2026-01-01 00:00:00')"), {"b": b"MESH-BYTES"})
    migrate.upgrade(engine)
    with engine.connect() as c:
        assert c.execute(text("SELECT data FROM demo_meshes WHERE demo_id = 7")).scalar() == \
            b"MESH-BYTES"
    assert "mesh_bytes" not in {col["name"] for col in inspect(engine).get_columns("demos")}
    migrate.downgrade(engine, "0001")
    with engine.connect() as c:
        assert c.execute(text("SELECT mesh_bytes FROM demos WHERE id = 7")).scalar() == \
            b"MESH-BYTES"


def test_0006_adds_the_retrieval_features_and_back(engine):
    """0006 adds nullable retrieval columns (existing rows: empty version, so recomputed at
    start) and its downgrade drops them; the demo's other cache survives both ways."""
    migrate.upgrade(engine, "0005")
    with engine.begin() as c:
        c.execute(text(
            "INSERT INTO demos (id, name, category, mesh_format, content_hash, n_vertices,"
            " n_faces, n_grasps, watertight, created_at) VALUES (7, 'a', 'c', 'ply', 'h', 3, 1,"
            " 0, false, '2026-01-01 00:00:00')"))
        c.execute(text(
            "INSERT INTO demo_features (demo_id, descriptor, descriptor_version, feature_version,"
            " computed_at) VALUES (7, :d, 'dv', 'fv', '2026-01-01 00:00:00')"), {"d": b"DESC"})
    migrate.upgrade(engine)
    cols = {col["name"]: col for col in inspect(engine).get_columns("demo_features")}
    assert {"retrieval_stats", "silhouettes", "retrieval_version"} <= set(cols)
    assert cols["retrieval_stats"]["nullable"] and cols["silhouettes"]["nullable"]
    with engine.connect() as c:
        row = c.execute(text("SELECT descriptor, retrieval_stats, silhouettes, retrieval_version"
                             " FROM demo_features WHERE demo_id = 7")).one()
    assert (bytes(row[0]), row[1], row[2], row[3]) == (b"DESC", None, None, "")
    _check(engine)
    migrate.downgrade(engine, "0005")
    cols = {col["name"] for col in inspect(engine).get_columns("demo_features")}
    assert not cols & {"retrieval_stats", "silhouettes", "retrieval_version"}
    with engine.connect() as c:
        assert bytes(c.execute(text(
            "SELECT descriptor FROM demo_features WHERE demo_id = 7")).scalar()) == b"DESC"
    migrate.upgrade(engine)
    _check(engine)


def test_0009_moves_adaptation_meshes_keeps_children_and_stops_id_reuse(engine):
    """0008 -> 0009: the upload moves to adaptation_meshes (its size counted), the demos table
    recreated on SQLite keeps its grasps (no cascade), ids are not reused, and back."""
    migrate.upgrade(engine, "0008")
    with engine.begin() as c:
        ids = []
        for h in ("h1", "h2"):
            ids.append(c.execute(text(
                "INSERT INTO demos (name, category, mesh_format, content_hash, n_vertices,"
                " n_faces, n_grasps, watertight, created_at) VALUES ('a', 'c', 'ply',"
                " :h, 3, 1, 1, false, '2026-01-01 00:00:00') RETURNING id"), {"h": h}).scalar())
            c.execute(text("INSERT INTO grasps (demo_id, label, contacts, epsilon_l1,"
                           " force_closure, created_at) VALUES (:i, '', '[]', 0, false,"
                           " '2026-01-01')"), {"i": ids[-1]})
        c.execute(text(
            "INSERT INTO adaptations (id, status, mesh_format, mesh_bytes, content_hash, options,"
            " attempts, created_at) VALUES (:id, 'succeeded', 'ply', :b, '', '{}', 0,"
            " '2026-01-01 00:00:00')"), {"id": "a" * 32, "b": b"UPLOAD"})
    migrate.upgrade(engine)
    with engine.begin() as c:
        assert c.execute(text("SELECT data FROM adaptation_meshes")).scalar() == b"UPLOAD"
        assert c.execute(text("SELECT mesh_size FROM adaptations")).scalar() == 6
        assert c.execute(text("SELECT count(*) FROM grasps")).scalar() == 2
        c.execute(text("DELETE FROM demos WHERE id = :i"), {"i": ids[1]})
        new = c.execute(text(
            "INSERT INTO demos (name, category, mesh_format, content_hash, n_vertices, n_faces,"
            " n_grasps, watertight, created_at) VALUES ('b', 'c', 'ply', 'h9', 3, 1, 0, false,"
            " '2026-01-01 00:00:00') RETURNING id")).scalar()
    assert new > ids[1]  # not the deleted (largest) id
    assert "mesh_bytes" not in {col["name"] for col in inspect(engine).get_columns("adaptations")}
    _check(engine)
    migrate.downgrade(engine, "0008")
    with engine.connect() as c:
        assert c.execute(text("SELECT mesh_bytes FROM adaptations")).scalar() == b"UPLOAD"
        assert c.execute(text("SELECT count(*) FROM grasps")).scalar() == 1
