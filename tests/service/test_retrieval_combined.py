"""The combined two-stage ranking and the novelty check behind POST /retrieve and POST /adapt.

A small library of generated household objects (two each of mug, cup, bottle and bowl from
``seed_data/library``) is stored; a third mug must be familiar and a long thin box (a
distractor of no stored category) novel. Runs on SQLite (the in-memory table ranks every demo)
and on PostgreSQL (pgvector gives the SH shortlist the combined ranking re-ranks).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from sqlalchemy import select, update

from graspcore.novelty import DEFAULT_LOCAL_NOVELTY
from graspcore.rerank import DEFAULT_RULE
from service.catalog import demos as catalog
from service.catalog.features import retrieval_version
from service.jobs import compute
from service.storage.models import DemoFeatures
from tests.service.conftest import REPO, configure, post_demo

LIBRARY = REPO / "seed_data" / "library"
NEW_MUG = (LIBRARY / "mug" / "mug_2007_02.ply").read_bytes()
ROD = trimesh.creation.box(extents=(0.4, 0.02, 0.02)).export(file_type="ply")
"""A long thin box: 40 cm x 2 cm, like nothing in the library (the distractor)."""


@pytest.fixture
def library(client):
    ids = {}
    for cat in ("mug", "cup", "bottle", "bowl"):
        for i in (0, 1):
            name = f"{cat}/{cat}_2007_0{i}"
            r = post_demo(client, mesh=(LIBRARY / f"{name}.ply").read_bytes(), filename="d.ply",
                          grasps=json.loads((LIBRARY / f"{name}.grasp.json").read_text()),
                          name=name, category=cat)
            assert r.status_code == 201, r.text
            ids[name] = r.json()["id"]
    return ids


def _retrieve(client, mesh, **data):
    return client.post("/retrieve", files={"mesh": ("q.ply", mesh)},
                       data={k: str(v) for k, v in data.items()})


def _adapt(client, mesh, **data):
    return client.post("/adapt", files={"mesh": ("new.ply", mesh)},
                       data={k: str(v) for k, v in data.items()})


def test_retrieve_reports_both_stages_and_a_familiar_novelty(client, library):
    r = _retrieve(client, NEW_MUG, k=5)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["retrieval"] == "combined" and out["count"] == 8
    cands = out["candidates"]
    assert len(cands) == 5 and cands[0]["category"] == "mug"
    scores = [c["score"] for c in cands]
    assert scores == sorted(scores)
    for c in cands:  # every candidate of k=5 is in the stage-2 shortlist (10)
        assert c["stage2_score"] is not None and c["score"] == pytest.approx(c["stage2_score"])
        assert set(c["terms"]) == {"sh", "size", "silhouette"}
        assert c["distance"] == pytest.approx(c["terms"]["sh"], abs=1e-5)
        # the documented rule, recomputed from the reported terms: stage 1 is SH alone, stage 2
        # adds size and silhouettes
        w, s = DEFAULT_RULE.weights, DEFAULT_RULE.scales
        stage1 = c["terms"]["sh"] / s["sh"]
        assert c["stage1_score"] == pytest.approx(stage1, rel=1e-4)
        assert c["stage2_score"] == pytest.approx(
            stage1 + w["size"] * c["terms"]["size"] / s["size"]
            + w["silhouette"] * c["terms"]["silhouette"] / s["silhouette"], rel=1e-4)
    n = out["novelty"]
    assert n["novel"] is False and n["rule"] == "local" and n["demo_id"] == cands[0]["demo_id"]
    assert n["score"] == pytest.approx(
        n["terms"]["score"] - DEFAULT_LOCAL_NOVELTY.radius_weight * n["terms"]["radius"])
    assert n["terms"]["score"] == pytest.approx(cands[0]["score"])
    assert n["score"] < n["threshold"]


def test_a_distractor_is_novel(client, library):
    out = _retrieve(client, ROD, k=3).json()
    n = out["novelty"]
    assert n["novel"] is True and n["score"] > n["threshold"], n
    assert len(out["candidates"]) == 3  # the ranking is still reported


def test_category_filter_and_sh_mode(client, library):
    out = _retrieve(client, NEW_MUG, k=3, category="bottle").json()
    assert {c["category"] for c in out["candidates"]} == {"bottle"}
    assert len(out["candidates"]) == 2
    configure(client, retrieval="sh")
    out = _retrieve(client, NEW_MUG, k=8).json()
    assert out["retrieval"] == "sh"
    distances = [c["distance"] for c in out["candidates"]]
    assert distances == sorted(distances)
    for c in out["candidates"]:
        assert c["score"] == c["stage1_score"] == c["distance"] and c["stage2_score"] is None
        assert c["terms"] == {"sh": c["distance"]}
    assert out["novelty"]["novel"] is False  # the combined ranking's novelty in both modes


def test_adapt_carries_the_ranking_and_novelty(client, library):
    r = _adapt(client, NEW_MUG, k=2, require_similar="true")
    assert r.status_code == 200, r.text
    result = r.json()["result"]
    assert result["retrieval"] == "combined" and result["novelty"]["novel"] is False
    assert result["outcome"] == ("success" if result["success"] else "failed")
    assert [c["category"] for c in result["candidates"]][:1] == ["mug"]
    by_id = {c["demo_id"]: c for c in result["candidates"]}
    assert result["attempts"]
    for a in result["attempts"]:
        c = by_id[a["demo_id"]]
        assert a["score"] == c["score"] and a["stage2_score"] == c["stage2_score"]
        assert a["distance"] == pytest.approx(c["distance"])
    assert result["attempts"][0]["demo_id"] == result["candidates"][0]["demo_id"]


def test_require_similar_refuses_a_distractor_with_a_clear_result(client, library):
    r = _adapt(client, ROD, k=2, require_similar="true")
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["status"] == "failed" and out["success"] is False and out["demo_id"] is None
    result = out["result"]
    assert result["outcome"] == "no_similar_demo" and result["success"] is False
    assert result["attempts"] == [] and result["grasp"] is None
    assert result["novelty"]["novel"] is True and len(result["candidates"]) == 2
    assert out["options"]["require_similar"] is True
    assert client.get(f"/adaptations/{out['id']}").json() == out
    # without require_similar the same upload is adapted as before, and says it is novel
    out = _adapt(client, ROD, k=1).json()
    assert out["result"]["outcome"] != "no_similar_demo" and out["result"]["attempts"]
    assert out["result"]["novelty"]["novel"] is True


def test_require_similar_with_a_forced_demo(client, library):
    mug = library["mug/mug_2007_00"]
    out = _adapt(client, ROD, demo_id=mug, require_similar="true").json()
    assert out["result"]["outcome"] == "no_similar_demo"
    assert out["result"]["novelty"]["demo_id"] == mug
    out = _adapt(client, NEW_MUG, demo_id=mug, require_similar="true").json()
    assert out["result"]["novelty"]["novel"] is False and out["result"]["attempts"]


def test_openapi_types_the_new_fields(client):
    spec = client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    assert {"score", "stage1_score", "stage2_score", "terms"} <= set(
        schemas["CandidatePublic"]["properties"])
    assert {"score", "threshold", "novel"} <= set(schemas["NoveltyPublic"]["required"])
    assert {"novelty", "retrieval"} <= set(schemas["RetrievePublic"]["properties"])
    assert {"novelty", "candidates", "outcome"} <= set(schemas["AdaptationResult"]["properties"])
    form = next(v for k, v in schemas.items() if k.startswith("Body_adapt"))
    assert form["properties"]["require_similar"]["type"] == "boolean"


def test_stale_retrieval_features_are_recomputed_alone(client, library):
    runtime = client.app.state.graspdb
    mug = library["mug/mug_2007_00"]
    with runtime.db.read_session() as s:
        before = s.execute(select(DemoFeatures).where(DemoFeatures.demo_id == mug)).scalar_one()
        want = (bytes(before.retrieval_stats), bytes(before.silhouettes),
                bytes(before.descriptor), bytes(before.features))
    with runtime.db.write_session() as s:  # as migration 0006 leaves an older row
        s.execute(update(DemoFeatures).where(DemoFeatures.demo_id == mug).values(
            retrieval_stats=None, silhouettes=None, retrieval_version=""))
    runtime.load_index()
    assert mug not in runtime.retrieval.ids() and len(runtime.retrieval) == 7
    calls = []

    def recompute(**kw):
        calls.append(kw["retrieval_only"])
        return compute.refresh_features(limits=runtime.limits,
                                        demo_samples=runtime.settings.demo_samples, **kw)

    n = catalog.refresh_stale(runtime.db, recompute=recompute,
                              demo_samples=runtime.settings.demo_samples)
    assert n == 1 and calls == [True]
    with runtime.db.read_session() as s:
        after = s.execute(select(DemoFeatures).where(DemoFeatures.demo_id == mug)).scalar_one()
        assert after.retrieval_version == retrieval_version()
        assert (bytes(after.retrieval_stats), bytes(after.silhouettes), bytes(after.descriptor),
                bytes(after.features)) == want  # deterministic; the rest untouched
    out = _retrieve(client, NEW_MUG, k=8).json()  # the table syncs by the catalog version
    assert mug in {c["demo_id"] for c in out["candidates"]}
    assert catalog.refresh_stale(runtime.db, recompute=recompute,
                                 demo_samples=runtime.settings.demo_samples) == 0


def test_query_features_match_the_stored_ones(client, library):
    """The upload's features are computed as a stored demo's are: the same mesh scores 0."""
    mesh = (LIBRARY / "bowl" / "bowl_2007_01.ply").read_bytes()
    first = _retrieve(client, mesh, k=1).json()["candidates"][0]
    assert first["demo_id"] == library["bowl/bowl_2007_01"]
    assert first["score"] == pytest.approx(0.0, abs=1e-4)
    assert np.isfinite(first["terms"]["silhouette"])


@pytest.mark.sqlite
def test_startup_recomputes_stale_retrieval_features(tmp_path):
    """A database whose rows lack retrieval features (as after migration 0006) gets them at
    the next start, and the combined ranking finds the demo."""
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from tests.service.conftest import make_settings

    settings = make_settings(tmp_path)
    mesh = (LIBRARY / "cup" / "cup_2007_00.ply").read_bytes()
    grasps = json.loads((LIBRARY / "cup" / "cup_2007_00.grasp.json").read_text())
    with TestClient(create_app(settings)) as c:
        demo_id = post_demo(c, mesh=mesh, grasps=grasps, name="cup", category="cup").json()["id"]
        db = c.app.state.graspdb.db
        with db.write_session() as s:
            s.execute(update(DemoFeatures).values(retrieval_stats=None, silhouettes=None,
                                                  retrieval_version="lfd-0"))
    with TestClient(create_app(settings)) as c:
        runtime = c.app.state.graspdb
        with runtime.db.read_session() as s:
            row = s.get(DemoFeatures, demo_id)
            assert row.retrieval_version == retrieval_version() and row.silhouettes
        assert runtime.retrieval.ids() == {demo_id}
        first = _retrieve(c, mesh, k=1).json()["candidates"][0]
        assert first["demo_id"] == demo_id and first["score"] == pytest.approx(0.0, abs=1e-4)


# -- the library's own novelty threshold (per-library conformal calibration) ----------------------
def _post_library_demo(client, name):
    cat = name.split("/")[0]
    r = post_demo(client, mesh=(LIBRARY / f"{name}.ply").read_bytes(), filename="d.ply",
                  grasps=json.loads((LIBRARY / f"{name}.grasp.json").read_text()),
                  name=name, category=cat)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _full_matrix_threshold(client, alpha):
    """The conformal threshold recomputed independently from the pairwise distance matrices of
    the stored demos (graspcore.crossval.pairwise_terms, every pair through stage 2), ranked by
    graspcore.crossval.ranking -- the matrix form of the two-stage order, DEFAULT_RULE's
    stage2_ratio included, so the best demo is the ranking's first and not the full matrix's
    argmin (the two differ once stage 2 may not re-order every shortlisted candidate): every
    demo d with a category fellow, its best other demo b, b's best demo other than b and d."""
    from graspcore.crossval import pairwise_terms, ranking
    from graspcore.novelty import conformal_threshold

    table = client.app.state.graspdb.retrieval
    snap = table.snapshot()
    feats = [table.features(i) for i in snap.ids]
    terms = pairwise_terms(feats, DEFAULT_RULE.stage1_terms + DEFAULT_RULE.stage2_terms)
    m = DEFAULT_RULE.combine(terms)
    cats = np.asarray(list(snap.categories))
    lib = np.arange(len(cats))
    scores = []
    for d in lib:
        if np.sum(cats == cats[d]) < 2:
            continue
        b = int(ranking(terms, DEFAULT_RULE, int(d), lib[lib != d])[0])
        nb = next(int(j) for j in ranking(terms, DEFAULT_RULE, b, lib) if j != d)
        scores.append(m[d, b] - DEFAULT_LOCAL_NOVELTY.radius_weight * m[b, nb])
    return conformal_threshold(np.asarray(scores), alpha)


