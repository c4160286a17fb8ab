"""What the figure endpoints share: their inputs from the catalog, plotly.js, the PNG cache.

The figures are drawn in the worker pool by :mod:`service.jobs.figures`; PNGs are cached in
memory (keyed by what they show) and carry an ETag, so a page of thumbnails costs one drawing
per demo.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from fastapi import Request, Response

from service.catalog import demos as catalog
from service.catalog.records import StoredDemo
from service.jobs import figures
from service.problems import Problem
from service.runtime import Runtime
from service.storage import repository as repo

CACHE_ENTRIES = 512
PLOTLY_JS = f"/static/plotly-{importlib.metadata.version('plotly')}.min.js"
"""The versioned URL (read from the installed distribution: plotly is not imported here)."""


def plotly_js_url(request: Request) -> str:
    """Where this service's pages load plotly.js from (behind any proxy's ``root_path``)."""
    return str(request.scope.get("root_path", "")) + PLOTLY_JS


def _cache(request: Request) -> OrderedDict[str, bytes]:
    state = request.app.state
    if not hasattr(state, "graspdb_png_cache"):
        state.graspdb_png_cache = OrderedDict()
    cache: OrderedDict[str, bytes] = state.graspdb_png_cache
    return cache


def cache_key(*parts: Any) -> str:
    raw = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(raw).hexdigest()[:32]


async def draw(runtime: Runtime, fn: Any, **kwargs: Any) -> Any:
    """One figure drawn in the worker pool (``fn`` from :mod:`service.jobs.figures`)."""
    with runtime.pool.reserve():
        return await runtime.pool.run(fn, timeout=runtime.settings.cpu_timeout,
                                      limits=runtime.limits, **kwargs)


async def png_response(request: Request, runtime: Runtime, key: str, fn: Any,
                       **kwargs: Any) -> Response:
    """A PNG drawn once per ``key`` (cached, with an ETag; 304 when the client has it)."""
    etag = f'"{key}"'
    headers = {"ETag": etag, "Cache-Control": "no-cache"}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    cache = _cache(request)
    png = cache.get(key)
    if png is None:
        png = await draw(runtime, fn, kind="png", **kwargs)
        cache[key] = png
        while len(cache) > CACHE_ENTRIES:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return Response(png, media_type="image/png", headers=headers)


def demo_title(demo: StoredDemo) -> str:
    n = len(demo.grasps)
    return (f"demo {demo.demo_id}: {demo.name} [{demo.category}], "
            f"{n} grasp{'s' if n != 1 else ''}")


@dataclass(frozen=True)
class AdaptationView:
    """What a figure of one stored adaptation needs (the chosen demo from the catalog)."""

    id: str
    status: str
    demo_id: int | None
    mesh: bytes
    mesh_format: str
    result: dict[str, Any] | None
    friction: float | None
    demo: StoredDemo | None
    filmstrip: bytes | None = None
    """The filmstrip PNG of the adaptation's simulated trial 0 (``simulate=N``), if rendered."""

    async def html(self, runtime: Runtime, request: Request) -> str:
        """The interactive view (plotly.js loaded from this service); with a simulation, its
        success rate in the title and, below the plot, the filmstrip of one trial."""
        title = f"adaptation {self.id}: {self.status}" + (
            f", from demo {self.demo_id}" if self.demo_id else "")
        html: str = await draw(runtime, figures.adaptation_figure, data=self.mesh,
                               fmt=self.mesh_format, demo=self.demo, result=self.result,
                               title=title, kind="html", size="large", friction=self.friction,
                               plotlyjs=plotly_js_url(request))
        block = simulation_block((self.result or {}).get("simulation"), self.filmstrip)
        if block:
            html = html.replace("</body>", block + "</body>", 1)
        return html


def simulation_block(sim: dict[str, Any] | None, filmstrip: bytes | None) -> str:
    """HTML below an adaptation's plot: the simulated success and the filmstrip (embedded as a
    data URI, so the page needs no second authenticated request), or why there is none."""
    import base64
    import html as html_lib

    from graspcore.viz import simulation_title

    if not sim:
        return ""
    line = html_lib.escape(simulation_title(sim))
    if sim.get("skipped"):
        line += ": " + html_lib.escape(str(sim["skipped"]))
    parts = [f'<section id="graspdb-simulation" style="font-family:sans-serif;margin:8px">'
             f"<h3>Physical validation</h3><p>{line}</p>"]
    if filmstrip:
        src = "data:image/png;base64," + base64.b64encode(filmstrip).decode("ascii")
        parts.append(f'<img id="graspdb-filmstrip" alt="filmstrip of simulated trial 0" '
                     f'style="max-width:100%" src="{src}">')
    elif not sim.get("skipped"):
        why = sim.get("filmstrip_status") or "no filmstrip was rendered"
        parts.append(f"<p>No filmstrip: {html_lib.escape(str(why))}.</p>")
    parts.append("</section>")
    return "".join(parts)


def adaptation_view(runtime: Runtime, adaptation_id: str) -> AdaptationView:
    """One stored adaptation and its chosen demo (404 ``not-found``)."""
    with runtime.db.read_session() as s:
        row = repo.get_adaptation(s, adaptation_id=adaptation_id)
        if row is None or row.kind == "simulate":
            raise Problem("not-found", f"no adaptation with id {adaptation_id}")
        demo = None
        if row.demo_id is not None:
            try:
                demo = catalog.load_demo(runtime.db, row.demo_id, session=s)
            except Problem:
                demo = None  # deleted since
        return AdaptationView(id=row.id, status=row.status, demo_id=row.demo_id,
                              mesh=repo.adaptation_mesh(s, adaptation_id=row.id) or b"",
                              mesh_format=row.mesh_format,
                              result=row.result, friction=(row.options or {}).get("friction"),
                              demo=demo,
                              filmstrip=repo.adaptation_filmstrip(s, adaptation_id=row.id))
