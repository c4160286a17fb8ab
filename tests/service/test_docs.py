"""/docs and /redoc work offline: every URL the pages load is this service's, and it serves them."""

from __future__ import annotations

import re

import pytest

from service.api.docs import ASSETS, FILES

URL = re.compile(r"""(?:src|href|url)\s*[:=]\s*['"]([^'"]+)['"]""")


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_only_local_assets(client, page):
    r = client.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    urls = URL.findall(r.text)
    assert urls, r.text
    assert not [u for u in urls if "//" in u], urls  # no CDN, no fonts, no absolute URL
    assert any(u.startswith(ASSETS) for u in urls)
    for url in urls:
        got = client.get(url)
        assert got.status_code == 200, url
        assert len(got.content) > 100, url
    assert "/openapi.json" in r.text
    assert "default-src 'self'" in r.headers["content-security-policy"]


def test_docs_assets_are_the_bundles_and_cached(client):
    for name, media in FILES.items():
        r = client.get(f"{ASSETS}/{name}")
        assert r.status_code == 200 and r.headers["content-type"].startswith(media)
        assert "immutable" in r.headers["cache-control"]
    assert b"SwaggerUIBundle" in client.get(f"{ASSETS}/swagger-ui-bundle.js").content
    redoc = client.get(f"{ASSETS}/redoc.standalone.js").content
    assert b"Redoc" in redoc and b"cdn.redoc.ly" not in redoc
    assert client.get(f"{ASSETS}/../settings.py").status_code == 404
    assert client.get(f"{ASSETS}/core.py").status_code == 404
    assert client.get("/docs/oauth2-redirect").status_code == 200
