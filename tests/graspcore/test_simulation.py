"""graspcore.simulation: object models, decomposition cache, the MuJoCo trial, robustness.

MuJoCo and CoACD are optional (``graspdb[sim]``); these tests skip without them, except in strict
mode (``CI=true`` or ``GRASPDB_STRICT_SIM=1``), where a missing package is a failure. Trial counts
and meshes are small; no test asserts a wall-clock time.
"""

from __future__ import annotations

import importlib
import os
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import trimesh

from graspcore.errors import GraspError
from graspcore.mesh_io import mesh_from_arrays
from graspcore.simulation import (
    DecompositionCache,
    DecompositionParams,
    JawSpec,
    Perturbation,
    decompose_cached,
    draw_perturbations,
    mass_properties,
    object_model,
    simulate_robust,
    wilson_interval,
)
from graspcore.simulation.render import png_bytes

STRICT = os.environ.get("CI") == "true" or os.environ.get("GRASPDB_STRICT_SIM") == "1"


def _require(name: str):
    if STRICT:
        return importlib.import_module(name)
    return pytest.importorskip(name)


R, H = 0.03, 0.10


@pytest.fixture(scope="module")
def cylinder():
    tm = trimesh.creation.cylinder(radius=R, height=H, sections=48)
    return mesh_from_arrays(tm.vertices, tm.faces)


def side_grasp(offset_x: float = 0.0) -> np.ndarray:
    """A horizontal antipodal grasp through the cylinder's axis: closing along world y,
    approaching along world +x; ``offset_x`` moves it along its closing axis."""
    pose = np.eye(4)
    x, z = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    pose[:3, 0], pose[:3, 2] = x, z
    pose[:3, 1] = np.cross(z, x)
    pose[:3, 3] = offset_x * x
    return pose


# -- no MuJoCo needed --------------------------------------------------------------------------
def test_wilson_interval_reference_values():
    lo, hi = wilson_interval(16, 16)
    assert hi == 1.0 and lo == pytest.approx(16 / (16 + 1.959963984540054**2), rel=1e-12)
    lo0, hi0 = wilson_interval(0, 16)
    assert lo0 == 0.0 and hi0 == pytest.approx(1 - lo, rel=1e-12)  # symmetric in k <-> n - k
    lo8, hi8 = wilson_interval(8, 16)
    assert lo8 + hi8 == pytest.approx(1.0) and lo8 == pytest.approx(0.27999564, abs=1e-8)
    # the interval holds the rate itself, also where rounding would leave it out (0 of 3
    # gave a lower bound of 5.6e-17 before)
    for n in range(1, 65):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)


def test_mass_properties_of_a_cylinder(cylinder):
    m = mass_properties(cylinder, density=1000.0)
    exact = 1000.0 * np.pi * R**2 * H
    assert m.source == "mesh"
    assert m.mass == pytest.approx(exact, rel=0.005)  # 48-gon vs circle
    assert m.inertia[2, 2] == pytest.approx(0.5 * m.mass * R**2, rel=0.01)
    assert m.inertia[0, 0] == pytest.approx(m.mass * (3 * R**2 + H**2) / 12, rel=0.01)
    np.testing.assert_allclose(m.center_of_mass, 0.0, atol=1e-9)


def test_open_mesh_takes_its_hull_and_says_so(cylinder):
    tm = cylinder.trimesh
    tm.update_faces(np.arange(len(tm.faces)) != 0)  # punch a hole
    mesh = mesh_from_arrays(tm.vertices, tm.faces)
    obj = object_model(mesh, method="convex_hull")
    assert obj.mass.source == "convex_hull"
    assert any("convex hull" in n and "watertight" in n for n in obj.notes)
    assert obj.decomposition.single_hull
    with pytest.raises(GraspError):
        mass_properties(mesh, density=-1.0)


