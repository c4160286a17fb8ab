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

import json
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


def open_mesh(driver: Any, mesh: trimesh.Trimesh, tmp: Path, name: str) -> float:
    """Load /author, upload ``mesh``; the served picking resolution (m)."""
    from selenium.webdriver.common.by import By

    path = tmp / name
    path.write_bytes(mesh.export(file_type="ply"))
    driver.set_window_size(1280, 800)
    driver.get(driver.current_url.split("/author")[0] + "/author"
               if "/author" in driver.current_url else driver.current_url)
    wait_for(driver, "return typeof Plotly !== 'undefined' &&"
             " document.getElementById('gripper').options.length > 1",
             "the authoring page with plotly.js and the gripper models")
    driver.find_element(By.ID, "mesh").send_keys(str(path))
    wait_for(driver, "return document.body.dataset.state === 'ready' &&"
             " document.querySelector('#plot canvas')", "the mesh in the 3-D view")
    return float(driver.execute_script("return graspdbAuthor.surface.spacing"))


def eye(driver: Any) -> list[float]:
    return list(driver.execute_script(
        "const e = document.getElementById('plot')._fullLayout.scene.camera.eye;"
        "return [e.x, e.y, e.z]"))


def test_drag_a_contact_over_the_surface(server: str, browser: Any, tmp_path: Path) -> None:  # noqa: F811
    """A pointer drag that starts on a contact slides it over the surface (the view does not
    turn) and ends where plotly's own WebGL picking puts the surface under the pointer."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    browser.get(server + "/author")
    spacing = open_mesh(browser, trimesh.creation.icosphere(subdivisions=3, radius=RADIUS),
                        tmp_path, "drag-sphere.ply")
    place(browser, "-x", 1)
    place(browser, "+x", 2)  # at the +x pole, under the centre of the view
    plot = browser.find_element(By.ID, "plot")
    step, steps = 12, 7  # 84 px to the right of the centre

    # where plotly's WebGL picking puts the surface 84 px right of the centre: a third contact
    # placed by a plain press there (then removed with the keyboard)
    (ActionChains(browser).move_to_element_with_offset(plot, step * steps, 0).pause(0.4)
     .click_and_hold().pause(0.4).release().perform())
    wait_until(lambda: count(browser) == 3, "a press right of the centre to place a contact")
    target = contacts(browser)[2]
    browser.find_element(By.CSS_SELECTOR, "#contacts li[data-index='2']").click()
    browser.switch_to.active_element.send_keys(Keys.DELETE)
    wait_until(lambda: count(browser) == 2, "Delete to remove the probe contact")
    start = contacts(browser)[1]
    assert np.linalg.norm(start - [RADIUS, 0, 0]) < 2 * spacing, start
    quality(browser)
    before_eye = eye(browser)

    # the drag: press on contact 2, move right in steps, release
    chain = ActionChains(browser).move_to_element(plot).pause(0.3).click_and_hold().pause(0.2)
    for _ in range(steps):
        chain = chain.move_by_offset(step, 0).pause(0.15)
    chain.pause(0.3).release().perform()
    wait_until(lambda: not np.allclose(contacts(browser)[1], start), "contact 2 to be dragged",
               timeout=30)
    status = browser.find_element(By.ID, "status").text
    assert count(browser) == 2 and "dragged" in status, status
    assert eye(browser) == pytest.approx(before_eye, abs=1e-9)  # the view did not turn
    moved = contacts(browser)[1]
    # on the surface (every served vertex is), turned towards +y (screen right from +x, z up)
    assert abs(np.linalg.norm(moved) - RADIUS) < 0.02 * RADIUS, moved
    assert moved[1] > 0.2 * RADIUS and moved[0] > 0 and abs(moved[2]) < 0.1 * RADIUS, moved
    # the page's own pick under the pointer agrees with plotly's WebGL pick there
    assert np.linalg.norm(moved - target) < 2 * spacing, (moved, target, spacing)
    # the stored normal is the surface's at the new point (radial on a sphere)
    normal = np.array(browser.execute_script("return graspdbAuthor.contacts[1].normal"))
    assert float(normal @ moved) / np.linalg.norm(moved) > 0.99
    eps, _reason, _text = quality(browser)  # the quality follows the drag
    assert browser.execute_script("return graspdbAuthor.selected") is None

    # a drag that starts off every contact turns the view and moves no contact
    (ActionChains(browser).move_to_element_with_offset(plot, -200, 150).pause(0.3)
     .click_and_hold().move_by_offset(-60, 0).pause(0.2).move_by_offset(-60, 0).pause(0.2)
     .release().perform())
    wait_until(lambda: eye(browser) != pytest.approx(before_eye, abs=1e-6),
               "a drag on the surface to turn the view")
    np.testing.assert_allclose(contacts(browser)[1], moved)
    assert count(browser) == 2


def plot_shot(driver: Any) -> np.ndarray:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    ActionChains(driver).move_to_element(driver.find_element(By.TAG_NAME, "header")).perform()
    time.sleep(0.8)  # a frame drawn after the last change
    return rgb(driver.find_element(By.ID, "plot").screenshot_as_png)


def traces(driver: Any) -> dict[str, Any]:
    return dict(driver.execute_script(
        "const out = {}; for (const t of document.getElementById('plot').data)"
        " out[t.name] = {x: t.x, y: t.y, z: t.z}; return out"))


def steel(im: np.ndarray) -> int:
    """Pixels near the closed gripper's colour."""
    return int((np.abs(im - np.array([0x4C, 0x6A, 0x8A]) / 255).max(axis=2) < 0.12).sum())


