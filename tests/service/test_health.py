"""/livez, /readyz and the OpenAPI document."""

from __future__ import annotations

from service.storage import migrate


def test_livez_and_readyz(client):
    assert client.get("/livez").json()["status"] == "ok"
    r = client.get("/readyz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["revision"] == migrate.head_revision()
    assert body["demos"] == 0


def test_readyz_is_503_when_not_ready(client):
    runtime = client.app.state.graspdb
    runtime.ready = False
    try:
        r = client.get("/readyz")
        assert r.status_code == 503 and r.headers["retry-after"]
    finally:
        runtime.ready = True


def test_openapi_documents_every_route_and_problems(client):
    doc = client.get("/openapi.json").json()
    paths = doc["paths"]
    for path in ("/demos", "/demos/{demo_id}", "/demos/{demo_id}/mesh", "/demos/{demo_id}/grasps",
                 "/quality", "/livez", "/readyz"):
        assert path in paths
    post = paths["/demos"]["post"]
    assert {"409", "413", "415", "422", "401", "503"} <= set(post["responses"])
    assert "application/problem+json" in post["responses"]["409"]["content"]
    assert post["summary"] and paths["/demos"]["get"]["description"]
    assert client.get("/docs").status_code == 200
