"""The pipeline's gripper judge step (issue #15 phase 2): AdaptParams.gripper."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from graspcore.errors import GraspSpecError
from graspcore.grippers import FAILURE_REASONS, GENERIC_PARALLEL_JAW, GRIPPERS
from graspcore.mesh import Mesh
from graspcore.pipeline import AdaptParams, Candidate, adapt

from .test_pipeline import FAST, cup, rim_grasp


@pytest.fixture(scope="module")
def demo() -> Mesh:
    return cup()


@pytest.fixture(scope="module")
def new() -> Mesh:
    return cup(r=0.045)


def check_frame(pose: np.ndarray) -> None:
    """A rigid pose: orthonormal right-handed rotation, y = z x x, last row 0 0 0 1."""
    rot = pose[:3, :3]
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(np.cross(rot[:, 2], rot[:, 0]), rot[:, 1], atol=1e-9)
    np.testing.assert_allclose(pose[3], [0, 0, 0, 1])


def test_without_a_gripper_nothing_changes(demo: Mesh, new: Mesh) -> None:
    res = adapt(new, [Candidate("a", demo, [rim_grasp(demo)])], FAST)
    assert res.gripper is None and res.gripper_in_upload() is None
    out = res.to_json()
    assert out["gripper"] is None
    assert all("gripper_failure" not in a and "gripper" not in a["seconds"]
               for a in out["attempts"])


@pytest.mark.parametrize("name", ["parallel_jaw", "three_finger"])
def test_a_gripper_grasp_is_solved_for_the_accepted_grasp(demo: Mesh, new: Mesh,
                                                          name: str) -> None:
    res = adapt(new, [Candidate("a", demo, [rim_grasp(demo)])], replace(FAST, gripper=name))
    assert res.success and res.attempts[0].reason == "ok"
    g = res.gripper
    assert g is not None and g.valid and g.model == name
    check_frame(g.pose)
    check_frame(g.pre_grasp)
    np.testing.assert_allclose(g.approach, g.pose[:3, 2], atol=1e-12)
    # the pre-grasp is the pose backed off along -z
    back = np.linalg.solve(g.pose, g.pre_grasp)
    np.testing.assert_allclose(back[:3, :3], np.eye(3), atol=1e-9)
    assert back[0, 3] == pytest.approx(0) and back[1, 3] == pytest.approx(0)
    assert back[2, 3] < 0
    assert (g.width is None) == (name == "three_finger")
    assert (g.joints is None) == (name == "parallel_jaw")
    assert g.contact_model == "soft" and g.epsilon > 0
    assert (new.closest_points(g.contacts).distance < 2e-3).all()
    assert "gripper" in res.seconds and res.attempts[0].seconds["gripper"] > 0
    out = json.loads(json.dumps(res.to_json()))  # plain JSON types only
    assert out["gripper"]["frame"] == "object" and out["gripper"]["valid"]
    np.testing.assert_allclose(out["gripper"]["pose"], g.pose)
    np.testing.assert_allclose(out["gripper"]["upload"]["pose"], g.pose)  # as_is: one frame


def test_the_demo_approach_is_preferred(demo: Mesh, new: Mesh) -> None:
    side = np.array([1.0, 0.0, 0.0])
    found = {}
    for hint in (None, side):
        g = replace(rim_grasp(demo), approach=hint)
        res = adapt(new, [Candidate("a", demo, [g])], replace(FAST, gripper="parallel_jaw"))
        assert res.gripper is not None and res.gripper.valid
        found[hint is None] = res.gripper.approach
    # without a hint the rim is taken from above; the demo's side approach stays horizontal
    assert found[True][2] < -0.9
    assert abs(found[False][2]) < 0.5


def test_an_impossible_gripper_fails_with_its_reason_and_falls_back(
        demo: Mesh, new: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    tiny = replace(GENERIC_PARALLEL_JAW, name="tiny", stroke_max=0.002)
    monkeypatch.setitem(GRIPPERS, "tiny", tiny)
    cands = [Candidate("a", demo, [rim_grasp(demo)]), Candidate("b", demo, [rim_grasp(demo)])]
    res = adapt(new, cands, replace(FAST, gripper="tiny"))
    assert not res.success and len(res.attempts) == 2  # fell back to b, which failed too
    for a in res.attempts:
        assert a.final_epsilon > 0.01  # the contacts passed; the gripper did not
        assert a.reason in FAILURE_REASONS and a.gripper is not None
        assert a.to_json()["gripper_failure"] == a.reason
    assert res.gripper is not None and not res.gripper.valid
    assert res.to_json()["gripper"]["valid"] is False


def test_the_upload_frame_is_the_inverse_of_the_upright_transform(demo: Mesh) -> None:
    rot = np.eye(4)
    rot[:3, :3] = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    rot[:3, 3] = [0.3, -0.2, 0.1]
    lying = cup(r=0.045).transformed(rot)
    res = adapt(lying, [Candidate("a", demo, [rim_grasp(demo)])],
                replace(FAST, upright="pca", gripper="parallel_jaw"))
    g, up = res.gripper, res.gripper_in_upload()
    assert g is not None and up is not None and g.valid
    np.testing.assert_allclose(res.upright_transform @ up.pose, g.pose, atol=1e-9)
    check_frame(up.pose)
    # the gripper's contacts, mapped back, lie on the mesh as uploaded
    assert (lying.closest_points(up.contacts).distance < 2e-3).all()
    np.testing.assert_allclose(res.to_json()["gripper"]["upload"]["pose"], up.pose)
    # the approach is still from above the cup: against its axis as uploaded (rot's z column)
    assert up.approach @ rot[:3, 2] < -0.9


def test_an_unknown_gripper_is_refused() -> None:
    with pytest.raises(GraspSpecError, match="gripper"):
        AdaptParams(gripper="vacuum")


def test_views_draw_the_gripper_closed_and_ghosted_at_pre_grasp(demo: Mesh, new: Mesh) -> None:
    from graspcore import viz
    from graspcore.grippers import get_gripper

    res = adapt(new, [Candidate("a", demo, [rim_grasp(demo)])],
                replace(FAST, gripper="parallel_jaw")).to_json()
    scene = viz.result_scene(demo, new, res)
    closed, pre = (next(m for m in scene.meshes if m.name == n)
                   for n in ("gripper (closed)", "gripper pre-grasp"))
    assert pre.opacity < closed.opacity
    g, shift = res["gripper"], viz._offset(demo, new)
    boxes = get_gripper("parallel_jaw").boxes(g["width"], np.array(g["upload"]["pose"]))
    np.testing.assert_allclose(closed.vertices, np.concatenate([b.corners() for b in boxes])
                               + shift)
    assert closed.faces.shape == (12 * len(boxes), 3) and closed.faces.max() == 8 * len(boxes) - 1
    # the pre-grasp boxes are the closed ones backed off along -approach (and opened wider)
    assert (pre.vertices @ g["approach"]).mean() < (closed.vertices @ g["approach"]).mean()
    assert "parallel_jaw width" in scene.title
    assert viz.to_png(scene).startswith(b"\x89PNG")
    assert "gripper pre-grasp" in viz.to_html(scene, plotlyjs="/static/plotly.min.js")
    # nothing is drawn for a missing or invalid configuration
    assert viz.gripper_layers(None) == [] and viz.gripper_layers({**g, "valid": False}) == []


def test_the_readme_camera_frame_example_runs_as_written() -> None:
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    start = text.index("**Worked example: from a mesh in a camera frame")
    code = text[text.index("```python\n", start) + 10:]
    code = code[:code.index("```")]
    env: dict = {}
    exec(compile(code, "README.md", "exec"), env)  # noqa: S102  (the project's own README)
    g, cam_t_obj = env["g"], env["cam_T_obj"]
    assert env["result"].success and g.valid and g.width == pytest.approx(0.05, abs=1e-3)
    assert g.approach @ cam_t_obj[:3, 2] < -0.99  # down the object's axis, in the camera frame
    # the camera-frame pose is the object-frame one carried back through the upright transform
    np.testing.assert_allclose(env["result"].upright_transform @ g.pose,
                               env["result"].gripper.pose, atol=1e-9)


def test_without_a_stored_approach_the_demo_configuration_is_the_hint(
        demo: Mesh, new: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    import graspcore.pipeline as pipeline

    hints = []
    real = pipeline.solve_gripper

    def spy(gripper, mesh, grasp, hint, params):
        hints.append((mesh is demo, None if hint is None else np.array(hint), params.select))
        return real(gripper, mesh, grasp, hint, params)

    monkeypatch.setattr(pipeline, "solve_gripper", spy)
    pipeline.clear_demo_configurations()  # the demo-side solve is cached per process
    g = replace(rim_grasp(demo), approach=None)
    res = adapt(new, [Candidate("a", demo, [g])], replace(FAST, gripper="parallel_jaw"))
    assert res.gripper is not None and res.gripper.valid
    on_demo = real(pipeline.get_gripper("parallel_jaw"), demo, g.with_mesh_normals(demo), None,
                   replace(pipeline.GRIPPER_SOLVE, select="first"))
    assert hints[0][0] and hints[0][1] is None and hints[0][2] == "first"  # the demo's own
    assert not hints[1][0] and hints[1][2] == "robust"
    np.testing.assert_allclose(hints[1][1], on_demo.approach)
    hints.clear()
    adapt(new, [Candidate("a", demo, [g])],
          replace(FAST, gripper="parallel_jaw", gripper_demo_hint=False))
    assert [h[0] for h in hints] == [False] and hints[0][1] is None


def test_the_transferred_contacts_are_solved_when_the_climbed_have_no_configuration(
        new: Mesh) -> None:
    from graspcore.adaptation import AdaptedGrasp
    from graspcore.pipeline import GRIPPER_SOLVE, judge_gripper

    start = new.nearest_vertices(rim_grasp(new).positions)  # three rim contacts: a jaw fits
    # climbed onto three neighbouring contacts on one side: nothing opposes them
    side = new.nearest_vertices(new.vertices[start[0]] + np.array([[0, 0, 0], [0, 0, -0.005],
                                                                   [0, 0, -0.01]]))
    climbed = AdaptedGrasp(vertices=side, positions=new.vertices[side],
                           normals=new.vertex_normals[side], initial_epsilon=0.05,
                           final_epsilon=0.06, rounds=3, evaluations=10,
                           stop_reason="local_maximum", label="rim", initial_vertices=start)
    params = replace(FAST, gripper="parallel_jaw")
    got = judge_gripper(new, climbed, None, params)
    assert got.valid and got.diagnostics["contacts_from"] == "transferred"
    # with the solver's first configuration nothing else is tried
    first = judge_gripper(new, climbed, None,
                          replace(params, gripper_solve=replace(GRIPPER_SOLVE, select="first")))
    assert not first.valid and first.failure == "no_opposing_contacts"
    # climbed contacts with a robust configuration keep it
    kept = judge_gripper(new, replace(climbed, vertices=start, positions=new.vertices[start],
                                      normals=new.vertex_normals[start],
                                      initial_vertices=side), None, params)
    assert kept.valid and "contacts_from" not in kept.diagnostics


def test_the_demo_configuration_is_cached_by_content(demo: Mesh,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import graspcore.pipeline as pipeline

    calls = []
    real = pipeline.solve_gripper

    def spy(gripper, mesh, grasp, hint, params):
        calls.append(mesh)
        return real(gripper, mesh, grasp, hint, params)

    monkeypatch.setattr(pipeline, "solve_gripper", spy)
    pipeline.clear_demo_configurations()
    jaw = pipeline.get_gripper("parallel_jaw")
    g = replace(rim_grasp(demo), approach=None).with_mesh_normals(demo)
    first = replace(pipeline.GRIPPER_SOLVE, select="first")
    direct = real(jaw, demo, g, None, first)
    a = pipeline.demo_configuration(jaw, demo, g, first)
    assert len(calls) == 1 and a.valid
    np.testing.assert_array_equal(a.pose, direct.pose)  # the solve it stands for
    assert a.width == direct.width and a.pre_grasp_width == direct.pre_grasp_width
    # the same content in another Mesh object and another Grasp object: no new solve
    twin = Mesh(trimesh.Trimesh(np.array(demo.vertices), np.array(demo.faces), process=False))
    b = pipeline.demo_configuration(jaw, twin, replace(g, label="other"), first)
    assert len(calls) == 1 and b is a
    # other content or other parameters: solved anew
    moved = np.array(demo.vertices)
    moved[0] += 1e-9
    pipeline.demo_configuration(
        jaw, Mesh(trimesh.Trimesh(moved, np.array(demo.faces), process=False)), g, first)
    assert len(calls) == 2
    pipeline.demo_configuration(jaw, demo, g, replace(first, approach_steps=12))
    assert len(calls) == 3
    pipeline.demo_configuration(pipeline.get_gripper("robotiq_2f85"), demo, g, first)
    assert len(calls) == 4
    shifted = replace(g, positions=np.asarray(g.positions) + [0.0, 0.0, 1e-6])
    pipeline.demo_configuration(jaw, demo, shifted, first)
    assert len(calls) == 5
    # bounded: the least recently used entry goes first
    monkeypatch.setattr(pipeline, "DEMO_SOLVE_CACHE", 2)
    pipeline.demo_configuration(jaw, demo, g, first)  # a hit: now the most recent
    pipeline.demo_configuration(jaw, demo, g, replace(first, approach_steps=6))
    assert len(calls) == 6 and len(pipeline._demo_solves) == 2
    pipeline.demo_configuration(jaw, demo, g, first)
    assert len(calls) == 6
    pipeline.clear_demo_configurations()


def _weak_gripper_for(monkeypatch: pytest.MonkeyPatch, weak: set[int]) -> None:
    """The real gripper judge, but configurations for demo meshes in ``weak`` (ids) score 0.3:
    valid, not firm (as a grasp near the stroke limit is)."""
    import graspcore.pipeline as pipeline

    real = pipeline.judge_gripper

    def judged(mesh, adapted, hint, params, *, demo=None, allowed=None):
        g = real(mesh, adapted, hint, params, demo=demo, allowed=allowed)
        if g.valid and demo is not None and id(demo[0]) in weak:
            g.diagnostics["score"] = 0.3
        return g

    monkeypatch.setattr(pipeline, "judge_gripper", judged)


def test_a_grasp_without_a_firm_configuration_falls_back_to_one_with(
        new: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = cup(), cup(r=0.042)
    cands = [Candidate("a", a, [rim_grasp(a)]), Candidate("b", b, [rim_grasp(b)])]
    params = replace(FAST, gripper="parallel_jaw", k=2)
    plain = adapt(new, cands, params)
    assert plain.success and plain.demo_id == "a" and len(plain.attempts) == 1
    _weak_gripper_for(monkeypatch, {id(a)})
    res = adapt(new, cands, params)
    assert res.success and res.demo_id == "b"  # the next candidate's firm configuration
    assert [x.demo_id for x in res.attempts] == ["a", "b"]
    assert all(x.reason == "ok" for x in res.attempts)  # a's grasp was accepted, not firm
    assert not any("robust_enough" in w for w in res.warnings)
    # without fallback the accepted grasp is still the result, with a warning
    only = adapt(new, cands, replace(params, fallback=False))
    assert only.success and only.demo_id == "a"
    assert any("below robust_enough" in w for w in only.warnings)


def test_when_no_configuration_is_firm_the_first_accepted_grasp_is_reported(
        new: Mesh, monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = cup(), cup(r=0.042)
    cands = [Candidate("a", a, [rim_grasp(a)]), Candidate("b", b, [rim_grasp(b)])]
    _weak_gripper_for(monkeypatch, {id(a), id(b)})
    res = adapt(new, cands, replace(FAST, gripper="parallel_jaw", k=2))
    assert res.success and res.demo_id == "a" and len(res.attempts) == 2
    assert any("below robust_enough" in w for w in res.warnings)


def _rim_region(m: Mesh, grasp, lo: float = 0.7) -> np.ndarray:
    """(c, n) every contact's region: the vertices above ``lo`` of the height (a rim band)."""
    zlo, zhi = m.bounds[:, 2]
    band = m.vertices[:, 2] >= zlo + lo * (zhi - zlo)
    return np.tile(band, (len(grasp.positions), 1))