def gripper_answer(driver: Any) -> dict[str, Any]:
    wait_for(driver, "const g = document.getElementById('gripper-result');"
             "return g.dataset.state === 'done' && g.dataset.valid", "the gripper's pose",
             timeout=60)
    return dict(driver.execute_script("return graspdbAuthor.solved"))


def test_author_a_gripper_grasp_in_chromium(server: str, browser: Any, tmp_path: Path) -> None:  # noqa: F811
    """Choose a gripper, pick its two pad contacts, see it drawn at its solved pose with the
    collision check, turn its approach to the view, save it as a gripper grasp; a model that
    cannot realise the contacts is shown as not valid and is not saved."""
    import httpx
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.select import Select

    radius = 0.03  # a 60 mm ball: within the 2F-85's 85 mm stroke
    browser.get(server + "/author")
    open_mesh(browser, trimesh.creation.icosphere(subdivisions=3, radius=radius), tmp_path,
              "gripper-ball.ply")
    models = [o.get_attribute("value") for o in
              browser.find_elements(By.CSS_SELECTOR, "#gripper option")]
    assert set(models) == {"", *(m["name"] for m in httpx.get(f"{server}/grippers").json()["data"])}
    Select(browser.find_element(By.ID, "gripper")).select_by_value("robotiq_2f85")
    assert "2 pad contacts" in browser.find_element(By.ID, "gripper-hint").text
    place(browser, "+x", 1)
    without = plot_shot(browser)
    place(browser, "-x", 2)
    g = gripper_answer(browser)
    text = browser.find_element(By.ID, "gripper-result").text
    assert g["valid"] and "valid, collision-free" in text, text
    assert g["width"] == pytest.approx(2 * radius, abs=3e-3) and "opening 6" in text
    drawn = traces(browser)
    assert len(drawn["gripper (closed)"]["x"]) == 3 * 8  # palm and two fingers, 8 corners each
    assert len(drawn["gripper pre-grasp"]["x"]) == 3 * 8
    # the boxes are drawn where the service put them, and they show in the picture
    closed = drawn["gripper (closed)"]
    corners = np.array([b["corners"] for b in g["boxes"] if b["state"] == "closed"])
    np.testing.assert_allclose(np.c_[closed["x"], closed["y"], closed["z"]],
                               corners.reshape(-1, 3))
    with_gripper = plot_shot(browser)
    # the closed gripper's colour (#4c6a8a), blended a little by the lighting
    assert steel(with_gripper) > 2 * steel(without) + 2000, (steel(with_gripper),
                                                             steel(without))

    # approach along the view: from the top, the gripper comes down -z
    browser.find_element(By.CSS_SELECTOR, "[data-view='+z']").click()
    wait_for(browser, "const c = document.getElementById('plot')._fullLayout.scene.camera;"
             f"return JSON.stringify(c.eye) === JSON.stringify({camera_eye('+z')})",
             "the camera to look from the top", timeout=30)
    browser.find_element(By.ID, "approach-view").click()
    approach = browser.find_element(By.ID, "approach-info").get_attribute("data-approach")
    assert json.loads(approach) == pytest.approx([0, 0, -1], abs=1e-9)
    wait_for(browser, "const q = graspdbAuthor.solved; return q && q.approach &&"
             " q.approach[2] < -0.99", "a pose approaching from the top", timeout=60)
    g = gripper_answer(browser)
    assert g["valid"] and np.array(g["pose"])[2, 2] < -0.99

    browser.find_element(By.ID, "label").send_keys("top pinch")
    browser.find_element(By.ID, "name").send_keys("gripper-ball")
    browser.find_element(By.ID, "category").send_keys("ball")
    browser.find_element(By.ID, "save-new").click()
    demo_id = int(wait_for(browser, "return document.body.dataset.state === 'saved' &&"
                           " document.body.dataset.savedDemo", "the gripper grasp to be saved"))
    browser.find_element(By.CSS_SELECTOR, "[data-view='iso']").click()
    browser.execute_script(
        "document.getElementById('gripper-result').scrollIntoView({block: 'center'})")
    shot(browser, "author-gripper.png", tmp_path)
    (stored,) = httpx.get(f"{server}/demos/{demo_id}", timeout=30).json()["grasps"]
    assert stored["label"] == "top pinch" and stored["gripper"]["model"] == "robotiq_2f85"
    assert stored["gripper"]["approach"] == pytest.approx(g["approach"], abs=1e-9)
    # the stored contacts are where the gripper closes, as the page showed them
    np.testing.assert_allclose([c["position"] for c in stored["contacts"]], g["contacts"],
                               atol=1e-6)

    # the hand cannot reach two antipodal points of a small ball with its three fingertips
    Select(browser.find_element(By.ID, "gripper")).select_by_value("three_finger")
    g = gripper_answer(browser)
    text = browser.find_element(By.ID, "gripper-result").text
    assert not g["valid"] and g["failure"].replace("_", " ") in text, text
    assert "not valid" in text
    browser.find_element(By.ID, "save-add").click()
    status = wait_for(browser, "const s = document.getElementById('status');"
                      "return s.className === 'error' && s.textContent", "the refusal in words")
    assert "no valid pose" in status and "free contacts" in status, status
    assert len(httpx.get(f"{server}/demos/{demo_id}", timeout=30).json()["grasps"]) == 1
    # free contacts again: no gripper drawn, and the contacts save alone
    Select(browser.find_element(By.ID, "gripper")).select_by_value("")
    wait_for(browser, "return !document.getElementById('plot').data.some("
             "t => t.name === 'gripper (closed)')", "the gripper to go")
    assert browser.find_element(By.ID, "gripper-result").get_attribute("data-state") == "off"


