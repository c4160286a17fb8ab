"""Descriptor search in PostgreSQL with pgvector (HNSW), used instead of the in-memory index.

On PostgreSQL with the ``vector`` extension, migration 0004 gives ``demo_features`` a column
``embedding vector(512)`` kept equal to the float32 ``descriptor`` blob by a trigger (whoever
writes the blob: an API node, ``graspdb seed``, a migration) and an HNSW index on it
(``vector_l2_ops``). :class:`PgVectorIndex` then answers the k-nearest query in the database, so
every API node sees the same index at once and none holds the descriptors in memory.

On SQLite, or where the extension is missing, nothing of this exists and
:class:`service.catalog.index.MemoryIndex` (exact brute force in memory) stays in use.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

import numpy as np
from sqlalchemy import Connection, text
from sqlalchemy.dialects.postgresql.base import ischema_names
from sqlalchemy.types import UserDefinedType

from service.storage.db import Database, is_sqlite
from service.storage.repository import CATALOG_KEY

log = logging.getLogger("graspdb.service")

DIM = 512
"""Length of the descriptor column (graspcore.descriptor.DIM when migration 0004 was written)."""
COLUMN = "embedding"
HNSW_INDEX = "ix_demo_features_embedding_hnsw"
FUNCTION = "graspdb_f32le_vector"
TRIGGER = "trg_demo_features_embedding"
PG_ONLY_NAMES = frozenset({COLUMN, HNSW_INDEX})
"""Schema objects that exist only on PostgreSQL with pgvector (not in the ORM models)."""
HNSW_M = 16
HNSW_EF_CONSTRUCTION = 128


class Vector(UserDefinedType):
    """pgvector's ``vector`` type, so that reflecting ``demo_features`` knows the column."""

    cache_ok = True

    def __init__(self, dim: int | None = None) -> None:
        self.dim = dim

    def get_col_spec(self, **_kw: Any) -> str:
        return "vector" if self.dim is None else f"vector({self.dim})"


ischema_names.setdefault("vector", Vector)

# float32 little-endian bytes -> vector: the IEEE-754 fields assembled in float8, then ::real
# (exact for every finite float32; NaN/inf give an error, as pgvector refuses them anyway).
_FUNCTION_SQL = f"""
CREATE OR REPLACE FUNCTION {FUNCTION}(b bytea) RETURNS vector
LANGUAGE sql IMMUTABLE STRICT PARALLEL SAFE AS $$
  SELECT array_agg(
      (CASE WHEN (bits >> 31) = 1 THEN -1.0::float8 ELSE 1.0::float8 END)
      * CASE WHEN ((bits >> 23) & 255) = 0
             THEN (bits & 8388607)::float8 * 2.0::float8 ^ (-149)
             ELSE (1.0::float8 + (bits & 8388607)::float8 / 8388608.0::float8)
                  * 2.0::float8 ^ (((bits >> 23) & 255)::int - 127) END
      ORDER BY i)::real[]::vector
  FROM (SELECT i, get_byte(b, 4 * i)::bigint
                  | (get_byte(b, 4 * i + 1)::bigint << 8)
                  | (get_byte(b, 4 * i + 2)::bigint << 16)
                  | (get_byte(b, 4 * i + 3)::bigint << 24) AS bits
        FROM generate_series(0, length(b) / 4 - 1) AS i) AS w
$$
"""

_TRIGGER_FUNCTION_SQL = f"""
CREATE OR REPLACE FUNCTION {TRIGGER}_fn() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
  IF NEW.descriptor IS NULL OR length(NEW.descriptor) <> {4 * DIM} THEN
    NEW.{COLUMN} := NULL;
  ELSE
    NEW.{COLUMN} := {FUNCTION}(NEW.descriptor);
  END IF;
  RETURN NEW;
END
$$
"""


def extension_available(connection: Connection) -> bool:
    """Whether the server can ``CREATE EXTENSION vector`` (the library is installed)."""
    if connection.dialect.name != "postgresql":
        return False
    return bool(connection.execute(text(
        "SELECT 1 FROM pg_available_extensions WHERE name = 'vector'")).scalar())


