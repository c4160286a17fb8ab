"""Upload, face and format limits: 413 / 422 / 415, never a 500."""

from __future__ import annotations

import json

import httpx
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from tests.service.conftest import BALL_GRASP, BALL_PLY, assert_problem, make_settings, post_demo


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """An app whose upload limit is 100 kB."""
    settings = make_settings(tmp_path_factory.mktemp("small"), max_upload_bytes=100_000)
    with TestClient(create_app(settings)) as c:
        yield c


def test_upload_over_the_byte_limit_is_413(small):
    big = BALL_PLY + b"\n" * 2_000_000  # 2 MB, over the 1 MB + 100 kB request limit
    body = assert_problem(post_demo(small, mesh=big), 413, "payload-too-large")
    assert str(small.app.state.settings.max_request_bytes) in body["detail"]
    # a file over the upload limit but within the request slack: refused by the upload check
    assert_problem(post_demo(small, mesh=BALL_PLY + b" " * 100_000), 413, "mesh-too-large")
    assert post_demo(small).status_code == 201


def test_chunked_body_over_the_limit_is_413_without_reading_it_all(small):
    """Drive the ASGI app directly, so we can count how much of the body it pulled."""
    import asyncio

    pulled = 0
    head = (b'--b\r\nContent-Disposition: form-data; name="mesh"; filename="a.ply"\r\n'
            b"Content-Type: application/octet-stream\r\n\r\n")

    async def receive():
        nonlocal pulled
        pulled += 1
        if pulled > 1000:  # 64 MB if it were all read
            return {"type": "http.request", "body": b"", "more_body": False}
        return {"type": "http.request", "body": head if pulled == 1 else b"x" * 65536,
                "more_body": True}

    sent = []

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
             "scheme": "http", "path": "/quality", "raw_path": b"/quality", "query_string": b"",
             "root_path": "", "server": ("t", 80), "client": ("c", 1),
             "headers": [(b"content-type", b"multipart/form-data; boundary=b"),
                         (b"transfer-encoding", b"chunked")]}
    asyncio.run(small.app(scope, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    assert start["status"] == 413
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    assert b"payload-too-large" in body
    limit_chunks = small.app.state.settings.max_request_bytes // 65536
    assert pulled <= limit_chunks + 3  # the server stopped reading right after the limit


def test_declared_content_length_over_the_limit_is_refused_at_once(small):
    transport = httpx.ASGITransport(app=small.app)
    import asyncio

    async def go():
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            return await c.post("/demos", content=b"x" * 1_200_000,
                                headers={"content-type": "multipart/form-data; boundary=b"})

    assert_problem(asyncio.run(go()), 413, "payload-too-large")


def test_too_many_faces_is_422(client):
    from tests.service.conftest import configure

    configure(client, max_faces=100)
    body = assert_problem(post_demo(client), 422, "mesh-too-many-faces")
    assert "1280" in body["detail"] and "100" in body["detail"]
    r = client.post("/quality", files={"mesh": ("b.ply", BALL_PLY)},
                    data={"grasp": json.dumps(BALL_GRASP)})
    assert_problem(r, 422, "mesh-too-many-faces")


@pytest.mark.parametrize("filename", ["ball.dae", "ball", "ball.ply.exe", "ball.3mf"])
def test_unknown_format_is_415(client, filename):
    assert_problem(post_demo(client, filename=filename), 415, "mesh-unsupported-format")
