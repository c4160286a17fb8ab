"""pgvector on the real PostgreSQL: migration 0004, the float32 -> vector trigger, HNSW queries.

Skipped (failed under GRASPDB_TEST_STRICT=1) when PostgreSQL does not answer or has no pgvector
extension.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from sqlalchemy import inspect, text

from graspcore.retrieval import DemoIndex
from service.storage import migrate
from service.storage import pgvector as vector_index
from service.storage.db import Database
from service.storage.models import Demo, DemoFeatures, DemoMesh
from tests.scale.conftest import reset_schema

VERSION = "test-descriptor-v1"


@pytest.fixture
def db(pgvector: str) -> Iterator[Database]:
    reset_schema(pgvector)
    database = Database(pgvector)
    migrate.upgrade(database.engine)
    yield database
    database.dispose()


def unit_rows(n: int, seed: int) -> np.ndarray:
    """(n, 512) float32 unit vectors around 8 cluster centres (like descriptors of categories)."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(8, vector_index.DIM))
    v = centres[rng.integers(0, 8, n)] + 0.6 * rng.normal(size=(n, vector_index.DIM))
    return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


def insert(db: Database, vectors: np.ndarray, categories: list[str] | None = None,
           version: str = VERSION) -> list[int]:
    ids = []
    with db.write_session() as s:
        for i, v in enumerate(vectors):
            demo = Demo(name=f"d{i}", category=(categories or ["c"] * len(vectors))[i],
                        mesh_format="ply", content_hash=f"{version}-{i}",
                        n_vertices=3, n_faces=1, n_grasps=0, watertight=False)
            demo.mesh = DemoMesh(data=b"x")
            demo.features = DemoFeatures(descriptor=np.asarray(v, "<f4").tobytes(),
                                         descriptor_version=version, feature_version="")
            s.add(demo)
            s.flush()
            ids.append(demo.id)
    return ids


def test_migration_adds_column_index_and_round_trips(db: Database) -> None:
    insp = inspect(db.engine)
    assert "embedding" in {c["name"] for c in insp.get_columns("demo_features")}
    with db.engine.connect() as c:
        method = c.execute(text(
            "SELECT am.amname FROM pg_class i JOIN pg_am am ON am.oid = i.relam "
            "WHERE i.relname = :n"), {"n": vector_index.HNSW_INDEX}).scalar()
    assert method == "hnsw"
    migrate.downgrade(db.engine, "0001")
    assert "embedding" not in {c["name"] for c in inspect(db.engine).get_columns("demo_features")}
    migrate.upgrade(db.engine)
    assert "embedding" in {c["name"] for c in inspect(db.engine).get_columns("demo_features")}


def test_trigger_converts_float32_bytes_exactly(db: Database) -> None:
    special = [0.0, -0.0, 1e-45, -1e-45, 1.17549435e-38, 3.4e38, -3.4e38, 1.0, 0.1, -2.5]
    v = np.zeros(vector_index.DIM, dtype=np.float32)
    v[: len(special)] = special
    v[len(special):] = np.random.default_rng(0).normal(size=vector_index.DIM - len(special))
    [demo_id] = insert(db, v[None, :])
    with db.engine.connect() as c:
        back = c.execute(text("SELECT embedding::real[] FROM demo_features WHERE demo_id = :i"),
                         {"i": demo_id}).scalar()
    np.testing.assert_array_equal(np.asarray(back, dtype=np.float32), v)
    # an update of the blob refreshes the column; a blob of the wrong length clears it
    with db.write_session() as s:
        s.get(DemoFeatures, demo_id).descriptor = (v * np.float32(0.5)).tobytes()
    with db.engine.connect() as c:
        back = c.execute(text("SELECT embedding::real[] FROM demo_features")).scalar()
    np.testing.assert_array_equal(np.asarray(back, dtype=np.float32), v * np.float32(0.5))
    with db.write_session() as s:
        s.get(DemoFeatures, demo_id).descriptor = b"\0" * 12
    index = vector_index.PgVectorIndex(db, VERSION)
    assert index.missing() == 1
    assert vector_index.pg_index(db, VERSION) is None  # the in-memory index must take over