def installed(connection: Connection) -> bool:
    """Whether ``demo_features.embedding`` exists (migration 0004 ran with pgvector)."""
    if connection.dialect.name != "postgresql":
        return False
    return bool(connection.execute(text(
        "SELECT 1 FROM information_schema.columns WHERE table_schema = current_schema() "
        "AND table_name = 'demo_features' AND column_name = :c"), {"c": COLUMN}).scalar())


def install(connection: Connection) -> bool:
    """Create the extension, column, trigger and HNSW index; False when pgvector is missing.

    Idempotent; existing descriptors are converted by the backfill below.
    """
    if not extension_available(connection):
        return False
    connection.execute(text("CREATE EXTENSION IF NOT EXISTS vector"))
    connection.execute(text(_FUNCTION_SQL))
    connection.execute(text(
        f"ALTER TABLE demo_features ADD COLUMN IF NOT EXISTS {COLUMN} vector({DIM})"))
    connection.execute(text(_TRIGGER_FUNCTION_SQL))
    connection.execute(text(f"DROP TRIGGER IF EXISTS {TRIGGER} ON demo_features"))
    connection.execute(text(
        f"CREATE TRIGGER {TRIGGER} BEFORE INSERT OR UPDATE OF descriptor ON demo_features "
        f"FOR EACH ROW EXECUTE FUNCTION {TRIGGER}_fn()"))
    connection.execute(text(
        f"UPDATE demo_features SET {COLUMN} = {FUNCTION}(descriptor) "
        f"WHERE descriptor IS NOT NULL AND length(descriptor) = {4 * DIM}"))
    connection.execute(text(
        f"CREATE INDEX IF NOT EXISTS {HNSW_INDEX} ON demo_features USING hnsw "
        f"({COLUMN} vector_l2_ops) WITH (m = {HNSW_M}, ef_construction = {HNSW_EF_CONSTRUCTION})"))
    return True


def uninstall(connection: Connection) -> None:
    """Undo :func:`install` (the extension itself stays: other schemas may use it)."""
    if connection.dialect.name != "postgresql":
        return
    connection.execute(text(f"DROP TRIGGER IF EXISTS {TRIGGER} ON demo_features"))
    connection.execute(text(f"DROP FUNCTION IF EXISTS {TRIGGER}_fn()"))
    connection.execute(text(f"DROP INDEX IF EXISTS {HNSW_INDEX}"))
    connection.execute(text(f"ALTER TABLE demo_features DROP COLUMN IF EXISTS {COLUMN}"))
    connection.execute(text(f"DROP FUNCTION IF EXISTS {FUNCTION}(bytea)"))