def test_the_threshold_is_the_librarys_own_and_follows_its_demos(client, library):
    # default alpha 0.05 needs 39 demos with a category fellow: 8 fall back to the fixed one
    n = _retrieve(client, NEW_MUG, k=1).json()["novelty"]
    fixed = DEFAULT_LOCAL_NOVELTY.threshold  # 1.517 (0.748 before the radius weight of 0.5)
    assert n["calibration"] == {"threshold": fixed, "method": "fixed", "alpha": 0.05, "n": 8,
                                "eligible": 8, "demos": 8, "min_n": 39}
    assert n["threshold"] == fixed
    configure(client, novelty_alpha=0.2)  # 9 needed
    assert _retrieve(client, NEW_MUG, k=1).json()["novelty"]["calibration"]["method"] == "fixed"
    configure(client, novelty_alpha=0.3)  # 6 scores suffice
    n = _retrieve(client, NEW_MUG, k=1).json()["novelty"]
    cal = n["calibration"]
    assert (cal["method"], cal["n"], cal["eligible"], cal["demos"], cal["min_n"]) == (
        "conformal", 8, 8, 8, 6)
    assert n["threshold"] == cal["threshold"] == pytest.approx(
        _full_matrix_threshold(client, 0.3), abs=1e-5)
    before = cal["threshold"]
    # a new category: two flasks; the threshold is recomputed over 10 demos
    glass = [_post_library_demo(client, f"flask/flask_2007_0{i}") for i in (0, 1)]
    cal = _retrieve(client, NEW_MUG, k=1).json()["novelty"]["calibration"]
    assert (cal["n"], cal["eligible"], cal["demos"]) == (10, 10, 10)
    assert cal["threshold"] != pytest.approx(before)
    assert cal["threshold"] == pytest.approx(_full_matrix_threshold(client, 0.3), abs=1e-5)
    # a flask deleted: the other one has no fellow left and leaves the calibration
    assert client.delete(f"/demos/{glass[0]}").status_code == 204
    cal = _retrieve(client, NEW_MUG, k=1).json()["novelty"]["calibration"]
    assert (cal["n"], cal["eligible"], cal["demos"]) == (8, 8, 9)
    assert cal["threshold"] == pytest.approx(_full_matrix_threshold(client, 0.3), abs=1e-5)


