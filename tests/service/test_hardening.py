"""Issue 14, phase 2 (HTTP hardening): no Host reflection, HEAD, /readyz details behind the
read key, a deadline on request bodies."""

from __future__ import annotations

import asyncio
import json
from typing import Any

from service.api.middleware import BodyDeadline
from tests.service.conftest import configure


def test_the_host_header_is_never_reflected_in_a_redirect(client):
    for path in ("/demos/", "/docs/", "/livez/"):
        r = client.get(path, headers={"Host": "evil.example"}, follow_redirects=False)
        assert "evil.example" not in r.headers.get("location", ""), (path, r.headers)
        assert r.status_code == 404


def test_head_answers_on_get_routes_without_a_body(client):
    for path in ("/livez", "/readyz", "/demos", "/openapi.json"):
        got, head = client.get(path), client.head(path)
        assert head.status_code == got.status_code == 200, path
        assert head.content == b""
        assert head.headers["content-type"] == got.headers["content-type"]
    assert client.head("/demos/999999").status_code == 404
    assert client.head("/adapt").status_code == 405  # POST only


def test_readyz_details_need_the_read_key_when_reads_need_one(client):
    assert client.get("/readyz").json()["revision"]  # open by default
    configure(client, api_keys=["k1"], require_key_for_reads=True)
    anonymous = client.get("/readyz")
    assert anonymous.status_code == 200
    assert anonymous.json() == {"status": "ok", "detail": "", "demos": None, "revision": None}
    keyed = client.get("/readyz", headers={"X-API-Key": "k1"}).json()
    assert keyed["revision"] and keyed["demos"] == 0


def test_a_body_that_does_not_arrive_in_time_is_408_and_the_app_sees_a_disconnect():
    seen: list[Any] = []
    sent: list[dict[str, Any]] = []

    async def app(scope, receive, send):
        seen.append(await receive())
        seen.append(await receive())  # never completes: the client trickles
        await send({"type": "http.response.start", "status": 200, "headers": []})

    async def trickle():
        if not seen:
            return {"type": "http.request", "body": b"x", "more_body": True}
        await asyncio.sleep(3600)

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "method": "POST", "path": "/demos", "headers": []}
    asyncio.run(asyncio.wait_for(BodyDeadline(app, 0.2)(scope, trickle, send), 10))
    assert seen[-1] == {"type": "http.disconnect"}
    assert sent[0]["status"] == 408 and len([m for m in sent if m["type"].endswith("start")]) == 1
    body = json.loads(b"".join(m.get("body", b"") for m in sent[1:]))
    assert body["type"].endswith("/request-timeout") and "GRASPDB_BODY_TIMEOUT" in body["detail"]


def test_an_answer_before_the_body_arrived_closes_the_connection():
    sent: list[dict[str, Any]] = []

    async def app(scope, receive, send):  # e.g. 401 from a dependency, body never read
        await send({"type": "http.response.start", "status": 401,
                    "headers": [(b"connection", b"keep-alive")]})
        await send({"type": "http.response.body", "body": b"{}"})

    async def receive():
        await asyncio.sleep(3600)

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "method": "POST", "path": "/demos",
             "headers": [(b"content-length", b"1000000")]}
    asyncio.run(BodyDeadline(app, 60)(scope, receive, send))
    assert sent[0]["headers"] == [(b"connection", b"close")]