def vector_literal(vector: bytes | np.ndarray) -> str:
    """pgvector's text form ``[x1,x2,...]`` of a float32 descriptor (exact: repr of float32)."""
    v = np.frombuffer(vector, dtype="<f4") if isinstance(vector, bytes | bytearray | memoryview) \
        else np.asarray(vector, dtype=np.float32).reshape(-1)
    if v.size != DIM:
        raise ValueError(f"vector must have {DIM} values, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError("vector must be finite")
    return "[" + ",".join(repr(float(x)) for x in v) + "]"


class PgVectorIndex:
    """The k-nearest descriptors by L2 distance, answered by PostgreSQL's HNSW index.

    A :class:`service.catalog.index.VectorIndex`; :meth:`add`, :meth:`remove` and :meth:`sync`
    have nothing to do (the trigger and ``ON DELETE CASCADE`` keep the column in step with the
    rows, and every process queries the same table).

    Parameters
    ----------
    db : Database
        A PostgreSQL database migrated with pgvector present (:func:`installed`).
    version : str
        Only descriptors of this version are searched.
    ef_search : int
        HNSW candidate list size (``hnsw.ef_search``); larger is slower and more exact.
    exact : bool
        Skip the index (``enable_indexscan = off``): an exact sequential scan, for comparisons.
    """

    def __init__(self, db: Database, version: str, *, ef_search: int = 100,
                 exact: bool = False) -> None:
        if ef_search < 1 or ef_search > 1000:
            raise ValueError(f"ef_search must be in 1..1000, got {ef_search}")
        self.db, self.version, self.ef_search, self.exact = db, version, ef_search, exact
        self._count: tuple[str | None, int] | None = None  # (catalog version, count)
        self._lock = threading.Lock()

    def add(self, demo_id: int, vector: bytes, category: str) -> None:  # noqa: ARG002
        self._count = None  # (see the class doc)

    def remove(self, demo_id: int) -> None:  # noqa: ARG002
        self._count = None

    def sync(self) -> None:
        """Nothing to catch up with: the index is the database's."""

    def query(self, vector: bytes | np.ndarray, k: int, category: str | None = None
              ) -> list[tuple[int, float]]:
        """The ``k`` nearest (demo id, L2 distance), nearest first, optionally of one category."""
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        where = "f.descriptor_version = :version AND f.embedding IS NOT NULL"
        params: dict[str, Any] = {"q": vector_literal(vector), "version": self.version, "k": k}
        join = ""
        if category is not None:
            join, where = "JOIN demos d ON d.id = f.demo_id", where + " AND d.category = :category"
            params["category"] = category
        sql = text(f"SELECT f.demo_id, f.embedding <-> CAST(:q AS vector) AS d "
                   f"FROM demo_features f {join} WHERE {where} "
                   f"ORDER BY f.embedding <-> CAST(:q AS vector) LIMIT :k")

        def scan(exact: bool) -> list[tuple[int, float]]:
            with self.db.engine.begin() as c:
                if exact:
                    c.execute(text("SET LOCAL enable_indexscan = off"))
                else:
                    c.execute(text(f"SET LOCAL hnsw.ef_search = {int(max(self.ef_search, k))}"))
                    # the planner's cost model picks a sequential scan at small ef_search (seen
                    # at 10k rows, ef_search=40: 55 ms instead of 1 ms); the index is the point
                    c.execute(text("SET LOCAL enable_seqscan = off"))
                    # filters (version, category) apply while scanning, not after a short list
                    c.execute(text("SET LOCAL hnsw.iterative_scan = strict_order"))
                return [(int(i), float(d)) for i, d in c.execute(sql, params).all()]

        rows = scan(self.exact)
        if not self.exact and len(rows) < k and (category is not None or len(rows) < len(self)):
            # The graph came up short: deleted rows stay in an HNSW graph until VACUUM and can
            # cut live ones off from the entry point (pgvector issue 244; seen after a few
            # hundred deletes with 5 live demos: 1 of 3 returned). An exact scan is complete.
            rows = scan(True)
        return rows

    def missing(self) -> int:
        """Current-version descriptors without an embedding (wrong length): not searchable."""
        with self.db.engine.connect() as c:
            return int(c.execute(text(
                "SELECT count(*) FROM demo_features WHERE descriptor_version = :v "
                "AND descriptor IS NOT NULL AND embedding IS NULL"), {"v": self.version}).scalar()
                or 0)

    def __len__(self) -> int:
        """Searchable demos; recounted when the catalog version changed (any process's write)."""
        with self.db.engine.connect() as c:
            catalog = c.execute(text("SELECT value FROM service_state WHERE key = :k"),
                                {"k": CATALOG_KEY}).scalar()
            with self._lock:
                if self._count is not None and self._count[0] == catalog:
                    return self._count[1]
            n = int(c.execute(text(
                "SELECT count(*) FROM demo_features WHERE descriptor_version = :v "
                "AND embedding IS NOT NULL"), {"v": self.version}).scalar() or 0)
        with self._lock:
            self._count = (catalog, n)
        return n


def pg_index(db: Database, version: str, *, ef_search: int = 100) -> PgVectorIndex | None:
    """A :class:`PgVectorIndex` when ``db`` is PostgreSQL with the pgvector column, else None.

    None too when some current descriptors could not be converted (then the exact in-memory
    index, which would refuse them loudly, is the honest choice).
    """
    if is_sqlite(db.url):
        return None
    with db.engine.connect() as c:
        if not installed(c):
            log.info("PostgreSQL without pgvector: descriptors are searched in memory")
            return None
    index = PgVectorIndex(db, version, ef_search=ef_search)
    missing = index.missing()
    if missing:
        log.warning("%d descriptors have no pgvector embedding; searching in memory", missing)
        return None
    return index
