"""Issue 20: the size term in stage 2 (CombinationRule.stage2), the vectorised cross-validation
and the choice of the placement by leave-one-category-out cross-validation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspcore.crossval import (
    _query_hits_one_by_one,
    choose_stage2,
    psb_scores,
    query_hits,
)
from graspcore.errors import GraspError
from graspcore.mesh import Mesh
from graspcore.mesh_io import mesh_from_arrays
from graspcore.rerank import (
    DEFAULT_RULE,
    SIZE_IN_STAGE1_RULE,
    CombinationRule,
    compute_features,
    rank,
    stack_features,
)


def _tm(t: trimesh.Trimesh) -> Mesh:
    return mesh_from_arrays(t.vertices, t.faces)


def _scaled(mesh: Mesh, s: float) -> Mesh:
    return mesh.transformed(np.diag([s, s, s, 1.0]))


BOX = _tm(trimesh.creation.box(extents=[0.05, 0.08, 0.2]))
POST = _tm(trimesh.creation.box(extents=[0.065, 0.065, 0.2]))  # another shape, the same size


@pytest.fixture(scope="module")
def boxes_and_a_post() -> tuple[list[str], list]:
    # one shape at many sizes (as in the generated primitive families, scaled 0.05-0.3 m) and a
    # different shape of about the query's size
    scales = (0.3, 0.4, 0.55, 0.7, 1.4, 1.9, 2.6, 3.5, 4.5, 6.0)
    names = [f"box{s}" for s in scales] + ["post"]
    meshes = [_scaled(BOX, s) for s in scales] + [POST]
    return names, [compute_features(m) for m in meshes]


def test_default_rule_places_size_in_stage2() -> None:
    assert DEFAULT_RULE.stage1_terms == ("sh",)
    assert DEFAULT_RULE.stage2_terms == ("size", "silhouette")
    assert SIZE_IN_STAGE1_RULE.stage1_terms == ("sh", "size")
    assert dict(DEFAULT_RULE.weights) == dict(SIZE_IN_STAGE1_RULE.weights)


def test_size_in_stage2_keeps_a_shape_of_another_size_ahead_of_another_shape(
        boxes_and_a_post: tuple[list[str], list]) -> None:
    names, feats = boxes_and_a_post
    query = compute_features(BOX)
    stored = stack_features(feats)
    new = [c.id for c in rank(query, names, stored, DEFAULT_RULE).candidates]
    old = [c.id for c in rank(query, names, stored, SIZE_IN_STAGE1_RULE).candidates]
    assert new[-1] == "post"  # every box, whatever its size, first
    assert old.index("post") < old.index("box3.5")  # size over every demo: the post moves up
    # within the shortlist, size still orders the boxes: the nearest sizes first
    assert set(new[:2]) == {"box0.7", "box1.4"}


def test_stage2_terms_only_for_the_shortlist(boxes_and_a_post: tuple[list[str], list]) -> None:
    names, feats = boxes_and_a_post
    rule = CombinationRule(weights=dict(DEFAULT_RULE.weights), scales=dict(DEFAULT_RULE.scales),
                           shortlist=3, stage2=("size", "silhouette"))
    got = rank(compute_features(BOX), names, stack_features(feats), rule).candidates
    for c in got[:3]:
        assert set(c.terms) == {"sh", "size", "silhouette"} and c.stage2_score == c.score
    for c in got[3:]:
        assert set(c.terms) == {"sh"} and c.stage2_score is None
        assert c.score == pytest.approx(c.terms["sh"] / rule.scales["sh"])
    rest = [c.terms["sh"] for c in got[3:]]
    assert rest == sorted(rest)  # beyond the shortlist: stage 1 (SH) order


def test_stage2_validation() -> None:
    scales = {"sh": 1.0, "size": 1.0, "silhouette": 1.0}
    w = {"size": 1.0, "silhouette": 1.0}
    for bad in (("size",), ("sh", "silhouette"), ("nope", "silhouette")):
        with pytest.raises(GraspError):
            CombinationRule(weights=w, scales=scales, stage2=bad)
    r = CombinationRule(weights=w, scales=scales, stage2=("silhouette", "size", "size"))
    assert r.stage2 == ("silhouette", "size") and r.stage1_terms == ("sh",)


def _random_terms(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for t in ("sh", "size", "silhouette"):
        x = rng.integers(0, 4, (n, n)).astype(float)  # many ties
        out[t] = x + x.T
    return out


@pytest.mark.parametrize("stage2", [("silhouette",), ("size", "silhouette")])
def test_vectorised_query_hits_equal_one_ranking_per_query(stage2: tuple[str, ...]) -> None:
    n = 23
    terms = _random_terms(n, 3)
    labels = [str(i % 4) for i in range(n)]
    rule = CombinationRule(weights={"size": 0.5, "silhouette": 2.0},
                           scales={"sh": 1.0, "size": 0.7, "silhouette": 1.3}, shortlist=5,
                           stage2=stage2)
    queries = list(range(0, n, 2))
    for db in (None, np.arange(1, n), np.arange(0, n, 3)):  # queries in, partly in, out
        np.testing.assert_array_equal(query_hits(terms, rule, labels, queries, db),
                                      _query_hits_one_by_one(terms, rule, labels, queries, db))


def test_choose_stage2_takes_the_placement_every_set_prefers() -> None:
    # fit set: two SH clusters, each of two classes that only size tells apart (size weighs
    # > 0); selection set: families told apart by SH, each at random sizes (as the generated
    # primitives): size over every candidate mixes them, size in stage 2 does not
    rng = np.random.default_rng(0)
    lab_f = [c for c in "abcd" for _ in range(4)]
    sh_f = np.repeat([0.0, 0.0, 3.0, 3.0], 4) + rng.normal(0, 0.05, 16)
    size_f = np.repeat([0.0, 1.6, 0.0, 1.6], 4) + rng.normal(0, 0.05, 16)
    lab_g = [c for c in "wxyz" for _ in range(6)]
    sh_g = np.repeat([0.0, 1.0, 2.0, 3.0], 6) + rng.normal(0, 0.05, 24)
    size_g = rng.uniform(0, 3.0, 24)

    def terms(sh: np.ndarray, size: np.ndarray) -> dict[str, np.ndarray]:
        d = np.abs(sh[:, None] - sh[None]) + 1e-3
        return {"sh": d, "size": np.abs(size[:, None] - size[None]), "silhouette": d}

    sets = [(terms(sh_f, size_f), lab_f, list(range(16))),
            (terms(sh_g, size_g), lab_g, list(range(24)))]
    scores, folds = choose_stage2(sets[:1], sets, ["size"], [(), ("size",)], score_on=1,
                                  shortlist=8)
    assert all(f.rule.weights.get("size", 0) > 0 for f in folds)
    assert all(f.rule.stage2_terms == ("size",) and f.objectives[1] > f.objectives[0]
               for f in folds)
    stage1 = CombinationRule(weights=dict(folds[0].rule.weights),
                             scales=dict(folds[0].rule.scales), shortlist=8)
    assert scores.first_tier > psb_scores(sets[1][0], stage1, lab_g,
                                          list(range(24))).first_tier
    # the held-out family's queries never enter its own choice: with only family w's queries
    # in the selection set, the objectives are those of the fit set alone
    only_w = (sets[1][0], lab_g, list(range(6)))
    _, alone = choose_stage2(sets[:1], [sets[0], only_w], ["size"], [(), ("size",)],
                             score_on=1, shortlist=8)
    assert [f.category for f in alone] == ["w"]
    r = alone[0].rule
    expected = [psb_scores(sets[0][0], CombinationRule(
        weights=dict(r.weights), scales=dict(r.scales), shortlist=8, stage2=("silhouette", *p)),
        lab_f, list(range(16))).objective for p in ((), ("size",))]
    assert alone[0].objectives == pytest.approx(tuple(expected))