def test_region_pairs_are_antipodal_inside_the_region_and_leave_the_margin() -> None:
    from graspcore.pipeline import GRIPPER_SOLVE, REGION_PAIRS, region_pairs

    m = cup(r=0.049)  # 98 mm across: only a wall pinch leaves a pre-grasp margin
    g = rim_grasp(m)
    allowed = _rim_region(m, g)
    jaw = GRIPPERS["parallel_jaw"]
    pairs = region_pairs(m, allowed, g.positions, jaw, 0.8, GRIPPER_SOLVE)
    assert 0 < len(pairs) <= REGION_PAIRS
    cos_cone = np.cos(np.arctan(0.8))
    region = m.vertices[allowed.any(axis=0)]
    for pq, nn in pairs:
        w = np.linalg.norm(pq[1] - pq[0])
        assert jaw.stroke_min <= w <= jaw.stroke_max - 2 * GRIPPER_SOLVE.robust_translation
        u = (pq[1] - pq[0]) / w
        assert -nn[0] @ u >= cos_cone and nn[1] @ u >= cos_cone
        assert np.linalg.norm(region - pq[0], axis=1).min() < 1e-12  # cast from the region
        assert w < 0.01  # across the 4 mm wall, not across the cup
    again = region_pairs(m, allowed, g.positions, jaw, 0.8, GRIPPER_SOLVE)
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
               for a, b in zip(pairs, again, strict=True))  # deterministic
    assert region_pairs(m, np.zeros_like(allowed), g.positions, jaw, 0.8, GRIPPER_SOLVE) == []


