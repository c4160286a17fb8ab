"""POST /adapt, GET /jobs/{id}, GET /adaptations/{id}(/view): the pipeline behind the API."""

from __future__ import annotations

import base64
import importlib.metadata
import json
import re
import time
from html.parser import HTMLParser
from typing import Any

import numpy as np
import pytest

from tests.service.conftest import REPO, assert_problem, configure, post_demo

LIBRARY = REPO / "seed_data" / "library"
NEW_MUG = (LIBRARY / "mug" / "mug_2007_01.ply").read_bytes()


@pytest.fixture
def demos(client):
    ids = {}
    for name in ("mug/mug_2007_00", "cup/cup_2007_00"):
        r = post_demo(client, mesh=(LIBRARY / f"{name}.ply").read_bytes(), filename="d.ply",
                      grasps=json.loads((LIBRARY / f"{name}.grasp.json").read_text()),
                      name=name, category=name.split("/")[0])
        assert r.status_code == 201, r.text
        ids[name.split("/")[0]] = r.json()["id"]
    return ids


def _adapt(client, mesh=NEW_MUG, **data):
    return client.post("/adapt", files={"mesh": ("new.ply", mesh)},
                       data={k: str(v) for k, v in data.items()})


def test_adapt_waits_stores_and_returns_the_full_result(client, demos):
    r = _adapt(client, k=2)
    assert r.status_code == 200, r.text
    out = r.json()
    assert r.headers["location"] == f"/adaptations/{out['id']}"
    assert out["status"] == "succeeded" and out["success"] is True
    assert out["demo_id"] == demos["mug"]  # the nearest demo is the other mug
    result = out["result"]
    assert result["success"] and result["demo_id"] == demos["mug"]
    assert result["epsilon_l1"] > 0.01
    assert len(result["grasp"]["contacts"]) >= 2 and result["attempts"]
    assert all(a["outcome"] in ("success", "failed") for a in result["attempts"])
    assert out["options"]["k"] == 2 and out["finished_at"] is not None
    assert client.get(f"/adaptations/{out['id']}").json() == out
    job = client.get(f"/jobs/{out['id']}").json()
    assert (job["status"], job["stage"], job["progress"]) == ("succeeded", "done", 1.0)


def test_adapt_without_waiting_is_a_job_to_poll(client, demos):
    r = _adapt(client, k=1, wait="false")
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/jobs/{job['id']}"
    assert job["status"] in ("queued", "running") and job["adaptation"].endswith(job["id"])
    seen = set()
    for _ in range(240):
        job = client.get(r.headers["location"]).json()
        seen.add(job["stage"])
        assert 0 <= job["progress"] <= 1
        if job["status"] not in ("queued", "running"):
            break
        time.sleep(0.25)
    assert job["status"] == "succeeded" and job["stage"] == "done"
    stored = client.get(job["adaptation"]).json()
    assert stored["success"] and stored["result"]["grasp"]["contacts"]


def test_forced_demo_and_category(client, demos):
    out = _adapt(client, demo_id=demos["cup"]).json()
    assert {a["demo_id"] for a in out["result"]["attempts"]} == {demos["cup"]}
    out = _adapt(client, category="cup", k=3).json()
    assert {a["demo_id"] for a in out["result"]["attempts"]} == {demos["cup"]}
    assert_problem(_adapt(client, demo_id=999), 404, "not-found")


def test_no_demos_is_409_and_stored_as_an_error(client):
    r = _adapt(client)
    body = assert_problem(r, 409, "no-demos")
    assert body["instance"].startswith("/adaptations/")
    stored = client.get(body["instance"]).json()
    assert stored["status"] == "error" and stored["error"]["type"].endswith("/no-demos")


def test_adapt_time_limit_is_504_and_stored(client, demos):
    configure(client, adapt_timeout=0.001)
    body = assert_problem(_adapt(client, k=1), 504, "timeout")
    stored = client.get(body["instance"]).json()
    assert stored["status"] == "timeout" and stored["success"] is False