def test_a_stored_demos_grasps_are_drawn(server: str, browser: Any, tmp_path: Path) -> None:  # noqa: F811
    """Opening a stored demo draws its grasps (green, each grasp's contacts joined), lists them,
    hides them on request, and copies one into the editor."""
    import httpx
    from selenium.webdriver.common.by import By

    demo = httpx.get(f"{server}/demos/1", timeout=30).json()
    assert demo["grasps"], demo
    browser.set_window_size(1280, 800)
    browser.get(f"{server}/author?demo=1")
    wait_for(browser, "return document.body.dataset.state === 'ready' &&"
             " document.querySelector('#plot canvas') && graspdbAuthor.stored.length",
             "the stored demo in the 3-D view")
    items = browser.find_elements(By.CSS_SELECTOR, "#stored-list li")
    assert len(items) == len(demo["grasps"])
    for li, g in zip(items, demo["grasps"], strict=True):
        assert (g["label"] or f"grasp {g['id']}") in li.text
        assert f"{len(g['contacts'])} contacts" in li.text
    drawn = traces(browser)["stored grasps"]
    points = np.array([[x, y, z] for x, y, z in zip(drawn["x"], drawn["y"], drawn["z"],
                                                    strict=True) if x is not None])
    expected = np.array([c["position"] for g in demo["grasps"] for c in g["contacts"]])
    np.testing.assert_allclose(points, expected)
    assert sum(1 for x in drawn["x"] if x is None) == len(demo["grasps"])  # one line each

    def green(im: np.ndarray) -> int:
        return int(((im[..., 1] - im[..., 0] > 0.2) & (im[..., 1] - im[..., 2] > 0.2)).sum())

    browser.find_element(By.CSS_SELECTOR, "[data-view='iso']").click()
    shown = green(plot_shot(browser))
    shot(browser, "author-stored.png", tmp_path)
    browser.find_element(By.ID, "show-stored").click()
    wait_for(browser, "return document.getElementById('plot').data.find(t => t.name === "
             "'stored grasps').x.length === 0", "the stored grasps to be hidden")
    hidden = green(plot_shot(browser))
    assert shown > 30 and hidden < shown / 5, (shown, hidden)
    browser.find_element(By.ID, "show-stored").click()

    # edit a copy of the first grasp: its contacts in the editor, its quality recomputed
    first = demo["grasps"][0]
    items[0].find_element(By.TAG_NAME, "button").click()
    assert count(browser) == len(first["contacts"])
    np.testing.assert_allclose(contacts(browser), [c["position"] for c in first["contacts"]])
    eps, _reason, _text = quality(browser)
    assert eps == pytest.approx(first["epsilon_l1"], rel=1e-6, abs=1e-9)
    assert "(edited)" in browser.find_element(By.ID, "label").get_attribute("value")