def test_perturbation_draws_are_seeded_and_in_range():
    a, b = draw_perturbations(32, 7), draw_perturbations(32, 7)
    np.testing.assert_array_equal(a.offsets, b.offsets)
    assert not np.array_equal(a.friction, draw_perturbations(32, 8).friction)
    assert np.abs(a.offsets[:, :3, 3]).max() <= 0.005
    angle = np.arccos(np.clip((np.trace(a.offsets[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.rad2deg(angle).max() <= 5.0 + 1e-9
    assert a.friction.min() >= 0.5 and a.friction.max() <= 1.0
    assert a.mass_scale.min() >= 0.7 and a.mass_scale.max() <= 1.3


def test_png_encoder_round_trip():
    img = (np.arange(4 * 5 * 3) % 251).astype(np.uint8).reshape(4, 5, 3)
    data = png_bytes(img)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    assert (w, h) == (5, 4)
    idat = data[data.index(b"IDAT") + 4 : data.index(b"IEND") - 8]
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(4, 1 + 15)
    np.testing.assert_array_equal(rows[:, 1:].reshape(4, 5, 3), img)


def test_package_imports_without_mujoco_and_coacd(cylinder):
    code = (
        "import sys; sys.modules['mujoco'] = None; sys.modules['coacd'] = None\n"
        "import numpy as np, trimesh\n"
        "from graspcore.mesh_io import mesh_from_arrays\n"
        "from graspcore.errors import GraspError\n"
        "import graspcore.simulation as s\n"
        "tm = trimesh.creation.box((0.05, 0.05, 0.05))\n"
        "obj = s.object_model(mesh_from_arrays(tm.vertices, tm.faces))\n"
        "assert obj.decomposition.reason == 'coacd_unavailable', obj.decomposition\n"
        "try:\n"
        "    s.run_trial(obj, s.JawSpec(), np.eye(4), 0.05)\n"
        "except GraspError as e:\n"
        "    assert e.reason == 'simulation_unavailable'; print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# -- decomposition (CoACD) ---------------------------------------------------------------------
FAST = DecompositionParams(resolution=1000, mcts_iterations=40, mcts_nodes=10, max_parts=8)


def test_decomposition_cache_hit_returns_the_same_parts(tmp_path):
    _require("coacd")
    tm = trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.04, sections=24)
    mesh = mesh_from_arrays(tm.vertices, tm.faces)
    cache = DecompositionCache(tmp_path / "decomp")
    first = decompose_cached(mesh, FAST, cache=cache)
    assert first.method == "coacd" and first.reason == "ok" and not first.from_cache
    assert first.n_parts > 1  # a ring is not convex: its hull would fill the hole
    assert first.hull_volume < 1.25 * mesh.volume < 0.75 * trimesh.convex.convex_hull(tm).volume
    second = decompose_cached(mesh, FAST, cache=cache)
    assert second.from_cache and cache.hits == 1
    assert second.n_parts == first.n_parts
    for a, b in zip(first.parts, second.parts, strict=True):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)
    other = DecompositionParams(resolution=1000, mcts_iterations=40, mcts_nodes=10, max_parts=4)
    assert other.key() != FAST.key()
    assert cache.get(mesh.content_hash, other.key()) is None  # other parameters, other entry


def test_decomposition_time_limit_falls_back_to_the_hull():
    _require("coacd")
    tm = trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.04, sections=24)
    mesh = mesh_from_arrays(tm.vertices, tm.faces)
    d = decompose_cached(mesh, DecompositionParams(time_limit=0.01))
    assert d.method == "convex_hull" and d.single_hull and d.reason == "timeout"
    obj = object_model(mesh, decomposition=d)
    assert any("time limit" in n for n in obj.notes)


# -- trials (MuJoCo) ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def light(cylinder):
    return object_model(cylinder, method="convex_hull")  # a cylinder is convex: exact


def test_stable_antipodal_grasp_on_a_cylinder_holds(cylinder, light):
    _require("mujoco")
    r = simulate_robust(light, JawSpec(), side_grasp(), 2 * R, mesh=cylinder, trials=16, seed=0)
    assert r.successes >= 15, r.summary()
    assert r.interval[0] > 0.75 and r.sim_version == "sim-1"
    assert r.quality is not None and r.quality.p_force_closure >= 0.9
    held = [t for t in r.trials if t.success]
    assert all(t.height >= 0.07 and t.displacement < 0.02 for t in held)


def test_both_pads_on_one_side_fails(cylinder, light):
    _require("mujoco")
    pose = side_grasp(offset_x=R + R + 0.01)  # the whole gripper beside the object
    r = simulate_robust(light, JawSpec(), pose, 2 * R, mesh=cylinder, trials=16, seed=0)
    assert r.n_trials - r.successes >= 15, r.summary()
    assert r.quality is not None and r.quality.p_force_closure == 0.0


def test_low_friction_on_a_heavy_object_fails(cylinder):
    _require("mujoco")
    heavy = object_model(cylinder, method="convex_hull", density=8000.0)  # 2.3 kg
    r = simulate_robust(heavy, JawSpec(max_force=70.0), side_grasp(), 2 * R, trials=16, seed=0,
                        perturbation=Perturbation(friction=(0.1, 0.1)))
    assert r.n_trials - r.successes >= 15, r.summary()
    assert {t.failure for t in r.trials} <= {"no_contact", "dropped", "slipped"}


def test_same_seed_same_rates_and_trials(light):
    _require("mujoco")
    pose = side_grasp(offset_x=0.025)  # marginal: some trials fail, so rates can differ
    runs = [simulate_robust(light, JawSpec(), pose, 2 * R, trials=4, seed=s) for s in (3, 3)]
    assert runs[0].rate == runs[1].rate
    assert [t.success for t in runs[0].trials] == [t.success for t in runs[1].trials]
    np.testing.assert_array_equal([t.displacement for t in runs[0].trials],
                                  [t.displacement for t in runs[1].trials])
    pooled = simulate_robust(light, JawSpec(), pose, 2 * R, trials=4, seed=3, workers=2)
    assert [t.displacement for t in pooled.trials] == [t.displacement for t in runs[0].trials]


def test_filmstrip_or_a_clear_note(light):
    _require("mujoco")
    r = simulate_robust(light, JawSpec(), side_grasp(), 2 * R, trials=1, seed=0,
                        filmstrip_png=True)
    if r.filmstrip_png is None:
        assert any(n.startswith("rendering unavailable") for n in r.notes)
    else:
        assert r.filmstrip_png[:8] == b"\x89PNG\r\n\x1a\n"
        w, h = struct.unpack(">II", r.filmstrip_png[16:24])
        assert h == 240 and w > 5 * 320


def test_bad_inputs_are_grasp_errors(light):
    _require("mujoco")
    with pytest.raises(GraspError) as e:
        simulate_robust(light, JawSpec(), side_grasp(), 0.2, trials=1)
    assert e.value.reason == "width_beyond_stroke"
    bad = side_grasp()
    bad[:3, :3] *= 2
    with pytest.raises(GraspError) as e:
        simulate_robust(light, JawSpec(), bad, 0.05, trials=1)
    assert e.value.reason == "invalid_pose"
    with pytest.raises(GraspError):
        simulate_robust(light, JawSpec(), side_grasp(), 0.05, trials=0)


def test_gripper_grasp_of_a_preset_runs_and_a_hand_is_refused(cylinder, light):
    _require("mujoco")
    from graspcore.grippers import FRANKA_HAND, GripperGrasp, get_gripper
    from graspcore.grippers.frames import frame_from_axes, translate_along_approach
    from graspcore.simulation import jaw_spec, simulate_grasp

    spec = jaw_spec(FRANKA_HAND)
    assert spec.stroke == FRANKA_HAND.stroke_max and spec.max_force == FRANKA_HAND.max_force
    pose = frame_from_axes([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(pose, side_grasp())
    grasp = GripperGrasp(
        model="franka_hand", kind="parallel_jaw", pose=pose, width=2 * R, joints=None,
        pre_grasp=translate_along_approach(pose, -0.06), pre_grasp_width=0.075,
        approach=pose[:3, 2], contacts=np.array([[0, -R, 0], [0, R, 0]], float),
        normals=np.array([[0, -1, 0], [0, 1, 0]], float), epsilon=0.1, contact_model="soft",
        failure=None,
    )
    r = simulate_grasp(light, grasp, mesh=cylinder, trials=2, seed=0)
    assert r.successes == 2, r.summary()
    assert r.quality is not None and r.quality.p_force_closure == 1.0
    with pytest.raises(GraspError) as e:
        jaw_spec(get_gripper("three_finger"))
    assert e.value.reason == "unsupported_gripper"


def test_rendering_unavailable_leaves_the_rest_working(light, monkeypatch):
    _require("mujoco")
    import graspcore.simulation.robust as robust

    monkeypatch.setattr(robust, "renderer", lambda *a: (None, "rendering unavailable (no GL)"))
    r = simulate_robust(light, JawSpec(), side_grasp(), 2 * R, trials=1, seed=0,
                        filmstrip_png=True)
    assert r.filmstrip_png is None and r.successes == 1
    assert "rendering unavailable (no GL)" in r.notes


def test_progress_reports_each_trial_and_changes_nothing(light):
    _require("mujoco")
    seen: list[tuple[int, int]] = []
    r = simulate_robust(light, JawSpec(), side_grasp(), 2 * R, trials=3, seed=5,
                        progress=lambda done, n: seen.append((done, n)))
    assert seen == [(1, 3), (2, 3), (3, 3)]
    plain = simulate_robust(light, JawSpec(), side_grasp(), 2 * R, trials=3, seed=5)
    assert [t.displacement for t in r.trials] == [t.displacement for t in plain.trials]
    pooled: list[tuple[int, int]] = []
    simulate_robust(light, JawSpec(), side_grasp(), 2 * R, trials=3, seed=5, workers=2,
                    progress=lambda done, n: pooled.append((done, n)))
    assert pooled[-1] == (3, 3) and len(pooled) == 2
