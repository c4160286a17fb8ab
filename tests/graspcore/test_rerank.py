"""Retrieval signals beyond the SH descriptor: shape statistics, silhouettes, the two-stage
combined ranking, its cross-validation and the novelty score."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import trimesh

from graspcore import silhouette
from graspcore.crossval import fit_weights, leave_one_category_out, pairwise_terms, psb_scores
from graspcore.errors import GraspError
from graspcore.mesh import Mesh
from graspcore.mesh_io import load_mesh, mesh_from_arrays
from graspcore.novelty import (
    DEFAULT_LOCAL_NOVELTY,
    DEFAULT_NOVELTY,
    assess,
    calibrate,
    calibrate_library,
    conformal_threshold,
    cross_validate,
    cross_validate_conformal,
    cross_validate_local,
    cross_validate_threshold,
    fit_local,
    leave_one_out_scores,
    library_scores,
    local_score,
    min_calibration,
    ranked_neighbours,
)
from graspcore.rerank import (
    DEFAULT_RULE,
    FULL_SHORTLIST_RULE,
    SH_ONLY,
    TERMS,
    CombinationRule,
    compute_features,
    rank,
    stack_features,
)
from graspcore.shape_stats import (
    ShapeStats,
    compute_shape_stats,
    principal_extents,
    size_distance,
)
from graspcore.silhouette import (
    IMAGE,
    closed_surface,
    compute_silhouettes,
    rasterise_triangles,
    render_silhouettes,
    silhouette_distance,
    view_permutations,
)
from tests.conftest import shared_mesh


def _tm(t: trimesh.Trimesh) -> Mesh:
    return mesh_from_arrays(t.vertices, t.faces)


def _rigid(seed: int) -> np.ndarray:
    m = trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))
    m[:3, 3] = np.random.default_rng(seed + 1).normal(size=3)
    return m


def _scaled(mesh: Mesh, s: float) -> Mesh:
    return mesh.transformed(np.diag([s, s, s, 1.0]))


CUP = _tm(trimesh.creation.annulus(r_min=0.035, r_max=0.04, height=0.09, sections=48))
BOX = _tm(trimesh.creation.box(extents=[0.05, 0.08, 0.2]))
BALL = _tm(trimesh.creation.icosphere(subdivisions=3, radius=0.04))


# -- shape statistics -------------------------------------------------------------------------
def test_principal_extents_of_a_box_are_its_sides_sorted() -> None:
    np.testing.assert_allclose(principal_extents(BOX.vertices, BOX.faces), [0.2, 0.08, 0.05],
                               rtol=1e-9)


def test_stats_invariant_to_rotation_and_translation() -> None:
    a = compute_shape_stats(BOX)
    b = compute_shape_stats(BOX.transformed(_rigid(3)))
    np.testing.assert_allclose(b.extents, a.extents, rtol=1e-6)
    assert b.shell == pytest.approx(a.shell, abs=1e-9)
    # the distributions are sampled: rotation changes the samples, not the distribution
    for name in ("d2", "a3", "d1"):
        assert np.abs(getattr(a, name) - getattr(b, name)).sum() < 0.15, name


def test_size_is_sensitive_to_scale_and_the_rest_is_not() -> None:
    a, b = compute_shape_stats(CUP), compute_shape_stats(_scaled(CUP, 2.0))
    np.testing.assert_allclose(b.extents, 2.0 * a.extents, rtol=1e-9)
    assert size_distance(a, b) == pytest.approx(np.log(2.0), rel=1e-9)
    np.testing.assert_allclose(b.proportions, a.proportions, atol=1e-9)
    assert b.shell == pytest.approx(a.shell, abs=1e-9)
    np.testing.assert_allclose(b.d2, a.d2, atol=1e-12)  # same samples, scaled: same histogram


def test_shell_tells_an_open_vessel_from_a_solid() -> None:
    # the open tube: inner + outer wall + two rings, against its hull's wall + two discs
    area = 2 * np.pi * (0.035 + 0.04) * 0.09 + 2 * np.pi * (0.04**2 - 0.035**2)
    hull = 2 * np.pi * 0.04 * 0.09 + 2 * np.pi * 0.04**2
    assert compute_shape_stats(CUP).shell == pytest.approx(np.log(area / hull), abs=0.01)
    assert abs(compute_shape_stats(BALL).shell) < 0.02
    assert abs(compute_shape_stats(BOX).shell) < 1e-6


def test_stats_deterministic_and_round_trip() -> None:
    a, b = compute_shape_stats(CUP), compute_shape_stats(CUP)
    np.testing.assert_array_equal(a.vector, b.vector)
    c = compute_shape_stats(CUP, seed=1)
    assert not np.array_equal(a.d2, c.d2)
    back = ShapeStats.from_vector(a.vector)
    np.testing.assert_allclose(back.vector, a.vector)
    with pytest.raises(GraspError):
        ShapeStats.from_vector(np.zeros(5))


# -- silhouettes ------------------------------------------------------------------------------
def test_rasteriser_fills_a_triangle_by_pixel_centres() -> None:
    tri = np.array([[[0.0, 0.0], [IMAGE, 0.0], [0.0, IMAGE]]])
    img = rasterise_triangles(tri)
    r, c = np.mgrid[:IMAGE, :IMAGE]
    expected = (c + 0.5) + (r + 0.5) <= IMAGE
    expected[0, 0] = expected[0, -1] = expected[-1, 0] = True  # corners are splatted
    assert (img != expected).sum() <= IMAGE  # only the hypotenuse's pixels may differ
    assert img[10, 10] and not img[60, 60]


def test_closed_surface_needs_every_edge_once_each_way() -> None:
    box = trimesh.creation.box()
    assert closed_surface(box.faces, len(box.vertices))
    assert not closed_surface(box.faces[1:], len(box.vertices))  # a hole
    flipped = box.faces.copy()
    flipped[0] = flipped[0, ::-1]  # one face wound the other way
    assert not closed_surface(flipped, len(box.vertices))
    assert not closed_surface(np.zeros((0, 3), dtype=int), 0)


@pytest.mark.parametrize("make", [
    lambda: trimesh.creation.torus(0.05, 0.02, major_sections=40, minor_sections=20),
    lambda: trimesh.creation.annulus(0.02, 0.05, height=0.08, sections=48),
    lambda: trimesh.creation.icosphere(3, radius=0.04),
])
def test_front_face_silhouettes_equal_all_face_silhouettes(make, monkeypatch) -> None:
    mesh = _tm(make())
    rot = trimesh.transformations.random_rotation_matrix(np.random.default_rng(4).random(3))
    assert closed_surface(mesh.faces, mesh.n_vertices)
    culled = render_silhouettes(mesh, rotation=rot[:3, :3])
    monkeypatch.setattr(silhouette, "closed_surface", lambda faces, n: False)
    every = render_silhouettes(mesh, rotation=rot[:3, :3])
    np.testing.assert_array_equal(culled, every)
    assert culled.any(axis=(1, 2)).all()


def test_dodecahedral_group_permutes_views() -> None:
    p = view_permutations()
    assert p.shape == (60, 10)
    assert len({tuple(r) for r in p}) == 60
    assert any((r == np.arange(10)).all() for r in p)


def test_silhouettes_invariant_to_translation_and_scale_and_group_rotations() -> None:
    a = compute_silhouettes(BOX)
    moved = _scaled(BOX, 3.0).transformed(np.array(
        [[1, 0, 0, 0.5], [0, 1, 0, -2.0], [0, 0, 1, 1.0], [0, 0, 0, 1.0]]))
    assert silhouette_distance(a, compute_silhouettes(moved)) < 1e-3 * np.abs(a.moments).sum()
    # a random rotation is matched by the nearest of the 60 rotations: far closer than a ball
    rot = compute_silhouettes(BOX.transformed(_rigid(5)))
    assert silhouette_distance(a, rot) < 0.5 * silhouette_distance(a, compute_silhouettes(BALL))


def test_silhouettes_deterministic() -> None:
    np.testing.assert_array_equal(compute_silhouettes(CUP).moments,
                                  compute_silhouettes(CUP).moments)


# -- combined ranking -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def library() -> tuple[list[str], list]:
    meshes = {"cup": CUP, "big_cup": _scaled(CUP, 2.5), "box": BOX, "ball": BALL,
              "cup2": _tm(trimesh.creation.annulus(r_min=0.03, r_max=0.036, height=0.085,
                                                   sections=40))}
    return list(meshes), [compute_features(m) for m in meshes.values()]


def test_features_pickle(library: tuple[list[str], list]) -> None:
    f = library[1][0]
    g = pickle.loads(pickle.dumps(f))
    np.testing.assert_array_equal(g.silhouettes, f.silhouettes)


def test_rank_prefers_same_size_and_reports_both_stages(library: tuple[list[str], list]) -> None:
    names, feats = library
    query = compute_features(_scaled(CUP, 1.05).transformed(_rigid(8)))
    stored = stack_features(feats)
    # stage 2 over the whole shortlist: size demotes the same shape at 2.5 times the size
    full = rank(query, names, stored, FULL_SHORTLIST_RULE)
    assert full.candidates[0].id == "cup"
    order = [c.id for c in full.candidates]
    assert order.index("cup2") < order.index("big_cup")  # SH alone cannot see size
    assert order.index("big_cup") < order.index("ball")
    got = rank(query, names, stored, DEFAULT_RULE)
    assert got.candidates[0].id == "cup"
    first = got.candidates[0]
    assert first.stage2_score is not None and first.score == first.stage2_score
    assert set(first.terms) == {"sh", "size", "silhouette"}
    sh = rank(query, names, stored, SH_ONLY)
    assert all(c.stage2_score is None for c in sh.candidates)
    assert [c.id for c in sh.candidates] == [names[i] for i in np.argsort(
        [c.terms["sh"] for c in sorted(sh.candidates, key=lambda c: names.index(c.id))])]
    assert pickle.loads(pickle.dumps(got)).candidates[0].id == "cup"


def test_stage2_ratio_keeps_stage1_order_beyond_the_ratio(
        library: tuple[list[str], list]) -> None:
    """Stage 2 re-orders only candidates whose stage-1 score is within stage2_ratio of the best;
    the rest follow in stage-1 order. The scaled copy of the query's shape (SH ~ 0) stays above
    the other small cup, whose SH score is more than 5 times the best's."""
    names, feats = library
    query = compute_features(_scaled(CUP, 1.05).transformed(_rigid(8)))
    got = rank(query, names, stack_features(feats), DEFAULT_RULE).candidates
    assert DEFAULT_RULE.stage2_ratio == 5.0
    best = got[0].stage1_score
    inside = [c for c in got if c.stage1_score <= 5.0 * best]
    outside = [c for c in got if c.stage1_score > 5.0 * best]
    assert inside and outside and got[:len(inside)] == tuple(inside)
    assert [c.stage2_score for c in inside] == sorted(c.stage2_score for c in inside)
    assert [c.stage1_score for c in outside] == sorted(c.stage1_score for c in outside)
    assert all(c.stage2_score is not None for c in got)  # all 5 were shortlisted and scored
    order = [c.id for c in got]
    assert order.index("big_cup") < order.index("cup2")
    # ratio 1: stage 2 only breaks exact stage-1 ties, i.e. the SH order
    one = CombinationRule(weights=dict(DEFAULT_RULE.weights), scales=dict(DEFAULT_RULE.scales),
                          stage2=DEFAULT_RULE.stage2, stage2_ratio=1.0)
    sh = rank(query, names, stack_features(feats), SH_ONLY).candidates
    assert [c.id for c in rank(query, names, stack_features(feats), one).candidates] == [
        c.id for c in sh]
    for bad in (0.5, float("nan"), True, "5"):
        with pytest.raises(GraspError):
            CombinationRule(weights={}, scales={"sh": 1.0}, stage2_ratio=bad)


