"""The page at / in a real browser: headless Chromium (WebGL through SwiftShader) on a live server.

A uvicorn process on a free loopback port serves a temporary SQLite database seeded with one
small demo. Chromium loads /, uploads a mesh, waits for the job and the 3-D view, and takes a
screenshot. Needs the ``chromium`` component (chromium, chromedriver, selenium): skipped without
it, failed under ``GRASPDB_TEST_STRICT=1`` (``.ci/run`` installs Debian's chromium and
chromium-driver). Every wait is for an event, with a generous timeout that names it.
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.conftest import require, wait_until

REPO = Path(__file__).resolve().parents[2]
LIBRARY = REPO / "seed_data" / "library"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [pytest.mark.slow, pytest.mark.browser]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """Base URL of a live uvicorn serving a fresh database seeded with one mug demo."""
    import httpx

    tmp = tmp_path_factory.mktemp("live")
    lib = tmp / "library" / "mug"
    lib.mkdir(parents=True)
    for name in ("mug_2007_00.ply", "mug_2007_00.grasp.json"):
        (lib / name).symlink_to(LIBRARY / "mug" / name)
    port = free_port()
    env = {**os.environ, "GRASPDB_DATA_DIR": str(tmp), "GRASPDB_SEED_DIR": str(tmp / "library"),
           "GRASPDB_DATABASE_URL": f"sqlite:///{(tmp / 'live.sqlite3').as_posix()}",
           "GRASPDB_POOL_SIZE": "1", "GRASPDB_API_KEYS": "", "PYTHONPATH": str(REPO)}
    log = open(tmp / "server.log", "wb")  # noqa: SIM115  (closed below)
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "service.api.app:create_app", "--factory",
         "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    def ready() -> bool:
        if proc.poll() is not None:
            pytest.fail(f"the server exited: {(tmp / 'server.log').read_text()[-2000:]}")
        try:
            return httpx.get(base + "/readyz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_until(ready, "the server to become ready")
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if CHROMIUM is None or CHROMEDRIVER is None:
        require("chromium", "chromium and chromedriver are not on PATH (apt-get install "
                            "chromium chromium-driver)")
    try:
        from selenium import webdriver
    except ImportError:
        require("chromium", "selenium is not installed (pip install -e '.[test]')")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="graspdb-chromium-")
    opts = Options()
    opts.binary_location = str(CHROMIUM)
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--disable-dev-shm-usage", "--no-first-run",
                "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--window-size=1400,1000", f"--user-data-dir={profile}"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def wait_for(driver: Any, script: str, what: str, timeout: float = 120.0) -> Any:
    """The first truthy value of ``script`` in the page; fails after ``timeout`` s naming ``what``
    and the page's status line."""

    def poll() -> Any:
        return driver.execute_script(script)

    try:
        return wait_until(poll, what, timeout=timeout)
    except pytest.fail.Exception:
        status = driver.execute_script(
            "return document.getElementById('status') && "
            "document.getElementById('status').textContent")
        pytest.fail(f"timed out after {timeout:g} s waiting for {what} (page status: {status!r})",
                    pytrace=False)


def rgb(png: bytes) -> np.ndarray:
    import matplotlib.image

    return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]


def test_upload_adapt_and_view_in_chromium(server: str, browser: Any, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    browser.get(server + "/")
    wait_for(browser, "return document.querySelectorAll('.demo img[data-loaded]').length >= 1",
             "the demo thumbnail")
    natural = browser.execute_script(
        "const i = document.querySelector('.demo img'); return [i.naturalWidth, i.naturalHeight]")
    assert natural == [208, 208]

    new_mesh = LIBRARY / "mug" / "mug_2007_01.ply"
    browser.find_element(By.ID, "mesh").send_keys(str(new_mesh))
    browser.find_element(By.ID, "run").click()
    stages = set()

    def finished() -> str | None:
        state = browser.execute_script("return document.body.dataset.state")
        if state == "running":
            stages.add(browser.find_element(By.ID, "status").text)
            return None
        return str(state)

    state = wait_until(finished, "the adaptation to finish in the page", interval=0.1)
    status = browser.find_element(By.ID, "status").text
    assert state == "done", status
    assert any("stage" in s for s in stages), stages  # the job's stage was shown while running
    summary = browser.find_element(By.ID, "summary").text
    assert "eps_L1" in summary and "demo 1" in summary

    browser.switch_to.frame(browser.find_element(By.ID, "view"))
    names = wait_for(
        browser,
        "const d = document.getElementById('graspdb-view');"
        "return d && d.data && document.querySelector('canvas') && d.data.map(t => t.name);",
        "the plotly view")
    for name in ("demo", "new", "demo samples", "assigned new-mesh points", "demo contacts",
                 "adapted contacts"):
        assert name in names, (name, names)
    assert sum(1 for n in names if n == "adapted contacts cone") >= 2
    gl = browser.execute_script(
        "const c = document.querySelector('.gl-container canvas') ||"
        " document.querySelector('canvas');"
        "const g = c.getContext('webgl') || c.getContext('experimental-webgl');"
        "return [c.width, c.height, !!g]")
    assert gl[0] > 100 and gl[1] > 100
    browser.switch_to.default_content()

    def drawn_view() -> tuple[np.ndarray, float] | None:
        """The view's screenshot once WebGL has drawn into it (more than 2 % non-white)."""
        png = browser.find_element(By.ID, "view").screenshot_as_png
        (tmp_path / "view.png").write_bytes(png)  # kept in pytest's temp folder for a look
        shot = rgb(png)
        drawn = float(1 - (shot > 0.97).all(axis=2).mean())
        return (shot, drawn) if drawn > 0.02 else None

    shot, drawn = wait_until(drawn_view, "WebGL to draw the 3-D view (it stays blank)",
                             timeout=60, interval=0.5)
    assert shot.shape[0] > 300 and shot.shape[1] > 300
    assert drawn < 0.95, f"the 3-D view is a flat fill ({drawn:.3f} of pixels drawn)"
    assert shot.reshape(-1, 3).std(axis=0).max() > 0.05
    full = rgb(browser.get_screenshot_as_png())
    assert full.reshape(-1, 3).std(axis=0).max() > 0.05

    errors = [e for e in browser.get_log("browser") if e.get("level") == "SEVERE"]
    assert not errors, errors


@pytest.mark.parametrize(("page", "selector"), [("/docs", ".opblock"),
                                                ("/redoc", "[data-section-id^='tag/']")])
def test_docs_render_the_operations_offline(server: str, browser: Any, page: str,
                                            selector: str) -> None:
    """Swagger UI and ReDoc draw the operations with every request to this server."""
    browser.get(server + page)
    wait_for(browser, f"return document.querySelectorAll({selector!r}).length >= 5",
             f"{page} to render the operations", timeout=60)
    text = browser.execute_script("return document.body.innerText")
    assert "/adapt" in text or "adapt" in text.lower()
    loaded = browser.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)")
    assert loaded and all(u.startswith(server) for u in loaded), loaded