def test_adapt_validation_and_unknown_ids(client, demos):
    assert_problem(_adapt(client, upright="sideways"), 422, "validation-error")
    assert_problem(_adapt(client, k=0), 422, "validation-error")
    assert_problem(_adapt(client, epsilon=2), 422, "validation-error")
    assert_problem(client.post("/adapt", files={"mesh": ("n.dae", NEW_MUG)}), 415,
                   "mesh-unsupported-format")
    missing = "0" * 32
    assert_problem(client.get(f"/jobs/{missing}"), 404, "not-found")
    assert_problem(client.get(f"/adaptations/{missing}"), 404, "not-found")
    assert_problem(client.get(f"/adaptations/{missing}/view"), 404, "not-found")
    assert_problem(client.get("/jobs/not-an-id"), 422, "validation-error")


class _Tags(HTMLParser):
    """Every start tag's attributes, by tag name."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


def _figure(page: str, div_id: str = "graspdb-view") -> tuple[list[dict], dict]:
    """The traces and layout the page hands to Plotly.newPlot for its div."""
    call = re.search(r"Plotly\.newPlot\(\s*" + re.escape(json.dumps(div_id)) + r"\s*,\s*", page)
    assert call, "the page must call Plotly.newPlot on its div"
    decoder = json.JSONDecoder()
    traces, end = decoder.raw_decode(page, call.end())
    layout, _ = decoder.raw_decode(page, re.compile(r"\s*,\s*").match(page, end).end())
    return traces, layout


def test_view_is_an_offline_html_page(client, demos):
    """The page works offline: its one script is this service's plotly.js, nothing points to
    another host, and the figure's data (meshes, correspondence, contacts) is in the page."""
    out = _adapt(client, k=1).json()
    assert out["success"], out
    r = client.get(f"/adaptations/{out['id']}/view")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    page = r.text
    tags = _Tags()
    tags.feed(page)
    scripts = [a.get("src") for t, a in tags.tags if t == "script" and a.get("src")]
    assert scripts == [f"/static/plotly-{importlib.metadata.version('plotly')}.min.js"], scripts
    links = [v for _, a in tags.tags for k, v in a.items() if k in ("src", "href") and v]
    assert links == scripts, links  # no stylesheet, image or font from elsewhere
    assert not re.search(r"https?://", page), re.findall(r"https?://\S{0,60}", page)[:5]
    js = client.get(scripts[0])
    assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
    assert len(js.content) > 1_000_000 and b"Plotly" in js.content[:100_000]

    traces, layout = _figure(page)
    by_name: dict[str, list[dict]] = {}
    for t in traces:
        by_name.setdefault(t.get("name"), []).append(t)
    for name in ("demo", "new", "demo samples", "assigned new-mesh points", "demo contacts",
                 "adapted contacts"):
        assert name in by_name, (name, sorted(by_name, key=str))
    assert by_name["demo"][0]["type"] == by_name["new"][0]["type"] == "mesh3d"
    contacts = by_name["adapted contacts"][0]
    assert contacts["type"] == "scatter3d"
    n = len(out["result"]["grasp"]["contacts"])
    assert len(_values(contacts["x"])) == n >= 2
    corr = out["result"]["correspondence"]
    assert len(_values(by_name["demo samples"][0]["x"])) == len(corr["demo_points"]) > 10
    assert len(_values(by_name["assigned new-mesh points"][0]["x"])) == len(corr["new_points"])
    assert out["id"] in layout["title"]["text"]


def _values(v: Any) -> np.ndarray:
    """A trace's coordinate array: a plain list, or plotly's typed {dtype, bdata} base64 form."""
    if isinstance(v, dict):
        return np.frombuffer(base64.b64decode(v["bdata"]), dtype=np.dtype(v["dtype"]))
    return np.asarray(v, dtype=float)


