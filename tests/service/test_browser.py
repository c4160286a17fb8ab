"""The page at / in a real browser: headless Chromium (WebGL through SwiftShader) on a live server.

A uvicorn process on a free loopback port serves a temporary SQLite database seeded with one
small demo. Chromium loads /, uploads a mesh, waits for the job and the 3-D view, and takes a
screenshot. Skipped when chromium, chromedriver or selenium are absent (``.ci/run`` installs
Debian's chromium and chromium-driver when it can).
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
LIBRARY = REPO / "seed_data" / "library"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                       reason="chromium and chromedriver not installed"),
]
webdriver = pytest.importorskip("selenium.webdriver")
pytest.importorskip("plotly")
pytest.importorskip("matplotlib")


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
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"the server exited: {(tmp / 'server.log').read_text()[-2000:]}")
            try:
                if httpx.get(base + "/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("the server did not become ready within 60 s")
            time.sleep(0.2)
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


def wait_for(driver: Any, script: str, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = driver.execute_script(script)
        if value:
            return value
        if time.monotonic() > deadline:
            status = driver.execute_script(
                "return document.getElementById('status') && "
                "document.getElementById('status').textContent")
            pytest.fail(f"timed out waiting for {what} (page status: {status!r})")
        time.sleep(0.2)


def rgb(png: bytes) -> np.ndarray:
    import matplotlib.image

    return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]


def test_upload_adapt_and_view_in_chromium(server: str, browser: Any, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    browser.get(server + "/")
    wait_for(browser, "return document.querySelectorAll('.demo img[data-loaded]').length >= 1",
             30, "the demo thumbnail")
    natural = browser.execute_script(
        "const i = document.querySelector('.demo img'); return [i.naturalWidth, i.naturalHeight]")
    assert natural == [208, 208]

    new_mesh = LIBRARY / "mug" / "mug_2007_01.ply"
    browser.find_element(By.ID, "mesh").send_keys(str(new_mesh))
    browser.find_element(By.ID, "run").click()
    stages = set()
    deadline = time.monotonic() + 90
    while (state := browser.execute_script("return document.body.dataset.state")) == "running":
        stages.add(browser.find_element(By.ID, "status").text)
        assert time.monotonic() < deadline, "the adaptation did not finish in 90 s"
        time.sleep(0.1)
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
        30, "the plotly view")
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
    time.sleep(1.0)  # let WebGL draw its first frame
    browser.switch_to.default_content()

    png = browser.find_element(By.ID, "view").screenshot_as_png
    (tmp_path / "view.png").write_bytes(png)  # kept in pytest's temp folder for a look
    shot = rgb(png)
    assert shot.shape[0] > 300 and shot.shape[1] > 300
    drawn = 1 - (shot > 0.97).all(axis=2).mean()
    assert 0.02 < drawn < 0.95, f"the 3-D view looks blank ({drawn:.3f} of pixels drawn)"
    assert shot.reshape(-1, 3).std(axis=0).max() > 0.05
    full = rgb(browser.get_screenshot_as_png())
    assert full.reshape(-1, 3).std(axis=0).max() > 0.05

    errors = [e for e in browser.get_log("browser") if e.get("level") == "SEVERE"]
    assert not errors, errors
