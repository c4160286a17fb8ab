"""Pictures: the pages at ``/`` and ``/author``, demo views, PNG images of demos and adaptations.

The interactive views are HTML pages that load plotly.js from this service (``GET
/static/plotly-<version>.min.js``, the copy bundled with the installed plotly, cached by the
browser for a year since its URL names the version: no CDN, and each view is tens of kB instead of
the 4.8 MB of an embedded copy; ``graspdb`` CLI views stay self-contained). The images are PNGs
drawn by matplotlib. Both come from :mod:`graspcore.viz` via :mod:`service.jobs.figures`,
drawn in the worker pool. PNGs are cached in memory (keyed by what they show) and carry an
ETag, so a page of thumbnails costs one drawing per demo.
"""

from __future__ import annotations

from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse

from service.api.deps import RuntimeDep
from service.api.figures import (
    PLOTLY_JS,
    adaptation_view,
    cache_key,
    demo_title,
    draw,
    plotly_js_url,
    png_response,
)
from service.api.problems import responses
from service.catalog import demos as catalog
from service.jobs import figures
from service.problems import Problem

router = APIRouter(tags=["views"])
page_router = APIRouter(tags=["views"])
"""``GET /``: the page itself holds no data (it calls the JSON endpoints), so it needs no key."""

STATIC = FilePath(__file__).resolve().parents[1] / "static"
DemoId = Annotated[int, Path(ge=1, le=2**31 - 1, description="Demo id.")]
AdaptationId = Annotated[str, Path(min_length=32, max_length=32, pattern="^[0-9a-f]{32}$")]
Size = Annotated[Literal["small", "large"], Query(
    description="small: a 208 px thumbnail; large: a 990 x 550 px figure.")]
PNG: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/png": {}}, "description": "A PNG image."}}
HTML: dict[int | str, dict[str, Any]] = {
    200: {"content": {"text/html": {}},
          "description": "An HTML page (plotly.js from this service)."}}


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


@page_router.get("/author", response_class=HTMLResponse, include_in_schema=False)
def author(request: Request) -> HTMLResponse:
    """The demo-authoring page: place contacts on a mesh, see their quality, save a demo."""
    html = (STATIC / "author.html").read_text(encoding="utf-8")
    return HTMLResponse(html.replace("__PLOTLY_JS__", plotly_js_url(request)))


@router.get("/demos/{demo_id}/view", response_class=HTMLResponse,
            responses={**HTML, **responses("not-found", "overloaded", "timeout")})
async def view_demo(request: Request, runtime: RuntimeDep, demo_id: DemoId) -> HTMLResponse:
    """Interactive 3-D view (HTML, plotly.js from this service) of a demo and its grasps."""
    d = await run_in_threadpool(catalog.load_demo, runtime.db, demo_id)
    html = await draw(runtime, figures.demo_figure, data=d.mesh, fmt=d.mesh_format,
                      grasps=d.grasps_json(), title=demo_title(d), kind="html", size="large",
                      plotlyjs=plotly_js_url(request))
    return HTMLResponse(html)


@router.get("/demos/{demo_id}/image.png", response_class=Response,
            responses={**PNG, **responses("not-found", "overloaded", "timeout")})
async def demo_image(request: Request, runtime: RuntimeDep, demo_id: DemoId,
                     size: Size = "small") -> Response:
    """PNG of a demo with its grasps (a thumbnail by default; cached, with an ETag)."""
    d = await run_in_threadpool(catalog.load_demo, runtime.db, demo_id)
    key = cache_key("demo", demo_id, d.content_hash, d.name, d.category, d.grasps_json(), size)
    return await png_response(request, runtime, key, figures.demo_figure, data=d.mesh,
                              fmt=d.mesh_format, grasps=d.grasps_json(), title=demo_title(d),
                              size=size)


@router.get("/adaptations/{adaptation_id}/image.png", response_class=Response,
            responses={**PNG, **responses("not-found", "overloaded", "timeout")})
async def adaptation_image(request: Request, runtime: RuntimeDep, adaptation_id: AdaptationId,
                           size: Size = "large") -> Response:
    """PNG of a stored adaptation: demo and new mesh, correspondence, contacts, friction cones."""
    a = await run_in_threadpool(adaptation_view, runtime, adaptation_id)
    key = cache_key("adaptation", a.id, a.status, a.demo_id, size)
    return await png_response(request, runtime, key, figures.adaptation_figure, data=a.mesh,
                              fmt=a.mesh_format, demo=a.demo, result=a.result,
                              title=f"adaptation {a.id[:8]} ({a.status})", size=size,
                              friction=a.friction)


@router.get("/adaptations/{adaptation_id}/filmstrip.png", response_class=Response,
            responses={200: {"content": {"image/png": {}},
                             "description": "One simulated trial, a frame per phase end."},
                       **responses("not-found")})
def adaptation_filmstrip(runtime: RuntimeDep, adaptation_id: AdaptationId) -> Response:
    """The filmstrip PNG of an adaptation run with ``simulate=N`` (trial 0 of its gripper
    grasp); 404 when there is none (no simulation, or rendering unavailable: the result's
    ``simulation.filmstrip_status`` says why)."""
    a = adaptation_view(runtime, adaptation_id)
    if a.filmstrip is None:
        sim = (a.result or {}).get("simulation")
        why = ("the adaptation has not finished" if a.result is None else
               "it was not simulated (simulate=0)" if not sim else
               str(sim.get("skipped") or sim.get("filmstrip_status") or "none was rendered"))
        raise Problem("not-found", f"no filmstrip for adaptation {adaptation_id}: {why}")
    return Response(a.filmstrip, media_type="image/png")


def install(app: Any, dependencies: list[Any]) -> None:
    """Mount the page (open) and the figure endpoints (behind ``dependencies``) on ``app``."""
    app.include_router(page_router)
    app.include_router(router, dependencies=dependencies)
