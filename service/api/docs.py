"""``/docs`` (Swagger UI) and ``/redoc`` (ReDoc) with their assets served by this service.

FastAPI's own pages load Swagger UI, ReDoc, a favicon and Google fonts from CDNs, so they are
blank on a machine without internet access. The assets here come from the installed
``fastapi-offline`` package (MIT; it ships the Swagger UI 5 bundle, Apache-2.0, and the ReDoc 2
standalone bundle, MIT) and are served under :data:`ASSETS` with a long cache lifetime, their
URLs carrying the package version so that an upgrade is never served stale.
"""

from __future__ import annotations

import functools
import importlib.metadata
import importlib.resources
from pathlib import Path

from fastapi import FastAPI, HTTPException, Request
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import FileResponse, HTMLResponse, Response

CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data:; font-src 'self' data:; worker-src 'self' blob:; child-src blob:")
"""The pages' Content-Security-Policy: whatever the bundles try (ReDoc's Redocly logo comes from
its CDN), the browser loads nothing from another origin."""
ASSETS = f"/static/docs-{importlib.metadata.version('fastapi-offline')}"
FILES = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
         "redoc.standalone.js": "text/javascript", "favicon.png": "image/png"}


REDOCLY_LOGO = b'"https://cdn.redoc.ly/redoc/logo-mini.svg"'
"""The one remote URL in the ReDoc bundle (the sidebar's "API docs by Redocly" logo, hidden by
ReDoc itself when it fails to load): served as ``data:,`` so that it fails without a request."""


@functools.cache
def redoc_bundle() -> bytes:
    """The ReDoc standalone bundle with :data:`REDOCLY_LOGO` pointed at nothing."""
    return (asset_dir() / "redoc.standalone.js").read_bytes().replace(REDOCLY_LOGO, b'"data:,"')


def asset_dir() -> Path:
    """The folder of the installed Swagger UI and ReDoc bundles."""
    return Path(str(importlib.resources.files("fastapi_offline") / "static"))


def install(app: FastAPI) -> None:
    """Serve the docs pages at ``/docs`` and ``/redoc`` (create the app with both set to None)."""
    folder = asset_dir()
    openapi = app.openapi_url or "/openapi.json"
    redirect = "/docs/oauth2-redirect"

    @app.get(ASSETS + "/{name}", include_in_schema=False)
    def docs_asset(name: str) -> Response:
        if name not in FILES:
            raise HTTPException(404, f"no docs asset {name!r}")
        cache = {"Cache-Control": "public, max-age=31536000, immutable"}
        if name == "redoc.standalone.js":
            return Response(redoc_bundle(), media_type=FILES[name], headers=cache)
        return FileResponse(folder / name, media_type=FILES[name], headers=cache)

    @app.get("/docs", include_in_schema=False)
    def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        page = get_swagger_ui_html(
            openapi_url=root + openapi, title=f"{app.title} - Swagger UI",
            oauth2_redirect_url=root + redirect,
            swagger_js_url=f"{root}{ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{root}{ASSETS}/favicon.png",
            swagger_ui_parameters={"validatorUrl": None, **(app.swagger_ui_parameters or {})})
        page.headers["Content-Security-Policy"] = CSP
        return page

    @app.get(redirect, include_in_schema=False)
    def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        page = get_redoc_html(openapi_url=root + openapi, title=f"{app.title} - ReDoc",
                              redoc_js_url=f"{root}{ASSETS}/redoc.standalone.js",
                              redoc_favicon_url=f"{root}{ASSETS}/favicon.png",
                              with_google_fonts=False)
        page.headers["Content-Security-Policy"] = CSP
        return page