def test_queries_match_exact_search(db: Database) -> None:
    vectors = unit_rows(400, seed=1)
    ids = insert(db, vectors)
    exact = DemoIndex()
    exact.add_many(ids, vectors)
    hnsw = vector_index.pg_index(db, VERSION, ef_search=100)
    assert hnsw is not None and len(hnsw) == 400
    scan = vector_index.PgVectorIndex(db, VERSION, exact=True)
    queries = unit_rows(20, seed=2)
    hits = 0
    for q in queries:
        want = exact.query(q, 10)
        got_scan = scan.query(q.tobytes(), 10)
        assert [i for i, _ in got_scan] == [i for i, _ in want]
        np.testing.assert_allclose([d for _, d in got_scan], [d for _, d in want], atol=1e-5)
        got = hnsw.query(q.tobytes(), 10)
        assert [d for _, d in got] == sorted(d for _, d in got)
        hits += len({i for i, _ in got} & {i for i, _ in want})
    assert hits / (10 * len(queries)) >= 0.95  # an approximate index: near-exact at this size
    i0, d0 = hnsw.query(vectors[7].tobytes(), 1)[0]
    assert i0 == ids[7] and d0 == pytest.approx(0.0, abs=1e-6)


def test_filters_version_and_category(db: Database) -> None:
    vectors = unit_rows(60, seed=3)
    cats = ["mug" if i % 3 == 0 else "can" for i in range(60)]
    ids = insert(db, vectors, cats)
    old = insert(db, vectors[:5], version="old-version")
    index = vector_index.PgVectorIndex(db, VERSION)
    got = index.query(vectors[0].tobytes(), 8, category="mug")
    mugs = [i for i, c in zip(ids, cats, strict=True) if c == "mug"]
    assert len(got) == 8 and {i for i, _ in got} <= set(mugs)
    assert not {i for i, _ in index.query(vectors[0].tobytes(), 60)} & set(old)
    exact = DemoIndex()
    exact.add_many(mugs, vectors[[ids.index(i) for i in mugs]])
    assert [i for i, _ in got] == [i for i, _ in exact.query(vectors[0], 8)]


def test_service_retrieves_through_pgvector(pgvector: str, tmp_path) -> None:
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from tests.service.conftest import make_settings, post_demo, sphere_grasp, sphere_ply

    reset_schema(pgvector)
    settings = make_settings(tmp_path, database_url=pgvector)
    with TestClient(create_app(settings)) as client:
        runtime = client.app.state.graspdb  # type: ignore[attr-defined]
        assert isinstance(runtime.index, vector_index.PgVectorIndex)
        for r, cat in ((0.05, "ball"), (0.08, "big")):
            mesh = sphere_ply(r, 3)
            assert post_demo(client, mesh=mesh, grasps=[sphere_grasp(r)], name=f"s{r}",
                             category=cat).status_code == 201
        coarse = sphere_ply(0.05, 2)  # another mesh (content hash) of nearly the same shape
        assert post_demo(client, mesh=coarse, grasps=[sphere_grasp(0.05)], name="coarse",
                         category="box").status_code == 201
        body = client.post("/retrieve", files={"mesh": ("q.ply", sphere_ply(0.05, 3))},
                           data={"k": "3"}).json()
        assert body["count"] == 3
        first = body["candidates"][0]
        assert first["name"] == "s0.05" and first["distance"] == pytest.approx(0.0, abs=1e-5)
        assert [c["distance"] for c in body["candidates"]] == sorted(
            c["distance"] for c in body["candidates"])
        boxed = client.post("/retrieve", files={"mesh": ("q.ply", sphere_ply(0.05, 3))},
                            data={"k": "3", "category": "box"}).json()
        assert [c["name"] for c in boxed["candidates"]] == ["coarse"]


