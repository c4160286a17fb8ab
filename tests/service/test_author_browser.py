"""The demo-authoring page at /author in a real browser (headless Chromium, WebGL via SwiftShader).

A person's session, driven through Chromium's own input pipeline (WebDriver actions: trusted
pointer events, not ``dispatchEvent`` or ``plotly_click`` emitted by hand): open the page from
``/``, upload a sphere, turn the view with the page's "view from" buttons and press the pointer
at the centre of the 3-D view, where the sphere's near pole is. plotly.js picks the WebGL
surface under the pointer itself. The session also moves a contact by re-clicking, deletes one
with the keyboard, sees ε_L1 and the failure reason, meets a 409 in words, saves a new demo and
adds a second grasp; the test then reads the demo back through ``GET /demos/{id}``.

Set ``GRASPDB_WRITE_SCREENSHOTS=1`` to write the screenshots to ``docs/`` (the README shows
them); otherwise they go to pytest's temporary folder.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

from tests.conftest import wait_until
from tests.service.test_browser import REPO, browser, rgb, server, wait_for  # noqa: F401

pytestmark = [pytest.mark.slow, pytest.mark.browser]

RADIUS = 0.05
SHOTS = os.environ.get("GRASPDB_WRITE_SCREENSHOTS", "") == "1"


def count(driver: Any) -> int:
    return int(driver.execute_script("return document.querySelectorAll('#contacts li').length"))


def press_centre(driver: Any, view: str) -> None:
    """Turn the view to look along ``view`` and press the pointer at the plot's centre."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    driver.find_element(By.CSS_SELECTOR, f"[data-view='{view}']").click()
    wait_for(driver, "const c = document.getElementById('plot')._fullLayout.scene.camera;"
             f"return c && JSON.stringify(c.eye) === JSON.stringify({camera_eye(view)});",
             f"the camera to look from {view}", timeout=30)
    time.sleep(0.5)  # let the WebGL scene redraw with the new camera before picking
    plot = driver.find_element(By.ID, "plot")
    # a real press: move there, hold the button across a few frames (plotly reads the pressed
    # buttons in its render loop and only calls it a click when the pointer did not travel)
    (ActionChains(driver).move_to_element(plot).pause(0.4).click_and_hold().pause(0.4)
     .release().perform())


def camera_eye(view: str) -> str:
    eyes = {"+x": (2, 0, 0), "-x": (-2, 0, 0), "+y": (0, 2, 0), "-y": (0, -2, 0),
            "+z": (0, 0, 2)}
    x, y, z = eyes[view]
    return f'{{"x":{x},"y":{y},"z":{z}}}'


def place(driver: Any, view: str, expected: int) -> None:
    """Press at the centre of ``view`` until there are ``expected`` contacts (a press while the
    scene is still turning can miss the pick, as it can for a person: then press again)."""
    for _attempt in range(3):
        press_centre(driver, view)
        try:
            wait_until(lambda: count(driver) >= expected, f"contact {expected} from {view}",
                       timeout=10, interval=0.2)
            break
        except pytest.fail.Exception:
            continue
    assert count(driver) == expected, f"pressing the surface from {view} placed no contact"


def contacts(driver: Any) -> np.ndarray:
    return np.array(driver.execute_script(
        "return [...document.querySelectorAll('#contacts li')].map(l => JSON.parse("
        "l.dataset.position))"), dtype=float)


def quality(driver: Any) -> tuple[float, str, str]:
    value = wait_for(driver, "const q = document.getElementById('quality');"
                     "return q.dataset.state === 'done' && [q.dataset.epsilon, q.dataset.reason,"
                     " q.textContent]", "ε_L1 from POST /quality")
    return float(value[0]), str(value[1]), str(value[2])


def shot(driver: Any, name: str, tmp: Path) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    # the pointer off the plot (no hover label in the picture)
    ActionChains(driver).move_to_element(driver.find_element(By.TAG_NAME, "header")).perform()
    time.sleep(0.3)
    png = driver.get_screenshot_as_png()
    (REPO / "docs" if SHOTS else tmp).joinpath(name).write_bytes(png)
    assert rgb(png).reshape(-1, 3).std(axis=0).max() > 0.05


