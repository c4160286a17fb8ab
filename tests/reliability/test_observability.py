"""Structured JSON logs with a request id, and Prometheus metrics at /metrics."""

from __future__ import annotations

import json
import logging
import time

import httpx

from service.api.observability import JsonFormatter, request_id_var
from tests.reliability.conftest import AUTH
from tests.reliability.writes import post_demo, query_mesh


def _log_lines(server) -> list[dict]:
    out = []
    for line in server.log().splitlines():
        if line.startswith("{"):
            out.append(json.loads(line))
    return out


def test_every_request_gets_an_id_echoed_and_logged(server):
    r = httpx.get(server.base + "/demos", headers={"X-Request-ID": "trace-abc.123"})
    assert r.headers["x-request-id"] == "trace-abc.123"
    hostile = httpx.get(server.base + "/demos", headers={"X-Request-ID": "bad id <script>" * 10})
    fresh = hostile.headers["x-request-id"]
    assert len(fresh) == 32 and int(fresh, 16) >= 0  # replaced by a uuid4 hex
    deadline = time.monotonic() + 10  # the access line is written after the response is sent
    while time.monotonic() < deadline:
        lines = _log_lines(server)
        if any(x.get("request_id") == fresh for x in lines):
            break
        time.sleep(0.1)
    mine = [x for x in lines if x.get("request_id") == "trace-abc.123"]
    assert mine and mine[-1]["route"] == "/demos" and mine[-1]["status"] == 200
    assert mine[-1]["logger"] == "graspdb.access" and mine[-1]["ms"] >= 0
    assert any(x.get("request_id") == fresh for x in lines)


def test_metrics_count_routes_latency_pool_and_stages(server):
    with server.client(headers=AUTH) as c:
        demo = post_demo(c, 300, "metrics-demo")
        assert demo.status_code == 201, demo.text
        r = c.post("/adapt", files={"mesh": ("q.ply", query_mesh(30))},
                   data={"demo_id": str(demo.json()["id"])})
        assert r.status_code == 200, r.text
        c.get("/demos/999999")
        c.get("/no/such/path/" + "x" * 50)
        text = c.get("/metrics").text
    samples = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            key, value = line.rsplit(" ", 1)
            samples[key] = float(value)
    assert samples['graspdb_http_requests_total{method="POST",route="/demos",status="201"}'] >= 1
    assert samples['graspdb_http_requests_total{method="GET",route="/demos/{demo_id}",'
                   'status="404"}'] >= 1
    assert not any("/no/such/path" in k for k in samples)  # unmatched paths share one label
    assert samples['graspdb_http_requests_total{method="GET",route="unmatched",status="404"}'] >= 1
    assert samples['graspdb_http_request_duration_seconds_count{method="POST",route="/adapt"}'] >= 1
    assert samples["graspdb_pool_workers"] == 1 and samples["graspdb_pool_capacity"] == 17
    assert samples["graspdb_pool_queue_depth"] == 0
    # the demo writes' own lane (defaults: 1 worker, 4 queued)
    assert samples["graspdb_write_pool_workers"] == 1
    assert samples["graspdb_write_pool_capacity"] == 5
    assert samples['graspdb_task_seconds_count{task="prepare_demo"}'] >= 1
    assert samples['graspdb_task_seconds_count{task="adapt"}'] >= 1
    stages = {k for k in samples if k.startswith("graspdb_pipeline_stage_seconds_count")}
    assert any('stage="correspond"' in k for k in stages), stages


def test_json_formatter_carries_the_request_id_and_redacts_keys():
    fmt = JsonFormatter(keys=["k3y-secret"])
    token = request_id_var.set("rid-1")
    try:
        try:
            raise ValueError("bad k3y-secret inside")
        except ValueError:
            record = logging.LogRecord("graspdb.x", logging.ERROR, __file__, 1,
                                       "saw %s", ("k3y-secret",), exc_info=True)
            record.__dict__["exc_info"] = __import__("sys").exc_info()
        line = fmt.format(record)
    finally:
        request_id_var.reset(token)
    body = json.loads(line)
    assert body["request_id"] == "rid-1" and body["level"] == "error"
    assert body["msg"] == "saw ***" and "ValueError" in body["exc"]
    assert "k3y-secret" not in line
