"""Pictures: the browser page at ``/``, demo views, and PNG images of demos and adaptations.

The interactive views are HTML pages that load plotly.js from this service (``GET
/static/plotly-<version>.min.js``, the copy bundled with the installed plotly, cached by the
browser for a year since its URL names the version: no CDN, and each view is tens of kB instead of
the 4.8 MB of an embedded copy; ``graspdb`` CLI views stay self-contained). The images are PNGs
drawn by matplotlib. Both come from :mod:`graspcore.viz` via :mod:`service.render`,
drawn in the worker pool. PNGs are cached in memory (keyed by what they show) and carry an
ETag, so a page of thumbnails costs one drawing per demo.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
from collections import OrderedDict
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse

from service import render
from service import repository as repo
from service.deps import RuntimeDep
from service.problems import Problem, responses
from service.runtime import Runtime

router = APIRouter(tags=["views"])
page_router = APIRouter(tags=["views"])
"""``GET /``: the page itself holds no data (it calls the JSON endpoints), so it needs no key."""

STATIC = FilePath(__file__).resolve().parents[1] / "static"
DemoId = Annotated[int, Path(ge=1, le=2**31 - 1, description="Demo id.")]
AdaptationId = Annotated[str, Path(min_length=32, max_length=32, pattern="^[0-9a-f]{32}$")]
Size = Annotated[Literal["small", "large"], Query(
    description="small: a 208 px thumbnail; large: a 990 x 550 px figure.")]
CACHE_ENTRIES = 512
PNG: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/png": {}}, "description": "A PNG image."}}
HTML: dict[int | str, dict[str, Any]] = {
    200: {"content": {"text/html": {}},
          "description": "An HTML page (plotly.js from this service)."}}


PLOTLY_JS = f"/static/plotly-{importlib.metadata.version('plotly')}.min.js"
"""The versioned URL (read from the installed distribution: plotly is not imported here)."""


def plotly_js_url(request: Request) -> str:
    """Where this service's pages load plotly.js from (behind any proxy's ``root_path``)."""
    return str(request.scope.get("root_path", "")) + PLOTLY_JS


@page_router.get(PLOTLY_JS, include_in_schema=False)
def plotly_js() -> FileResponse:
    """plotly.js for the views (public library code, so open like ``/``), cached for a year."""
    from graspcore import viz

    return FileResponse(viz.plotly_js_file(), media_type="text/javascript",
                        headers={"Cache-Control": "public, max-age=31536000, immutable"})


@page_router.get("/", response_class=HTMLResponse, include_in_schema=False)
def index() -> HTMLResponse:
    """The browser page: demos with thumbnails, a mesh upload that runs /adapt, its view."""
    return HTMLResponse((STATIC / "index.html").read_text(encoding="utf-8"))


def _cache(request: Request) -> OrderedDict[str, bytes]:
    state = request.app.state
    if not hasattr(state, "graspdb_png_cache"):
        state.graspdb_png_cache = OrderedDict()
    cache: OrderedDict[str, bytes] = state.graspdb_png_cache
    return cache


def _key(*parts: Any) -> str:
    raw = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(raw).hexdigest()[:32]


async def _png(request: Request, runtime: Runtime, key: str, fn: Any, *args: Any) -> Response:
    etag = f'"{key}"'
    headers = {"ETag": etag, "Cache-Control": "no-cache"}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    cache = _cache(request)
    png = cache.get(key)
    if png is None:
        with runtime.pool.reserve():
            png = await runtime.pool.run(fn, *args, timeout=runtime.settings.cpu_timeout)
        cache[key] = png
        while len(cache) > CACHE_ENTRIES:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return Response(png, media_type="image/png", headers=headers)


# -- demos ------------------------------------------------------------------------------------
def _demo_inputs(runtime: Runtime, demo_id: int) -> dict[str, Any]:
    with runtime.db.read_session() as s:
        demo = repo.get_demo(s, demo_id=demo_id)
        found = repo.demo_mesh(s, demo_id=demo_id)
        if demo is None or found is None:
            raise Problem("not-found", f"no demo with id {demo_id}")
        return {"mesh": bytes(found[0]), "mesh_format": found[1], "name": demo.name,
                "category": demo.category, "content_hash": demo.content_hash,
                "grasps": [{"label": g.label, "contacts": g.contacts} for g in demo.grasps]}


def _demo_title(demo_id: int, d: dict[str, Any]) -> str:
    n = len(d["grasps"])
    return f"demo {demo_id}: {d['name']} [{d['category']}], {n} grasp{'s' if n != 1 else ''}"


@router.get("/demos/{demo_id}/view", response_class=HTMLResponse,
            responses={**HTML, **responses("not-found", "overloaded", "timeout")})
async def view_demo(request: Request, runtime: RuntimeDep, demo_id: DemoId) -> HTMLResponse:
    """Interactive 3-D view (HTML, plotly.js from this service) of a demo and its grasps."""
    d = await run_in_threadpool(_demo_inputs, runtime, demo_id)
    with runtime.pool.reserve():
        html = await runtime.pool.run(render.demo_figure, d["mesh"], d["mesh_format"],
                                      d["grasps"], runtime.limits, _demo_title(demo_id, d),
                                      "html", "large", plotly_js_url(request),
                                      timeout=runtime.settings.cpu_timeout)
    return HTMLResponse(html)


@router.get("/demos/{demo_id}/image.png", response_class=Response,
            responses={**PNG, **responses("not-found", "overloaded", "timeout")})
async def demo_image(request: Request, runtime: RuntimeDep, demo_id: DemoId,
                     size: Size = "small") -> Response:
    """PNG of a demo with its grasps (a thumbnail by default; cached, with an ETag)."""
    d = await run_in_threadpool(_demo_inputs, runtime, demo_id)
    key = _key("demo", demo_id, d["content_hash"], d["name"], d["category"], d["grasps"], size)
    return await _png(request, runtime, key, render.demo_figure, d["mesh"], d["mesh_format"],
                      d["grasps"], runtime.limits, _demo_title(demo_id, d), "png", size)


# -- adaptations ------------------------------------------------------------------------------
def adaptation_inputs(runtime: Runtime, adaptation_id: str) -> dict[str, Any]:
    """What :func:`service.render.adaptation_figure` needs about one stored adaptation."""
    with runtime.db.read_session() as s:
        row = repo.get_adaptation(s, adaptation_id=adaptation_id)
        if row is None:
            raise Problem("not-found", f"no adaptation with id {adaptation_id}")
        demo = None
        if row.demo_id is not None:
            found = repo.demo_mesh(s, demo_id=row.demo_id)
            stored = repo.get_demo(s, demo_id=row.demo_id)
            if found is not None and stored is not None:
                demo = {"mesh": bytes(found[0]), "mesh_format": found[1], "name": stored.name,
                        "grasps": [{"label": g.label, "contacts": g.contacts}
                                   for g in stored.grasps]}
        return {"id": row.id, "status": row.status, "demo_id": row.demo_id,
                "mesh": bytes(row.mesh_bytes), "mesh_format": row.mesh_format,
                "result": row.result, "options": row.options or {}, "demo": demo}


def adaptation_title(a: dict[str, Any]) -> str:
    return f"adaptation {a['id'][:8]} ({a['status']})"


@router.get("/adaptations/{adaptation_id}/image.png", response_class=Response,
            responses={**PNG, **responses("not-found", "overloaded", "timeout")})
async def adaptation_image(request: Request, runtime: RuntimeDep, adaptation_id: AdaptationId,
                           size: Size = "large") -> Response:
    """PNG of a stored adaptation: demo and new mesh, correspondence, contacts, friction cones."""
    a = await run_in_threadpool(adaptation_inputs, runtime, adaptation_id)
    key = _key("adaptation", a["id"], a["status"], a["demo_id"], size)
    return await _png(request, runtime, key, render.adaptation_figure, a["mesh"],
                      a["mesh_format"], a["demo"], a["result"], runtime.limits,
                      adaptation_title(a), "png", size, a["options"].get("friction"))


def install(app: Any, dependencies: list[Any]) -> None:
    """Mount the page (open) and the figure endpoints (behind ``dependencies``) on ``app``."""
    app.include_router(page_router)
    app.include_router(router, dependencies=dependencies)