def test_author_a_demo_in_chromium(server: str, browser: Any, tmp_path: Path) -> None:  # noqa: F811
    import httpx
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS)
    mesh_file = tmp_path / "sphere.ply"
    mesh_file.write_bytes(sphere.export(file_type="ply"))

    browser.set_window_size(1280, 800)  # a laptop screen
    browser.get(server + "/")
    browser.find_element(By.ID, "author-link").click()
    wait_for(browser, "return location.pathname === '/author' && typeof Plotly !== 'undefined'",
             "the authoring page with plotly.js")
    shot(browser, "author-empty.png", tmp_path)

    browser.find_element(By.ID, "mesh").send_keys(str(mesh_file))
    wait_for(browser, "return document.body.dataset.state === 'ready' &&"
             " document.querySelector('#plot canvas')", "the mesh in the 3-D view")
    spacing = float(browser.execute_script("return graspdbAuthor.surface.spacing"))
    assert 0 < spacing < 0.1 * RADIUS

    place(browser, "+x", 1)
    place(browser, "-x", 2)
    eps, reason, text = quality(browser)  # two antipodal hard contacts: no force closure
    assert eps == 0.0 and reason != "ok" and "force closure: no" in text, text
    place(browser, "+y", 3)

    # move contact 3 by selecting it in the list and pressing the surface again
    browser.find_element(By.CSS_SELECTOR, "#contacts li[data-index='2']").click()
    assert browser.execute_script("return graspdbAuthor.selected") == 2
    before = contacts(browser)[2]
    press_centre(browser, "+z")
    wait_until(lambda: not np.allclose(contacts(browser)[2], before), "contact 3 to move")
    assert count(browser) == 3

    # a fourth contact, then the keyboard: an arrow key selects it (the last), Delete removes it
    place(browser, "-y", 4)
    body = browser.find_element(By.TAG_NAME, "body")
    body.send_keys(Keys.ARROW_LEFT)
    assert browser.execute_script("return graspdbAuthor.selected") == 3
    browser.switch_to.active_element.send_keys(Keys.DELETE)
    wait_until(lambda: count(browser) == 3, "Delete to remove the selected contact")

    placed = contacts(browser)
    expected = RADIUS * np.array([[1, 0, 0], [-1, 0, 0], [0, 0, 1]], dtype=float)
    # each contact is at the surface vertex plotly picked near the pole under the pointer
    assert np.linalg.norm(placed - expected, axis=1).max() < 2 * spacing, placed
    eps, reason, text = quality(browser)
    assert eps > 0.1 and reason == "ok" and "force closure: yes" in text, text
    shot(browser, "author-contacts.png", tmp_path)

    browser.find_element(By.ID, "label").send_keys("three-point")
    browser.find_element(By.ID, "name").send_keys("authored-sphere")
    browser.find_element(By.ID, "category").send_keys("ball")
    browser.find_element(By.ID, "save-new").click()
    demo_id = int(wait_for(browser, "return document.body.dataset.state === 'saved' &&"
                           " document.body.dataset.savedDemo", "the demo to be saved"))
    shot(browser, "author-saved.png", tmp_path)

    demo = httpx.get(f"{server}/demos/{demo_id}", timeout=30).json()
    assert demo["name"] == "authored-sphere" and demo["category"] == "ball"
    (grasp,) = demo["grasps"]
    assert grasp["label"] == "three-point" and grasp["force_closure"]
    stored = np.array([c["position"] for c in grasp["contacts"]])
    np.testing.assert_allclose(stored, placed, atol=1e-9)
    # on the surface of the uploaded mesh (snapping: every served vertex lies on it)
    uploaded = trimesh.load(mesh_file, force="mesh")
    _, distance, _ = trimesh.proximity.closest_point(uploaded, stored)
    assert distance.max() < 1e-9 * RADIUS
    assert grasp["epsilon_l1"] == pytest.approx(eps, abs=1e-9)

    # saving the same mesh again is a 409, told once in words; "Add to demo" then adds the grasp
    browser.find_element(By.ID, "save-new").click()
    status = wait_for(browser, "const s = document.getElementById('status');"
                      "return s.className === 'error' && s.textContent", "the 409 in words")
    assert "already" in status.lower() or "duplicate" in status.lower(), status
    assert "409" in status and "{" not in status, status  # title and detail, not raw JSON
    assert browser.find_element(By.ID, "target-id").get_attribute("value") == str(demo_id)
    browser.find_element(By.ID, "save-add").click()
    wait_for(browser, "return document.body.dataset.state === 'saved' &&"
             " document.getElementById('status').className === 'ok'", "the grasp to be added")
    assert len(httpx.get(f"{server}/demos/{demo_id}", timeout=30).json()["grasps"]) == 2

    # a stored demo opens by id (its mesh through GET /demos/{id}/mesh), ready for more grasps
    browser.get(f"{server}/author?demo={demo_id}")
    wait_for(browser, "return document.body.dataset.state === 'ready' &&"
             " document.querySelector('#plot canvas')", "the stored demo in the 3-D view")
    info = browser.find_element(By.ID, "mesh-info").text
    assert f"demo {demo_id}" in info and "2 grasps" in info, info
    assert browser.find_element(By.ID, "category").get_attribute("value") == "ball"
    assert browser.find_element(By.ID, "target-id").get_attribute("value") == str(demo_id)

    # a narrow window: one column, nothing wider than the window, the view still drawn
    browser.set_window_size(700, 900)
    wait_for(browser, "const p = document.getElementById('plot').getBoundingClientRect();"
             "const c = document.getElementById('controls').getBoundingClientRect();"
             "return p.top >= c.bottom && document.documentElement.scrollWidth <= innerWidth"
             " && document.querySelector('#plot canvas').width > 0", "the one-column layout")
    browser.save_screenshot(str(tmp_path / "author-narrow.png"))

    errors = [e for e in browser.get_log("browser") if e.get("level") == "SEVERE"
              and "409" not in e.get("message", "")]  # the refused save, logged by Chromium
    assert not errors, errors