def test_combined_ranking_reranks_the_pgvector_shortlist(db: Database) -> None:
    """POST /retrieve's combined ranking on pgvector: with a prefilter covering every demo it
    equals the in-memory ranking over every demo; with a short prefilter it re-ranks only
    pgvector's SH shortlist."""
    from graspcore.rerank import RetrievalFeatures
    from service.catalog.features import descriptor_version, retrieval_version
    from service.catalog.index import MemoryIndex
    from service.catalog.retrieval import RetrievalTable, retrieve

    rng = np.random.default_rng(4)
    n = 40
    sh = unit_rows(n, seed=5)
    stats = np.abs(rng.normal(size=(n, 100))).astype(np.float32) + 0.01
    sil = np.abs(rng.normal(size=(n, 360))).astype(np.float32) * 5
    ids = insert(db, sh, ["a" if i % 2 else "b" for i in range(n)])
    with db.write_session() as s:
        for i, demo_id in enumerate(ids):
            row = s.get(DemoFeatures, demo_id)
            row.descriptor_version = descriptor_version()
            row.retrieval_stats, row.silhouettes = stats[i].tobytes(), sil[i].tobytes()
            row.retrieval_version = retrieval_version()
    table = RetrievalTable.load(db)
    assert len(table) == n
    query = RetrievalFeatures(sh=unit_rows(1, seed=6)[0], stats=stats[3] * 1.1,
                              silhouettes=sil[3].reshape(10, 36))
    pg = vector_index.PgVectorIndex(db, descriptor_version(), exact=True)
    memory = MemoryIndex.load(db)
    kw = {"descriptor": query.sh.tobytes(), "features": query, "k": 10}
    full = retrieve(db, pg, table, prefilter=n, **kw)
    here = retrieve(db, memory, table, **kw)
    assert [c.demo_id for c in full.candidates] == [c.demo_id for c in here.candidates]
    np.testing.assert_allclose([c.score for c in full.candidates],
                               [c.score for c in here.candidates], rtol=1e-5)
    assert full.novelty == here.novelty or (
        full.novelty is not None and here.novelty is not None
        and full.novelty.novel == here.novelty.novel
        and abs(full.novelty.score - here.novelty.score) < 1e-5)
    short = retrieve(db, pg, table, prefilter=5, **{**kw, "k": 3})
    shortlist = {i for i, _ in pg.query(query.sh.tobytes(), 5)}
    assert len(short.candidates) == 3 and {c.demo_id for c in short.candidates} <= shortlist
    assert {c.demo_id for c in full.candidates[:3]} - shortlist  # so the prefilter mattered
    assert len(retrieve(db, pg, table, prefilter=5, **kw).candidates) == 10  # at least k
    only_a = retrieve(db, pg, table, prefilter=n, category="a", **kw)
    assert {c.category for c in only_a.candidates} == {"a"}


def test_every_live_demo_is_found_after_many_deletes(db: Database) -> None:
    """Deleted rows stay in the HNSW graph until VACUUM and can cut the live ones off from its
    entry point (the test suite's pattern: the same few meshes posted and deleted hundreds of
    times, then a few new demos); the index then falls back to an exact scan, so a query is
    still complete."""
    from sqlalchemy import delete

    rng = np.random.default_rng(5)
    same = unit_rows(4, seed=12)
    ids = insert(db, same[rng.integers(0, 4, 800)], version=VERSION)
    with db.write_session() as s:
        s.execute(delete(Demo).where(Demo.id.in_(ids)))
    vectors = unit_rows(5, seed=13)
    keep = [insert_one(db, v, i) for i, v in enumerate(vectors)]  # new, after the deletes
    index = vector_index.PgVectorIndex(db, VERSION, ef_search=10)
    assert len(index) == len(keep)
    for i, v in zip(keep, vectors, strict=True):
        found = index.query(v, k=len(keep))
        assert sorted(d for d, _ in found) == sorted(keep), found
        assert found[0][0] == i and found[0][1] < 1e-5


def insert_one(db: Database, v: np.ndarray, i: int) -> int:
    with db.write_session() as s:
        demo = Demo(name=f"live{i}", category="c", mesh_format="ply", content_hash=f"live-{i}",
                    n_vertices=3, n_faces=1, n_grasps=0, watertight=False)
        demo.mesh = DemoMesh(data=b"x")
        demo.features = DemoFeatures(descriptor=np.asarray(v, "<f4").tobytes(),
                                     descriptor_version=VERSION, feature_version="")
        s.add(demo)
        s.flush()
        return int(demo.id)