def test_a_grasp_near_the_stroke_limit_takes_a_firm_region_pair() -> None:
    from graspcore.adaptation import AdaptedGrasp
    from graspcore.pipeline import GRIPPER_SOLVE, _robust_enough, judge_gripper

    m = cup(r=0.0485)  # 97 mm: the enclosing configuration has under 5 mm of margin
    g = rim_grasp(m)
    v = m.nearest_vertices(g.positions)
    climbed = AdaptedGrasp(vertices=v, positions=m.vertices[v], normals=m.vertex_normals[v],
                           initial_epsilon=0.05, final_epsilon=0.05, rounds=0, evaluations=1,
                           stop_reason="epsilon_reached", label="rim", initial_vertices=v)
    params = replace(FAST, gripper="parallel_jaw")
    plain = judge_gripper(m, climbed, None, params)
    assert plain.valid and not _robust_enough(plain, GRIPPER_SOLVE)
    got = judge_gripper(m, climbed, None, params, allowed=_rim_region(m, g))
    assert got.valid and _robust_enough(got, GRIPPER_SOLVE)
    assert got.diagnostics["contacts_from"] == "region_pair" and got.width < 0.01
    # outside its region nothing is taken: an empty region leaves the configuration as it was
    none = judge_gripper(m, climbed, None, params,
                         allowed=np.zeros((3, m.n_vertices), dtype=bool))
    assert none.width == plain.width and "contacts_from" not in none.diagnostics
