"""Issue 14, phase 2 (storage): /adapt uploads parsed before they are stored, capped anonymous
storage, meshes written once, demo ids never reused, results that keep their demo version."""

from __future__ import annotations

import json

from sqlalchemy import event, func, select

from service.jobs import store
from service.jobs.status import JobStatus
from service.storage.models import Adaptation, AdaptationMesh
from tests.service.conftest import REPO, assert_problem, configure, post_demo

LIBRARY = REPO / "seed_data" / "library"
MUG = "mug/mug_2007_00"
NEW_MUG = (LIBRARY / "mug" / "mug_2007_01.ply").read_bytes()


def _mug_demo(client) -> int:
    r = post_demo(client, mesh=(LIBRARY / f"{MUG}.ply").read_bytes(), filename="d.ply",
                  grasps=json.loads((LIBRARY / f"{MUG}.grasp.json").read_text()), name=MUG,
                  category="mug")
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _adapt(client, mesh: bytes = NEW_MUG, **data):
    return client.post("/adapt", files={"mesh": ("new.ply", mesh)},
                       data={k: str(v) for k, v in data.items()})


def _stored(client) -> tuple[int, int]:
    with client.app.state.graspdb.db.read_session() as s:
        return (s.scalar(select(func.count()).select_from(Adaptation)) or 0,
                s.scalar(select(func.count()).select_from(AdaptationMesh)) or 0)


def test_garbage_uploads_are_refused_before_anything_is_stored(client):
    for garbage in (b"\x00\x01garbage" * 1000, b"ply\nformat ascii 1.0\nelement vertex 9\n"):
        for wait in ("true", "false"):
            r = client.post("/adapt", files={"mesh": ("x.ply", garbage)}, data={"wait": wait})
            assert r.status_code == 422, r.text
            assert r.json()["type"].startswith("https://graspdb.dev/problems/mesh-")
    assert _stored(client) == (0, 0)


def test_anonymous_uploads_are_capped_per_client_oldest_finished_first(client):
    demo = _mug_demo(client)
    configure(client, anonymous_adapt_bytes_per_client=len(NEW_MUG) + 10)
    first = _adapt(client, k=1, demo_id=demo)
    assert first.status_code == 200, first.text
    second = _adapt(client, k=1, demo_id=demo)
    assert second.status_code == 200, second.text
    # the first made room for the second: one upload is all this client may keep
    assert_problem(client.get(f"/adaptations/{first.json()['id']}"), 404, "not-found")
    assert client.get(f"/adaptations/{second.json()['id']}").status_code == 200
    assert _stored(client) == (1, 1)
    with client.app.state.graspdb.db.read_session() as s:
        row = s.get(Adaptation, second.json()["id"])
        assert row.client == "testclient" and row.mesh_size == len(NEW_MUG)


def test_an_upload_larger_than_the_cap_is_429_and_not_stored(client):
    demo = _mug_demo(client)
    configure(client, anonymous_adapt_bytes=len(NEW_MUG) - 1)
    body = assert_problem(_adapt(client, k=1, demo_id=demo), 429, "storage-quota")
    assert "GRASPDB_ANONYMOUS_ADAPT_BYTES" in body["detail"]
    assert _stored(client) == (0, 0)


def test_a_request_with_an_api_key_is_not_capped(client):
    demo = _mug_demo(client)
    configure(client, anonymous_adapt_bytes=0, api_keys=["k1"])
    r = client.post("/adapt", files={"mesh": ("new.ply", NEW_MUG)},
                    data={"k": "1", "demo_id": str(demo)}, headers={"X-API-Key": "k1"})
    assert r.status_code == 200, r.text
    with client.app.state.graspdb.db.read_session() as s:
        assert s.get(Adaptation, r.json()["id"]).client is None


def test_the_mesh_is_written_once_status_updates_never_touch_it(client):
    demo = _mug_demo(client)
    engine = client.app.state.graspdb.db.engine
    statements: list[str] = []

    def _log(conn, cursor, statement, *args):
        statements.append(statement)

    event.listen(engine, "before_cursor_execute", _log)
    try:
        r = _adapt(client, k=1, demo_id=demo)
    finally:
        event.remove(engine, "before_cursor_execute", _log)
    assert r.status_code == 200, r.text
    touching = [s.split()[0].upper() for s in statements if "adaptation_meshes" in s
                and s.split()[0].upper() in ("INSERT", "UPDATE")]
    assert touching == ["INSERT"]
    assert any(s.upper().startswith("UPDATE ADAPTATIONS") for s in statements)  # status writes


