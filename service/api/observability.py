"""Structured JSON logs with a request id, and Prometheus metrics at ``/metrics``.

Every request gets an id: the client's ``X-Request-ID`` when it is a short token of safe
characters, otherwise a fresh uuid4 hex. It is echoed in the response's ``X-Request-ID`` header
and attached to every log record written while the request runs (a context variable), so one
request's access line, warnings and tracebacks can be found together.

Logs are one JSON object per line (``ts``, ``level``, ``logger``, ``msg``, ``request_id`` and any
``extra`` fields), or with ``fmt="text"`` (``graspdb serve`` on a terminal) one readable line
(``12:00:01 info  graspdb.service: msg  request_id=... key=value``); neither carries uvicorn's
terminal colour codes (its ``color_message`` extra). Request headers are never logged, and the
formatter replaces any configured API key that still reaches a line (a message, a traceback, a
request id) with ``***``.

Metrics (prometheus-client, one registry per application):

- ``graspdb_http_requests_total{method, route, status}``
- ``graspdb_http_request_duration_seconds{method, route}`` (histogram)
- ``graspdb_pool_workers``, ``graspdb_pool_capacity``, ``graspdb_pool_in_use`` and
  ``graspdb_pool_queue_depth`` (reservations beyond the workers, i.e. tasks waiting), read at
  scrape time; the same ``graspdb_write_pool_*`` for the demo writes' lane
- ``graspdb_task_seconds{task}`` (histogram): wall time of each worker task (mesh_facts,
  prepare_demo, quality, query_descriptor, adapt, ...) as the parent sees it
- ``graspdb_pipeline_stage_seconds{stage}`` (histogram): the adaptation pipeline's own per-stage
  totals (upright, new_features, correspond, adapt, ...)

``route`` is the route template (``/demos/{demo_id}``), or ``unmatched``, so hostile paths cannot
grow the label set.

With several API processes (``graspdb serve --workers N`` sets ``PROMETHEUS_MULTIPROC_DIR`` to a
fresh folder for them) the counters and histograms are prometheus-client's multiprocess ones:
any process's ``/metrics`` reports the sum over all of them. The pool gauges are then read from
the scraped process only and carry its ``pid`` as a label.
"""

from __future__ import annotations

import contextvars
import json
import logging
import os
import re
import time
import uuid
from collections.abc import Iterable
from datetime import UTC, datetime
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import Response
from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Histogram,
    generate_latest,
)
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector
from starlette.types import ASGIApp, Message, Receive, Scope, Send

request_id_var: contextvars.ContextVar[str] = contextvars.ContextVar("graspdb_request_id",
                                                                     default="")
_SAFE_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_STANDARD = set(vars(logging.makeLogRecord({}))) | {"message", "asctime", "taskName",
                                                   "color_message"}  # uvicorn's ANSI copy
access_log = logging.getLogger("graspdb.access")
LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
                   120.0)


# -- logging ----------------------------------------------------------------------------------
class JsonFormatter(logging.Formatter):
    """One JSON object per record: ts, level, logger, msg, request_id, extras, exc.

    ``keys`` (the configured API keys) are replaced by ``***`` anywhere in the finished line,
    whichever field carried them (a message, a traceback, a client-chosen request id).
    """

    def __init__(self, keys: Iterable[str] = ()) -> None:
        super().__init__()
        self.keys = sorted({k for k in keys if k}, key=len, reverse=True)

    def format(self, record: logging.LogRecord) -> str:
        line = self._format(record)
        for key in self.keys:
            line = line.replace(key, "***")
        return line

    def _format(self, record: logging.LogRecord) -> str:
        body: dict[str, Any] = {
            "ts": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        rid = getattr(record, "request_id", "") or request_id_var.get()
        if rid:
            body["request_id"] = rid
        for key, value in vars(record).items():
            if key not in _STANDARD and key not in body and key != "request_id":
                body[key] = value
        if record.exc_info:
            body["exc"] = self.formatException(record.exc_info)
        return json.dumps(body, default=str)


class TextFormatter(JsonFormatter):
    """One readable line per record (for a terminal): local time, level, logger, message, then
    the request id and extras as ``key=value``; a traceback on the lines below. Keys are
    redacted as in :class:`JsonFormatter`."""

    def _format(self, record: logging.LogRecord) -> str:
        when = datetime.fromtimestamp(record.created).strftime("%H:%M:%S")
        line = f"{when} {record.levelname.lower():<7} {record.name}: {record.getMessage()}"
        extras = {}
        rid = getattr(record, "request_id", "") or request_id_var.get()
        if rid:
            extras["request_id"] = rid
        for key, value in vars(record).items():
            if key not in _STANDARD and key != "request_id":
                extras[key] = value
        if extras:
            line += "  " + " ".join(f"{k}={v}" for k, v in extras.items())
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


def uvicorn_log_config(level: str = "info", keys: Iterable[str] = (),
                       fmt: str = "json") -> dict[str, Any]:
    """A ``logging.config.dictConfig`` for ``uvicorn.run(log_config=...)``: JSON lines on
    stderr, or with ``fmt="text"`` readable ones (:class:`TextFormatter`).

    uvicorn's own access log is dropped (the middleware writes one access line per request
    with its id, route and duration instead).
    """
    if fmt not in ("json", "text"):
        raise ValueError(f"log format must be json or text, got {fmt!r}")
    handler = {"class": "logging.StreamHandler", "formatter": fmt,
               "stream": "ext://sys.stderr"}
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"json": {"()": JsonFormatter, "keys": list(keys)},
                       "text": {"()": TextFormatter, "keys": list(keys)}},
        "handlers": {"default": handler},
        "loggers": {
            "uvicorn": {"handlers": ["default"], "level": level.upper(), "propagate": False},
            "uvicorn.error": {"level": level.upper()},
            "uvicorn.access": {"handlers": [], "level": "CRITICAL", "propagate": False},
            "graspdb": {"handlers": ["default"], "level": level.upper(), "propagate": False},
        },
    }