def test_crossval_ranking_applies_the_stage2_ratio(library: tuple[list[str], list]) -> None:
    """graspcore.crossval's matrix ranking (used to fit and cross-validate) orders as rank()."""
    from graspcore.crossval import query_hits, ranking

    names, feats = library
    terms = pairwise_terms(feats, DEFAULT_RULE.stage1_terms + DEFAULT_RULE.stage2_terms)
    for rule in (DEFAULT_RULE, FULL_SHORTLIST_RULE):
        for q in range(len(feats)):
            others = [i for i in range(len(feats)) if i != q]
            got = rank(feats[q], others, stack_features([feats[i] for i in others]), rule)
            assert list(ranking(terms, rule, q, np.arange(len(feats)))) == [
                c.id for c in got.candidates]
        labels = ["cup", "cup", "box", "ball", "cup"]
        h = query_hits(terms, rule, labels, [0, 1, 4])
        from graspcore.crossval import _query_hits_one_by_one
        np.testing.assert_array_equal(h, _query_hits_one_by_one(terms, rule, labels, [0, 1, 4]))


def test_shortlist_limits_stage2(library: tuple[list[str], list]) -> None:
    names, feats = library
    rule = CombinationRule(weights=dict(DEFAULT_RULE.weights), scales=dict(DEFAULT_RULE.scales),
                           shortlist=2)
    got = rank(feats[0], names, stack_features(feats), rule)
    assert sum(c.stage2_score is not None for c in got.candidates) == 2