def test_demo_ids_are_never_reused(client):
    first = _mug_demo(client)
    assert client.delete(f"/demos/{first}").status_code == 204
    second = _mug_demo(client)
    assert second > first


def test_a_demo_deleted_during_an_adaptation_leaves_a_consistent_stored_result(client,
                                                                                monkeypatch):
    """The delete lands while the pipeline runs (exactly then: from inside the call)."""
    from service.jobs import compute, pool

    demo = _mug_demo(client)
    runtime = client.app.state.graspdb
    real = pool.WorkerPool.run_sync

    def delete_then_run(self, fn, /, **kwargs):
        if fn is compute.adapt:
            assert client.delete(f"/demos/{demo}").status_code == 204
        return real(self, fn, **kwargs)

    monkeypatch.setattr(pool.WorkerPool, "run_sync", delete_then_run)
    r = _adapt(client, k=1, demo_id=demo)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] in ("succeeded", "failed") and body["demo_id"] is None
    if body["status"] == "succeeded":
        assert body["demo_name"] == MUG and len(body["demo_hash"]) == 64
    # the version used is in the result JSON itself, with the id it had
    version = body["result"]["demo"]
    assert version["id"] == demo == body["result"]["demo_id"]
    assert version["name"] == MUG and version["category"] == "mug"
    assert len(version["content_hash"]) == 64
    if body["status"] == "succeeded":
        assert version["content_hash"] == body["demo_hash"]
    stored = client.get(f"/adaptations/{body['id']}").json()
    assert stored["result"]["demo"] == version and stored["demo_id"] is None
    assert runtime.pool is not None


def test_a_demo_deleted_before_the_adaptation_used_it_is_409_demo_deleted(client, monkeypatch):
    """The delete lands after POST /adapt accepted demo_id (it existed then) and before the
    job loaded it: 409 demo-deleted, stored as the job's error (not the generic no-demos, not
    a 500); the OpenAPI document declares it."""
    from service.catalog import demos as catalog
    from service.jobs import runner

    demo = _mug_demo(client)
    real = catalog.load_candidates

    def delete_then_load(db, ranked, **kwargs):
        assert client.delete(f"/demos/{demo}").status_code == 204
        return real(db, ranked, **kwargs)

    monkeypatch.setattr(runner.catalog, "load_candidates", delete_then_load)
    body = assert_problem(_adapt(client, demo_id=demo), 409, "demo-deleted")
    assert str(demo) in body["detail"] and body["instance"].startswith("/adaptations/")
    stored = client.get(body["instance"]).json()
    assert stored["status"] == "error" and stored["error"]["type"].endswith("/demo-deleted")
    assert stored["result"] is None and stored["demo_id"] is None
    # without the race, the same request is the plain 404 of an unknown demo
    monkeypatch.setattr(runner.catalog, "load_candidates", real)
    assert_problem(_adapt(client, demo_id=demo), 404, "not-found")
    spec = client.get("/openapi.json").json()
    declared = spec["paths"]["/adapt"]["post"]["responses"]["409"]
    assert "Demo deleted before the adaptation used it" in declared["description"]


def test_finish_drops_a_demo_id_that_is_gone_or_holds_another_version(client):
    demo = _mug_demo(client)
    runtime = client.app.state.graspdb
    from service.jobs.requests import AdaptRequest

    for stored_hash, kept in (("0" * 64, None), (None, demo)):
        row = store.create(runtime.db, runtime.settings, data=b"x", fmt="ply",
                           request=AdaptRequest(k=1), client=None)
        with runtime.db.read_session() as s:
            real_hash = s.scalar(select(Adaptation.content_hash).where(Adaptation.id == row.id))
        assert real_hash == ""
        from service.storage.models import Demo

        with runtime.db.read_session() as s:
            current = s.get(Demo, demo).content_hash
        assert store.finish(runtime.db, row.id, status=JobStatus.SUCCEEDED, success=True,
                            demo_id=demo, demo_hash=stored_hash or current, demo_name=MUG)
        with runtime.db.read_session() as s:
            assert s.get(Adaptation, row.id).demo_id == kept