def test_the_calibration_is_computed_by_queries_not_by_post_demos(client, library, monkeypatch):
    from graspcore import novelty

    calls = []
    real = novelty.calibrate_library

    def counted(*a, **kw):
        calls.append(1)
        return real(*a, **kw)

    monkeypatch.setattr(novelty, "calibrate_library", counted)
    _retrieve(client, NEW_MUG, k=1)
    _retrieve(client, ROD, k=1)
    assert len(calls) == 1  # once per library version, shared by its queries
    _post_library_demo(client, "glass/glass_2007_00")
    assert len(calls) == 1  # storing a demo only invalidates it
    _retrieve(client, NEW_MUG, k=1)
    assert len(calls) == 2


def test_require_similar_with_the_calibrated_threshold(client, library):
    configure(client, novelty_alpha=0.2)  # 9 scores needed
    for i in (0, 1):
        _post_library_demo(client, f"glass/glass_2007_0{i}")
    out = _adapt(client, ROD, k=2, require_similar="true").json()
    n = out["result"]["novelty"]
    assert out["result"]["outcome"] == "no_similar_demo" and out["result"]["attempts"] == []
    assert n["novel"] is True and n["calibration"]["method"] == "conformal"
    assert n["calibration"]["n"] == 10 and n["threshold"] == n["calibration"]["threshold"]
    out = _adapt(client, NEW_MUG, k=2, require_similar="true").json()
    n = out["result"]["novelty"]
    assert out["result"]["outcome"] != "no_similar_demo" and out["result"]["attempts"]
    assert n["novel"] is False and n["calibration"]["method"] == "conformal"
    assert out["result"]["candidates"][0]["category"] == "mug"
