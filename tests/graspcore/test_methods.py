"""method="thesis" against the default, and the demonstrated regions (graspcore.regions)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

import graspcore.pipeline as pipeline
from graspcore.adaptation import hill_climb, search_graph, vertex_graph
from graspcore.correspondence import CorrespondenceParams, pairwise_potentials
from graspcore.datasets import families
from graspcore.errors import GraspSpecError
from graspcore.grasp import Grasp
from graspcore.mesh_io import mesh_from_arrays
from graspcore.pipeline import AdaptParams, Candidate, adapt, method_params
from tests.graspcore.test_pipeline import FAST, cup, rim_grasp

# Table 6.1 of the thesis: cross(v_k, v_l) on the demo (X) and the new (Y) mesh
CROSS_X = np.array([[0, 0, 0, 0], [0, 0, 1, -1], [0, -1, 0, 1], [0, 1, -1, 0]], dtype=float)
CROSS_Y = np.array([[0, 1, 0, -1], [-1, 0, 0, 1], [0, 0, 0, 0], [1, -1, 0, 0]], dtype=float)


@pytest.mark.parametrize(("assignment", "thesis_value"),
                         [((0, 1, 2, 3), 1.8684e-22), ((2, 0, 1, 3), 0.9692)])
def test_ordered_pairs_reproduce_the_worked_example(assignment, thesis_value) -> None:
    """Eqs. 6.8-6.9: prod over the 12 ordered pairs of N(x_Y; x_X, 0.4) (normal PDFs)."""
    zero = np.zeros((4, 4))
    demo = SimpleNamespace(geodesic=zero, cross=CROSS_X)
    new = SimpleNamespace(geodesic=zero, cross=CROSS_Y)
    labels = np.tile(np.arange(4), (4, 1))
    sigma = 0.4
    pdf_constant = (1 / (sigma * np.sqrt(2 * np.pi))) ** 12  # the thesis writes a PDF
    a = np.asarray(assignment)
    iu = np.triu_indices(4, 1)

    def product(ordered: bool) -> float:
        psi = pairwise_potentials(demo, new, labels, 1.0, sigma,  # type: ignore[arg-type]
                                  ordered_pairs=ordered).astype(np.float64)
        return float(np.prod(psi[iu[0], iu[1], a[iu[0]], a[iu[1]]]))

    assert pdf_constant * product(True) == pytest.approx(thesis_value, rel=1e-3)
    if assignment == (0, 1, 2, 3):  # unordered pairs: the square root, an effective sigma*sqrt2
        assert product(False) == pytest.approx(np.sqrt(product(True)), rel=1e-4)
        assert pdf_constant * product(False) > 1e3 * thesis_value


def _spy(monkeypatch: pytest.MonkeyPatch) -> dict[str, list[Any]]:
    seen: dict[str, list[Any]] = {"correspond": [], "adapt_grasp": []}
    real_corr, real_adapt = pipeline.correspond, pipeline.adapt_grasp

    def corr(*args: Any, **kwargs: Any) -> Any:
        seen["correspond"].append(kwargs)
        return real_corr(*args, **kwargs)

    def adapt_grasp(*args: Any, **kwargs: Any) -> Any:
        seen["adapt_grasp"].append((args, kwargs))
        return real_adapt(*args, **kwargs)

    monkeypatch.setattr(pipeline, "correspond", corr)
    monkeypatch.setattr(pipeline, "adapt_grasp", adapt_grasp)
    return seen


def test_the_thesis_switch_changes_every_component(monkeypatch: pytest.MonkeyPatch) -> None:
    demo, new = cup(), cup(r=0.045, h=0.095)
    cand = [Candidate("a", demo, [rim_grasp(demo)])]
    seen = _spy(monkeypatch)
    default = adapt(new, cand, FAST)
    thesis = adapt(new, cand, replace(FAST, method="thesis"))
    assert (default.method, thesis.method) == ("default", "thesis")
    (cd, ct) = (seen["correspond"][0]["params"], seen["correspond"][1]["params"])
    assert (cd.top_k, cd.relabel_iterations, cd.ordered_pairs, cd.refine) == (32, 5, False, True)
    assert (ct.top_k, ct.relabel_iterations, ct.ordered_pairs, ct.refine) == (None, 0, True, False)
    assert (cd.spectral, ct.spectral) == (False, False)
    assert seen["correspond"][0]["demo_mesh"] is demo  # the spectral refinement needs it
    assert (ct.sigma_s, ct.sigma_g, ct.sigma_c, ct.max_iterations) == (0.03, 0.3, 0.4, 30)
    (args_d, kd), (args_t, kt) = seen["adapt_grasp"]
    assert args_t[2].n_vertices == new.n_vertices  # the thesis does not refine a coarse mesh
    assert kd["snap_radius"] > 0 and kd["keep_shape"] and kd["moves"] == "single"
    assert kd["allowed"] is not None and not kd["plain_quality"]
    assert kt["snap_radius"] == 0 and not kt["keep_shape"] and kt["moves"] == "all"
    assert kt["allowed"] is None and kt["plain_quality"] and kt["max_drift"] is None
    # the thesis's climb stops at its first local maximum whatever ``search`` asks
    assert kt["search"] == "greedy"
    assert method_params(replace(FAST, method="thesis", search="best_first")).search == "greedy"
    assert kd["graph"].n_nodes < args_d[2].n_vertices  # the coarse search graph
    assert args_d[2].n_vertices > new.n_vertices  # the default refines this coarse cup
    assert kt["graph"].n_nodes == args_t[2].n_vertices  # the mesh's own vertex graph
    # no refinement onto the full mesh: the thesis's contacts start at new samples
    assert default.grasp is not None and thesis.grasp is not None
    assert thesis.grasp.regions == () and len(default.grasp.regions) == 3
    p = method_params(replace(FAST, method="thesis"))
    assert (p.regions, p.refine_coarse, p.height_limit, p.min_confidence) == (False, False,
                                                                               None, 0.0)


def test_thesis_acceptance_is_epsilon_alone() -> None:
    demo, new = cup(), cup(r=0.045)
    g = rim_grasp(demo)
    res = adapt(new, [Candidate("a", demo, [g])], FAST)
    adapted = res.grasps[0]
    outside = replace(adapted, in_region=(False,) * len(adapted.vertices),
                      drift=np.full(len(adapted.vertices), 5.0))
    full = g.with_mesh_normals(demo)
    assert adapted.final_epsilon > 0.01
    assert pipeline.judge(demo, full, new, outside, 1.0, FAST) == "drifted"
    assert pipeline.judge(demo, full, new, replace(outside, drift=adapted.drift), 1.0,
                          FAST) == "off_region"
    thesis = method_params(replace(FAST, method="thesis"))
    assert pipeline.judge(demo, full, new, outside, 0.0, thesis) == "ok"


def test_plain_quality_stops_where_the_distance_to_force_closure_climbs() -> None:
    m = cup()
    top = np.flatnonzero(m.vertices[:, 2] > m.bounds[1, 2] - 1e-9)
    start = top[:2]  # two contacts on the rim: no force closure
    plain = hill_climb(m, start, plain_quality=True, max_rounds=5)
    assert plain.initial_epsilon == 0.0 and plain.rounds == 0
    assert plain.stop_reason == "local_maximum"
    graded = hill_climb(m, start, max_rounds=5)
    assert graded.rounds > 0


def test_vertex_graph_is_the_mesh_adjacency() -> None:
    m = cup()
    g = vertex_graph(m)
    assert g.n_nodes == m.n_vertices
    v = 17
    expected = set(m.edges[m.edges[:, 0] == v, 1]) | set(m.edges[m.edges[:, 1] == v, 0])
    assert set(g.neighbours(v).tolist()) == expected


def test_allowed_keeps_every_contact_in_its_region() -> None:
    m = cup()
    a = np.radians([0, 40, 180])  # a poor grasp the climb improves
    pts = np.stack([0.04 * np.cos(a), 0.04 * np.sin(a), np.full(3, 0.05)], 1)
    start = m.nearest_vertices(pts)
    h = (m.vertices[:, 2] - m.bounds[0, 2]) / np.ptp(m.bounds[:, 2])
    band = (np.abs(h - 0.5) < 0.08) & (np.linalg.norm(m.vertices[:, :2], axis=1) > 0.038)
    allowed = np.tile(band, (3, 1))
    res = hill_climb(m, start, allowed=allowed, epsilon=0.5, max_rounds=10,
                     graph=search_graph(m, 0.03))
    assert res.rounds > 0 and band[res.vertices].all()
    with pytest.raises(GraspSpecError, match="allowed"):
        hill_climb(m, start, allowed=band[None])


@pytest.fixture(scope="module")
def bottles() -> tuple[Any, Any]:
    obj = families.generate("bottle")
    v = obj.vertices.copy()
    v[:, 2] *= 1.3
    return obj, mesh_from_arrays(v, obj.faces)


def _parts_of(obj: Any, new: Any, positions: np.ndarray) -> list[str]:
    near = new.nearest_vertices(positions)  # same vertex order as obj (stretched copy)
    return [obj.part_names[obj.vertex_part[i]] for i in near]


def test_a_cap_grasp_stays_on_the_cap_of_a_stretched_bottle(bottles) -> None:
    obj, new = bottles
    cand = Candidate("b", obj.mesh(), families.demo_grasps(obj), vertex_parts=obj.vertex_part,
                     part_names=obj.part_names)
    # the default correspondence without the geodesic re-labelling (which a 1.3x stretch, not an
    # isometry, misleads: see the test below)
    params = AdaptParams(labels=("cap",), correspondence=CorrespondenceParams(
        relabel_iterations=0))
    res = adapt(new, [cand], params)
    assert res.success and res.grasp is not None
    assert res.grasp.regions == ("cap",) * 3 and all(res.grasp.in_region)
    assert _parts_of(obj, new, res.grasp.positions) == ["cap"] * 3
    thesis = adapt(new, [cand], replace(params, method="thesis"))
    assert thesis.grasp is not None
    assert _parts_of(obj, new, thesis.grasp.positions) == ["cap"] * 3


def test_the_default_pipeline_keeps_the_cap_of_a_stretched_bottle(bottles) -> None:
    obj, new = bottles
    cand = Candidate("b", obj.mesh(), families.demo_grasps(obj), vertex_parts=obj.vertex_part,
                     part_names=obj.part_names)
    # the re-labelling moves the cap's samples to the neck of a 1.3x stretched bottle; the part
    # check (graspcore.parts: the cap is narrower than the body, wider than the neck) moves the
    # contacts back onto the cap
    res = adapt(new, [cand], AdaptParams(labels=("cap",)))
    assert res.success and res.grasp is not None and all(res.grasp.in_region)
    assert _parts_of(obj, new, res.grasp.positions) == ["cap"] * 3
    # without the part check (and without the spectral refinement) the grasp leaves the cap ...
    off = adapt(new, [cand], AdaptParams(labels=("cap",), part_check=False))
    assert off.grasp is not None
    assert _parts_of(obj, new, off.grasp.positions) != ["cap"] * 3
    # ... and the spectral refinement alone (ZoomOut from the re-labelled map) brings it back
    spectral = adapt(new, [cand], AdaptParams(labels=("cap",), part_check=False,
                                              correspondence=CorrespondenceParams(spectral=True)))
    assert spectral.grasp is not None
    assert _parts_of(obj, new, spectral.grasp.positions) == ["cap"] * 3


def test_labels_are_validated() -> None:
    with pytest.raises(GraspSpecError, match="labels"):
        AdaptParams(labels=())
    with pytest.raises(GraspSpecError, match="method"):
        AdaptParams(method="kim2007")
    assert AdaptParams(label="rim").preference == ("rim",)
    assert AdaptParams(label="rim", labels=("a", "b")).preference == ("a", "b")
    assert Grasp  # imported for the type of demo grasps


def test_the_relabel_guard_keeps_the_cap_of_a_stretched_bottle(bottles) -> None:
    obj, new = bottles
    cand = Candidate("b", obj.mesh(), families.demo_grasps(obj), vertex_parts=obj.vertex_part,
                     part_names=obj.part_names)
    res = adapt(new, [cand], AdaptParams(labels=("cap",), correspondence=CorrespondenceParams(
        relabel_guard=True)))
    assert res.success and res.grasp is not None and all(res.grasp.in_region)
    assert _parts_of(obj, new, res.grasp.positions) == ["cap"] * 3


@pytest.mark.parametrize("scale", [1.05, 1.25])
def test_landmark_scale_keeps_the_cap_of_a_stretched_bottle(bottles, scale) -> None:
    obj, new = bottles
    cand = Candidate("b", obj.mesh(), families.demo_grasps(obj), vertex_parts=obj.vertex_part,
                     part_names=obj.part_names)
    res = adapt(new, [cand], AdaptParams(labels=("cap",), correspondence=CorrespondenceParams(
        landmark_scale=scale)))
    assert res.success and res.grasp is not None and all(res.grasp.in_region)
    assert _parts_of(obj, new, res.grasp.positions) == ["cap"] * 3


def test_mrf_log_score_prefers_the_true_assignment() -> None:
    from graspcore.correspondence import mrf_log_score
    from graspcore.features import compute_features

    m = cup()
    f = compute_features(m, 20, seed=0)
    same = np.arange(20)
    shuffled = np.random.default_rng(0).permutation(20)
    p = CorrespondenceParams()
    assert mrf_log_score(f, f, same, p) == pytest.approx(0.0, abs=1e-9)
    assert mrf_log_score(f, f, shuffled, p) < -1.0
    assert mrf_log_score(f, f, shuffled, replace(p, ordered_pairs=True)) < mrf_log_score(
        f, f, shuffled, p)


def test_the_spectral_refinement_runs_on_complete_targets_only(monkeypatch) -> None:
    demo, new = cup(), cup(r=0.045, h=0.095)
    cand = [Candidate("a", demo, [rim_grasp(demo)])]
    seen = _spy(monkeypatch)
    on = replace(FAST, correspondence=CorrespondenceParams(spectral=True))
    adapt(new, cand, on)
    # a point cloud's reconstruction (here: nothing unobserved, but still a partial-view input)
    seen_all = pipeline.Observed(np.zeros(new.n_vertices, bool), np.asarray(new.vertices),
                                 support=0.002, observed_share=1.0)
    adapt(new, cand, on, observed=seen_all)
    first, second = seen["correspond"]
    assert first["params"].spectral and first["demo_mesh"] is demo
    assert not second["params"].spectral  # functional maps assume complete surfaces


def test_the_pipeline_passes_the_search_to_the_climb(monkeypatch: pytest.MonkeyPatch) -> None:
    demo, new = cup(), cup(r=0.045, h=0.095)
    cand = [Candidate("a", demo, [rim_grasp(demo)])]
    seen = _spy(monkeypatch)
    adapt(new, cand, replace(FAST, search="best_first", expansions=7, epsilon=0.5))
    (_, kw1), (_, kw2) = seen["adapt_grasp"]  # the greedy pass failed: searched
    assert kw1["search"] == "greedy" and (kw2["search"], kw2["expansions"]) == ("best_first", 7)


def test_best_first_runs_only_when_no_candidate_passes_greedily(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # every candidate is first tried with the greedy climb; the best-first search runs, in the
    # candidates' order and on their correspondences, only when none was accepted
    demo, new = cup(), cup(r=0.045, h=0.095)
    cands = [Candidate("a", demo, [rim_grasp(demo)]), Candidate("b", demo, [rim_grasp(demo)])]
    seen = _spy(monkeypatch)
    res = adapt(new, cands, replace(FAST, search="best_first", expansions=3, epsilon=0.9))
    assert [kw["search"] for _, kw in seen["adapt_grasp"]] == ["greedy", "greedy",
                                                              "best_first", "best_first"]
    assert len(seen["correspond"]) == 2  # the second pass reuses the correspondences
    assert [a.demo_id for a in res.attempts] == ["a", "b", "a", "b"] and not res.success
    seen["adapt_grasp"].clear()
    ok = adapt(new, cands, replace(FAST, search="best_first", epsilon=0.001))
    assert ok.success and [kw["search"] for _, kw in seen["adapt_grasp"]] == ["greedy"]