def test_stored_adaptations_are_capped_oldest_finished_first(client, demos):
    configure(client, max_adaptations=2)
    ids = []
    for _ in range(3):
        r = _adapt(client, k=1, demo_id=demos["mug"])
        assert r.status_code == 200, r.text
        ids.append(r.json()["id"])
    assert_problem(client.get(f"/adaptations/{ids[0]}"), 404, "not-found")
    for kept in ids[1:]:
        assert client.get(f"/adaptations/{kept}").status_code == 200


def test_pruning_never_deletes_queued_or_running_adaptations(client):
    from datetime import UTC, datetime, timedelta

    from service.storage import repository as repo
    from service.storage.models import Adaptation, AdaptationMesh

    runtime = client.app.state.graspdb
    t0 = datetime(2026, 1, 1, tzinfo=UTC)
    statuses = ["queued", "running", "succeeded", "failed", "error", "timeout", "succeeded"]
    with runtime.db.write_session() as s:
        for i, st in enumerate(statuses):  # oldest first
            s.add(Adaptation(id=f"{i:032x}", status=st, mesh_format="ply",
                             mesh=AdaptationMesh(data=b"x"),
                             options={}, created_at=t0 + timedelta(minutes=i)))
    with runtime.db.write_session() as s:
        assert repo.prune_adaptations(s, keep=2) == 3
    with runtime.db.read_session() as s:
        left = {a.id: a.status for a in s.query(Adaptation)}
    # the two unfinished ones and the two newest finished ones are left
    assert sorted(left.values()) == ["queued", "running", "succeeded", "timeout"]
    assert f"{6:032x}" in left and f"{5:032x}" in left


def test_the_typed_result_serves_exactly_the_json_stored(client, demos):
    """AdaptationResult in the OpenAPI describes the stored JSON; it drops and converts nothing
    (members it does not name are served too)."""
    from service.storage.models import Adaptation

    out = _adapt(client, k=2).json()
    runtime = client.app.state.graspdb
    with runtime.db.read_session() as s:
        stored = s.get(Adaptation, out["id"]).result
    assert out["result"] == stored
    assert {type(v) for v in out["result"]["grasp"]["contacts"][0].values()} == {int, list}
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    props = schema["AdaptationPublic"]["properties"]["result"]
    assert {"$ref": "#/components/schemas/AdaptationResult"} in props["anyOf"]
    assert set(schema["AdaptationResult"]["required"]) >= {"success", "attempts", "grasp"}


def test_adapt_takes_labels_in_preference_order_and_a_method(client, demos):
    r = _adapt(client, k=1, demo_id=demos["mug"], labels="body,rim")
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["options"]["labels"] == ["body", "rim"] and out["options"]["method"] == "default"
    result = out["result"]
    assert [a["grasp_label"] for a in result["attempts"]] == ["body", "rim"]
    assert result["method"] == "default"
    if result["success"]:  # the first success in preference order is chosen
        first = next(a for a in result["attempts"] if a["outcome"] == "success")
        assert result["grasp"]["label"] == first["grasp_label"]
        regions = result["grasp"]["regions"]
        assert len(regions) == len(result["grasp"]["contacts"])
        assert all(x["inside"] for x in regions)
    r = client.post("/adapt", files={"mesh": ("new.ply", NEW_MUG)},
                    data={"k": "1", "demo_id": str(demos["mug"]), "labels": ["rim", "body"],
                          "method": "thesis"})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["options"]["labels"] == ["rim", "body"] and out["options"]["method"] == "thesis"
    assert out["result"]["method"] == "thesis"
    assert out["result"]["grasp"]["regions"] == []  # the thesis has no regions
    assert_problem(_adapt(client, method="kim"), 422, "validation-error")
    assert_problem(_adapt(client, labels="rim,,body"), 422, "validation-error")