# -- metrics ----------------------------------------------------------------------------------
class PoolCollector(Collector):
    """Pool gauges read from the running application at scrape time."""

    def __init__(self, app: FastAPI, *, per_process: bool = False) -> None:
        self.app = app
        self.per_process = per_process  # label each gauge with this process's pid

    def collect(self) -> Iterable[GaugeMetricFamily]:
        runtime = getattr(self.app.state, "graspdb", None)
        for prefix, pool in (("graspdb_pool", getattr(runtime, "pool", None)),
                             ("graspdb_write_pool", getattr(runtime, "write_pool", None))):
            if pool is not None:
                yield from self._gauges(prefix, pool)

    def _gauges(self, prefix: str, pool: Any) -> Iterable[GaugeMetricFamily]:
        in_use = pool.in_use
        for suffix, doc, value in (
            ("workers", "Worker processes.", pool.size),
            ("capacity", "Reservations admitted at once (workers plus queue).",
             pool.capacity),
            ("in_use", "Reservations held now.", in_use),
            ("queue_depth", "Reservations beyond the workers (tasks waiting for one).",
             max(0, in_use - pool.size)),
        ):
            name = f"{prefix}_{suffix}"
            if self.per_process:
                family = GaugeMetricFamily(name, doc, labels=["pid"])
                family.add_metric([str(os.getpid())], value)
                yield family
            else:
                yield GaugeMetricFamily(name, doc, value=value)


class Metrics:
    """The application's metric families in their own registry."""

    def __init__(self, app: FastAPI) -> None:
        self.multiprocess = bool(os.environ.get("PROMETHEUS_MULTIPROC_DIR"))
        self.registry = CollectorRegistry()  # what /metrics exposes
        # multiprocess: the values live in the shared folder and the collector reads them all
        own = None if self.multiprocess else self.registry
        self.requests = Counter("graspdb_http_requests", "HTTP requests answered.",
                                ["method", "route", "status"], registry=own)
        self.latency = Histogram("graspdb_http_request_duration_seconds",
                                 "Time from request start to the end of the response.",
                                 ["method", "route"], buckets=LATENCY_BUCKETS, registry=own)
        self.task_seconds = Histogram("graspdb_task_seconds",
                                      "Wall time of one worker task, by task.",
                                      ["task"], buckets=LATENCY_BUCKETS, registry=own)
        self.stage_seconds = Histogram("graspdb_pipeline_stage_seconds",
                                       "Seconds per adaptation pipeline stage.",
                                       ["stage"], buckets=LATENCY_BUCKETS, registry=own)
        if self.multiprocess:
            from prometheus_client import multiprocess

            multiprocess.MultiProcessCollector(self.registry)
        self.registry.register(PoolCollector(app, per_process=self.multiprocess))

    def observe_task(self, task: str, seconds: float) -> None:
        self.task_seconds.labels(task=task).observe(seconds)

    def observe_stages(self, seconds: dict[str, Any] | None) -> None:
        for stage, value in (seconds or {}).items():
            if stage != "total" and isinstance(value, int | float):
                self.stage_seconds.labels(stage=str(stage)).observe(float(value))


def metrics_of(app: Any) -> Metrics | None:
    return getattr(getattr(app, "state", None), "metrics", None)


# -- the middleware ---------------------------------------------------------------------------
class RequestObservability:
    """ASGI middleware: request id, one JSON access line, request count and latency."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        presented = ""
        for name, value in scope.get("headers", []):
            if name == b"x-request-id":
                presented = value.decode("latin-1")
                break
        rid = presented if _SAFE_ID.match(presented) else uuid.uuid4().hex
        token = request_id_var.set(rid)
        status = 500
        t0 = time.perf_counter()

        async def send_with_id(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], (b"x-request-id", rid.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            seconds = time.perf_counter() - t0
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            method = scope.get("method", "")
            self.metrics.requests.labels(method=method, route=route, status=str(status)).inc()
            self.metrics.latency.labels(method=method, route=route).observe(seconds)
            access_log.info("%s %s %d", method, route, status, extra={
                "method": method, "route": route, "path": scope.get("path", ""),
                "status": status, "ms": round(1e3 * seconds, 2)})
            request_id_var.reset(token)


def install(app: FastAPI, reader_key: Any) -> Metrics:
    """Add the middleware (outermost, so 413s from the body limit count) and ``GET /metrics``."""
    metrics = Metrics(app)
    app.state.metrics = metrics

    async def prometheus_metrics(request: Request) -> Response:
        """Prometheus text exposition of the service's metrics."""
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    app.add_api_route("/metrics", prometheus_metrics, methods=["GET"], tags=["health"],
                      include_in_schema=True, dependencies=[reader_key],
                      response_class=Response)
    app.add_middleware(RequestObservability, metrics=metrics)
    return metrics