def test_rule_validation() -> None:
    with pytest.raises(GraspError):
        CombinationRule(weights={"nope": 1.0}, scales={"sh": 1.0})
    with pytest.raises(GraspError):
        CombinationRule(weights={"size": 1.0}, scales={"sh": 1.0})  # no scale for size
    with pytest.raises(GraspError):
        CombinationRule(weights={"size": -1.0}, scales={"sh": 1.0, "size": 1.0})


def test_crossval_recovers_the_informative_signal() -> None:
    # two classes that only size separates: SH alone is at chance, SH + size is perfect
    rng = np.random.default_rng(0)
    n = 12
    labels = ["small"] * (n // 2) + ["large"] * (n // 2)
    size = np.r_[rng.normal(0, 0.05, n // 2), rng.normal(1.0, 0.05, n // 2)]
    sh = rng.random((n, 1))
    terms = {"sh": np.abs(sh - sh.T) + 1e-3, "size": np.abs(size[:, None] - size[None])}
    q = list(range(n))
    fit = fit_weights([(terms, labels, q, np.arange(n))], ["size"])
    assert fit.rule.weights.get("size", 0) > 0
    assert psb_scores(terms, fit.rule, labels, q).nn == 1.0
    assert psb_scores(terms, SH_ONLY, labels, q).nn < 0.9


def test_loco_never_fits_on_the_scored_category() -> None:
    # category "c" is only separable with the size term; the other categories need none
    labels = ["a", "a", "b", "b", "c", "c"]
    sh = np.array([0.0, 0.01, 1.0, 1.01, 0.5, 0.5])
    size = np.array([0.0, 0.0, 0.0, 0.0, 5.0, -5.0])
    terms = {"sh": np.abs(sh[:, None] - sh[None]) + 1e-3, "size":
             np.abs(size[:, None] - size[None])}
    scores, folds = leave_one_category_out([(terms, labels, list(range(6)))], ["size"])
    fold_c = next(f for f in folds if f.category == "c")
    assert fold_c.rule.weights == {}  # nothing in a and b asks for size
    assert scores.queries == 6


def test_pairwise_terms_symmetric(library: tuple[list[str], list]) -> None:
    t = pairwise_terms(library[1], TERMS)
    for name in ("sh", "size", "d2", "silhouette"):
        np.testing.assert_allclose(t[name], t[name].T, atol=1e-6)
        assert np.allclose(np.diag(t[name]), 0.0, atol=1e-6)


# -- novelty ----------------------------------------------------------------------------------
def test_calibrate_separates_and_cross_validates() -> None:
    rng = np.random.default_rng(1)
    fam = rng.normal(1.0, 0.1, 20)
    new = rng.normal(3.0, 0.1, 10)
    terms = {"silhouette": np.r_[fam, new], "sh": rng.random(30)}
    y = np.r_[np.zeros(20, bool), np.ones(10, bool)]
    rule = calibrate(terms, y, {"silhouette": 1.0, "sh": 1.0}, signals=("silhouette", "sh"))
    assert "silhouette" in rule.weights and 1.0 < rule.threshold / rule.weights["silhouette"] < 3.0
    folds = [f"c{i % 4}" for i in range(20)] + [f"d{i}" for i in range(10)]
    cv = cross_validate(terms, y, folds, {"silhouette": 1.0, "sh": 1.0},
                        signals=("silhouette", "sh"))
    assert cv.true_positive_rate == 1.0 and cv.false_positive_rate == 0.0


def test_fit_local_chooses_the_radius_weight_that_separates() -> None:
    """Two libraries: in "dense" the familiar queries' best demos have small radii, in "sparse"
    large ones; only score - 1 * radius separates both with one threshold, and score alone
    separates neither. Then the same choice held out fold by fold."""
    rng = np.random.default_rng(2)
    radius = np.r_[rng.uniform(0.1, 0.2, 10), rng.uniform(2.0, 2.2, 10),  # familiar
                   rng.uniform(0.1, 0.2, 5), rng.uniform(2.0, 2.2, 5)]  # novel
    score = np.r_[radius[:20] + rng.uniform(0.0, 0.3, 20), radius[20:] + 1.0]
    y = np.r_[np.zeros(20, bool), np.ones(10, bool)]
    groups = ["dense"] * 10 + ["sparse"] * 10 + ["dense"] * 5 + ["sparse"] * 5
    rule = fit_local(score, radius, y, groups)
    assert rule.radius_weight == 1.0 and 0.3 < rule.threshold < 1.0
    assert fit_local(score, radius, y, groups, radius_weights=(0.0,)).radius_weight == 0.0
    no_radius = fit_local(score, radius, y, groups, radius_weights=(0.0,))
    flagged = no_radius.local(score, radius) > no_radius.threshold
    assert (flagged != y).any()  # score alone cannot separate both libraries
    folds = [f"c{i % 4}" for i in range(20)] + [f"d{i}" for i in range(10)]
    cv = cross_validate_local(score, radius, y, folds, groups)
    assert cv.true_positive_rate == 1.0 and cv.false_positive_rate == 0.0
    assert {r.radius_weight for r in cv.rules} == {1.0}
    with pytest.raises(GraspError):
        cross_validate_local(score, radius, y, folds[:-1], groups)


def test_conformal_threshold_is_the_split_conformal_order_statistic() -> None:
    c = np.arange(1.0, 40.0)  # 39 familiar scores 1..39
    assert conformal_threshold(c, 0.05) == 38.0  # k = ceil(40 * 0.95) = 38
    assert conformal_threshold(c[::-1], 0.1) == 36.0  # order does not matter
    assert conformal_threshold(c[:18], 0.05) == float("inf")  # 18 < 19: cannot promise 5 %
    with pytest.raises(GraspError):
        conformal_threshold(c, 0.0)
    # the promise: over many exchangeable draws, a new familiar score exceeds it <= alpha
    rng = np.random.default_rng(3)
    above = [rng.normal() > conformal_threshold(rng.normal(size=30), 0.1) for _ in range(4000)]
    assert np.mean(above) <= 0.1 + 0.015


def _clusters() -> tuple[np.ndarray, np.ndarray]:
    """Points on a line: two tight categories and one far outlier; score = |distance|."""
    x = np.r_[0.0, 0.1, 0.2, 0.3, 5.0, 5.1, 5.2, 5.35, 20.0]
    cats = np.array(["a"] * 4 + ["b"] * 4 + ["z"])
    return np.abs(x[:, None] - x[None]), cats


def test_local_and_leave_one_out_scores_by_hand() -> None:
    m, cats = _clusters()
    lib = np.arange(8)
    # query 0 (x=0): best 1 (0.1), radius of 1 without 0 = 0.1 (to 2) -> 0
    assert local_score(m, 0, lib, radius_weight=1.0) == pytest.approx(0.0)
    # the outlier: best 7 (14.65), radius of 7 = 0.15 -> 14.5
    assert local_score(m, 8, lib, radius_weight=1.0) == pytest.approx(14.5)
    # the default keeps half of the radius: 0.1 - 0.05, 14.65 - 0.075
    assert DEFAULT_LOCAL_NOVELTY.radius_weight == 0.5
    assert local_score(m, 0, lib) == pytest.approx(0.05)
    assert local_score(m, 8, lib) == pytest.approx(14.575)
    assert local_score(m, 0, np.array([0, 1])) == float("inf")
    loo = leave_one_out_scores(m, cats, lib)
    assert len(loo) == 8 and np.all(loo < 0.2)
    # a category of one has no fellow: not a calibration score
    assert len(leave_one_out_scores(m, cats)) == 8


def _matrix_neighbours(m: np.ndarray):
    def neighbours(r: int) -> list[tuple[int, float]]:
        order = [int(j) for j in np.argsort(m[r], kind="stable") if j != r]
        return [(j, float(m[r, j])) for j in order]
    return neighbours


def test_min_calibration_keeps_the_largest_score_above_the_threshold() -> None:
    assert [min_calibration(a) for a in (0.05, 0.1, 0.2)] == [39, 19, 9]
    for a in (0.05, 0.1, 0.2, 0.3):
        n = min_calibration(a)
        c = np.arange(n, dtype=float)
        assert conformal_threshold(c, a) < c.max()  # not set by the single largest score
        assert conformal_threshold(c[:-1], a) in (c[:-1].max(), float("inf"))
    with pytest.raises(GraspError):
        min_calibration(1.0)


def test_library_scores_are_the_leave_one_out_scores() -> None:
    m, cats = _clusters()
    got, eligible = library_scores(list(cats), _matrix_neighbours(m))
    want = leave_one_out_scores(m, cats)
    assert eligible == 8
    np.testing.assert_allclose(np.sort(got), np.sort(want))
    # a bounded, seeded sample of them
    few, eligible = library_scores(list(cats), _matrix_neighbours(m), limit=3)
    assert eligible == 8 and len(few) == 3 and set(few.round(9)) <= set(want.round(9))
    np.testing.assert_array_equal(few, library_scores(list(cats), _matrix_neighbours(m),
                                                      limit=3)[0])


def test_calibrate_library_is_conformal_or_falls_back_to_the_fixed_threshold() -> None:
    m, cats = _clusters()
    small = calibrate_library(list(cats), _matrix_neighbours(m))  # 8 < 39 scores
    assert (small.method, small.n, small.eligible, small.demos) == ("fixed", 8, 8, 9)
    assert small.threshold == DEFAULT_LOCAL_NOVELTY.threshold
    assert calibrate_library(list(cats), _matrix_neighbours(m), alpha=0.2).method == "fixed"
    cal = calibrate_library(list(cats), _matrix_neighbours(m), alpha=0.3)  # 8 >= 6 scores
    assert cal.method == "conformal" and cal.n == 8
    assert cal.threshold == conformal_threshold(leave_one_out_scores(m, cats), 0.3)
    # the outlier (its own category) is not calibrated on; as a query it is novel
    assert local_score(m, 8, np.arange(8)) > cal.threshold
    one = calibrate_library(["a"] * 9, _matrix_neighbours(m), alpha=0.3)  # all one kind
    assert one.n == 9 and one.threshold == conformal_threshold(
        leave_one_out_scores(m, ["a"] * 9), 0.3)
    assert cal.to_json()["min_n"] == 6


def test_ranked_neighbours_rank_each_row_without_itself(library: tuple[list[str], list]) -> None:
    """A stored row's neighbours are its ranking as a query of the library without it: with
    DEFAULT_RULE's stage2_ratio the best *other* row sets the ratio, not the row's own zero
    SH distance (which would leave every other row in SH order)."""
    names, feats = library
    nb = ranked_neighbours(stack_features(feats))
    for r in range(len(feats)):
        others = [i for i in range(len(feats)) if i != r]
        got = rank(feats[r], others, stack_features([feats[i] for i in others]), DEFAULT_RULE,
                   k=2).candidates
        assert nb(r) == [(int(c.id), c.score) for c in got]


def test_ranked_neighbours_match_the_full_matrix(library: tuple[list[str], list]) -> None:
    """With no more demos than the stage-2 shortlist, the two-stage ranking's neighbours are
    the full pairwise matrix's."""
    _, feats = library
    terms = pairwise_terms(feats, DEFAULT_RULE.stage1_terms + DEFAULT_RULE.stage2_terms)
    m = DEFAULT_RULE.combine(terms)
    # stage 2 over the whole shortlist (DEFAULT_RULE's stage2_ratio can keep a candidate in
    # its stage-1 place: test_crossval_ranking_applies_the_stage2_ratio)
    nb = ranked_neighbours(stack_features(feats), FULL_SHORTLIST_RULE)
    for r in range(len(feats)):
        want = _matrix_neighbours(m)(r)[:2]
        assert [j for j, _ in nb(r)] == [j for j, _ in want]
        np.testing.assert_allclose([v for _, v in nb(r)], [v for _, v in want], rtol=1e-5)


def test_batched_neighbours_above_exact_rows_match_rank(library: tuple[list[str], list]) -> None:
    """Above EXACT_ROWS the calibration ranks its demos in blocks (one matrix product); the
    neighbours and their scores are the ones rank() gives each row as a query."""
    from graspcore.rerank import EXACT_ROWS, RetrievalFeatures

    _, feats = library
    base = stack_features(feats)
    rng = np.random.default_rng(3)
    n = EXACT_ROWS + 100
    pick = rng.integers(0, len(feats), n)
    arrays = {"sh": np.abs(base["sh"][pick] + rng.normal(0, 0.02, (n, base["sh"].shape[1])))
              .astype(np.float32),
              "stats": (base["stats"][pick]
                        * np.exp(rng.normal(0, 0.05, (n, base["stats"].shape[1])))
                        ).astype(np.float32),
              "silhouettes": base["silhouettes"][pick]}
    rows = [0, 7, 123, n - 1]
    nb = ranked_neighbours(arrays)
    nb.prefetch(rows)
    for r in rows:
        q = RetrievalFeatures(sh=arrays["sh"][r], stats=arrays["stats"][r],
                              silhouettes=arrays["silhouettes"][r])
        # as a query of the library without row r
        others = [i for i in range(n) if i != r]
        sub = {k: v[others] for k, v in arrays.items()}
        want = [(int(c.id), c.score) for c in rank(q, others, sub, DEFAULT_RULE,
                                                     k=2).candidates]
        assert [j for j, _ in nb(r)] == [j for j, _ in want]
        np.testing.assert_allclose([v for _, v in nb(r)], [v for _, v in want], atol=1e-4)


def test_cross_validate_conformal_uses_only_the_calibration_it_is_given() -> None:
    m, cats = _clusters()
    ex = list(range(9))
    y = np.r_[np.zeros(8, bool), True]
    scores = np.array([local_score(m, i, np.arange(8)) for i in ex])
    seen: list[str] = []

    def calibration(fold: str) -> np.ndarray:
        seen.append(fold)
        return np.linspace(0.0, 0.2, 40)  # 40 familiar scores: threshold 0.195

    cv = cross_validate_conformal(scores, y, list(cats), calibration, 0.05)
    assert sorted(seen) == ["a", "b", "z"]
    assert cv.true_positive_rate == 1.0 and cv.false_positive_rate == 0.0
    assert all(r.threshold == pytest.approx(0.19487, abs=1e-4) for r in cv.rules)
    # the same examples through the Youden loop agree, and fold counts are checked
    assert cross_validate_threshold(scores, y, list(cats)).false_positive_rate == 0.0
    with pytest.raises(GraspError):
        cross_validate_conformal(scores, y, list(cats)[:5], calibration)


def test_assess_flags_an_unrelated_object(library: tuple[list[str], list]) -> None:
    names, feats = library
    same = assess(compute_features(_scaled(CUP, 1.02)), feats[names.index("cup")])
    assert not same.novel and same.score < DEFAULT_NOVELTY.threshold
    cups = [n for n in names if "cup" in n]  # a service seeded with cups only
    plate = compute_features(_tm(trimesh.creation.box(extents=[0.25, 0.25, 0.015])))
    best = rank(plate, cups, stack_features([feats[names.index(n)] for n in cups])).candidates[0]
    far = assess(plate, feats[names.index(str(best.id))])
    assert far.novel and far.score > same.score


def test_real_mug_nearest_is_a_mug_not_the_bowl() -> None:
    mug = load_mesh(shared_mesh("mug/graspit_mug.ply").read_bytes(), "ply")
    others = {p: load_mesh(shared_mesh(p).read_bytes(), "ply")
              for p in ("mug/ycb_025_mug.ply", "bowl/ycb_024_bowl.ply",
                        "bottle/ycb_006_mustard_bottle.ply")}
    feats = [compute_features(m) for m in others.values()]
    got = rank(compute_features(mug), list(others), stack_features(feats))
    assert got.candidates[0].id == "mug/ycb_025_mug.ply"


def test_rank_with_index_distances_matches_own(library: tuple[list[str], list]) -> None:
    from graspcore.rerank import sh_distances
    from graspcore.retrieval import DemoIndex

    names, feats = library
    stored = stack_features(feats)
    index = DemoIndex()
    index.add_many(names, stored["sh"])
    q = compute_features(_scaled(CUP, 1.1))
    hits = dict(index.query(q.sh, len(names)))
    given = rank(q, names, stored, DEFAULT_RULE, sh=np.array([hits[n] for n in names]))
    own = rank(q, names, stored, DEFAULT_RULE)
    assert [c.id for c in given.candidates] == [c.id for c in own.candidates]
    np.testing.assert_allclose([c.score for c in given.candidates],
                               [c.score for c in own.candidates], rtol=1e-5)
    # the expanded float32 form used above EXACT_ROWS agrees with the exact one
    big = np.repeat(stored["sh"], 1000, axis=0)
    np.testing.assert_allclose(sh_distances(q.sh, big)[:: 1000], sh_distances(q.sh, stored["sh"]),
                               atol=2e-3)


def test_local_novelty_uses_the_nearest_demos_neighbourhood(
        library: tuple[list[str], list]) -> None:
    from graspcore.novelty import LocalNoveltyRule, neighbour_radius

    names, feats = library
    i = names.index("cup")
    others = stack_features([f for j, f in enumerate(feats) if j != i])
    r = neighbour_radius(feats[i], others)
    # the radius is the combined score to the best other demo of the ranking: big_cup (the same
    # shape, SH ~ 0) under DEFAULT_RULE's stage2_ratio, cup2 (the other small cup) without it
    got = rank(feats[i], [n for n in names if n != "cup"], others)
    assert r == pytest.approx(got.candidates[0].score) and got.candidates[0].id == "big_cup"
    full = neighbour_radius(feats[i], others, FULL_SHORTLIST_RULE)
    got = rank(feats[i], [n for n in names if n != "cup"], others, FULL_SHORTLIST_RULE)
    assert full == pytest.approx(got.candidates[0].score) and got.candidates[0].id == "cup2"
    rule = LocalNoveltyRule(threshold=0.5)
    assert rule.assess(score=r + 0.4, radius=r).novel is False
    assert rule.assess(score=r + 0.6, radius=r).novel is True
    half = LocalNoveltyRule(threshold=0.5, radius_weight=0.5)
    n = half.assess(score=r + 0.4, radius=r)
    assert n.score == pytest.approx(0.4 + 0.5 * r) and n.novel is (0.4 + 0.5 * r > 0.5)
    with pytest.raises(GraspError):
        LocalNoveltyRule(threshold=0.5, radius_weight=-1.0)
    assert neighbour_radius(feats[i], stack_features([])) == float("inf")
