"""Ferrari-Canny quality: DESIGN section 3 reference values and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from graspcore.quality import friction_cones, grasp_quality, primitive_wrenches

TET = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(3)
EQUATOR = np.array([[np.cos(a), np.sin(a), 0.0] for a in 2 * np.pi * np.arange(3) / 3])
ANTIPODAL = np.array([[1.0, 0, 0], [-1.0, 0, 0]])


@pytest.mark.parametrize(
    ("points", "l1", "linf"),
    [(TET, 0.4295, 1.3871), (EQUATOR, 0.3401, 0.8381), (ANTIPODAL, 0.0, 0.0)],
    ids=["tetrahedron", "equator", "antipodal"],
)
def test_reference_table(points, l1, linf) -> None:
    q = grasp_quality(points, points, np.zeros(3), 1.0)
    assert q.epsilon_l1 == pytest.approx(l1, abs=1e-4)
    assert q.epsilon_linf == pytest.approx(linf, abs=1e-4)
    assert q.force_closure == (l1 > 0)


def test_two_contacts_are_rank_deficient_not_an_error() -> None:
    q = grasp_quality(ANTIPODAL, ANTIPODAL, np.zeros(3), 1.0)
    assert q.epsilon_l1 == 0 and not q.force_closure and q.reason == "rank_deficient"


def test_one_side_grasp_has_no_force_closure() -> None:
    p = np.array([[0, 0, 1.0], [0.1, 0, 0.995], [0, 0.1, 0.995], [-0.1, -0.1, 0.99]])
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    q = grasp_quality(p, p, np.zeros(3), 1.0, linf=False)
    assert q.epsilon_l1 == 0 and q.reason in {"origin_outside", "rank_deficient"}


def test_cone_generators_are_unit_and_at_friction_angle() -> None:
    n = np.array([[0, 0, 1.0], [0.6, 0.8, 0.0]])
    f = friction_cones(n, 0.8, 8)
    assert f.shape == (2, 8, 3)
    assert np.allclose(np.linalg.norm(f, axis=2), 1)
    cos = -np.einsum("ckd,cd->ck", f, n)
    assert np.allclose(cos, 1 / np.sqrt(1 + 0.8**2))


def test_wrench_layout() -> None:
    w = primitive_wrenches(TET, TET, np.zeros(3), 2.0, 0.5, 6)
    f = friction_cones(TET, 0.5, 6)
    assert w.shape == (24, 6)
    assert np.allclose(w[6:12, :3], f[1])
    assert np.allclose(w[6:12, 3:], 2.0 * np.cross(TET[1], f[1]))


def _sphere_grasp(seed: int, c: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(c, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5))
def test_invariant_to_contact_order(seed: int, c: int) -> None:
    p = _sphere_grasp(seed, c)
    perm = np.random.default_rng(seed + 1).permutation(c)
    a = grasp_quality(p, p, np.zeros(3), 1.0, linf=False).epsilon_l1
    b = grasp_quality(p[perm], p[perm], np.zeros(3), 1.0, linf=False).epsilon_l1
    assert a == pytest.approx(b, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5),
       shift=st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_invariant_to_translation_exactly(seed, c, shift) -> None:
    p = _sphere_grasp(seed, c)
    a = grasp_quality(p, p, np.zeros(3), 1.0, linf=False).epsilon_l1
    b = grasp_quality(p + shift, p, np.asarray(shift), 1.0, linf=False).epsilon_l1
    assert b == pytest.approx(a, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5), yaw=st.floats(-np.pi, np.pi),
       shift=st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_invariant_to_yaw_and_translation_exactly(seed, c, yaw, shift) -> None:
    p = _sphere_grasp(seed, c)
    rz = Rotation.from_rotvec([0, 0, yaw]).as_matrix()
    a = grasp_quality(p, p, np.zeros(3), 1.0, linf=False).epsilon_l1
    b = grasp_quality(p @ rz.T + shift, p @ rz.T, np.asarray(shift), 1.0, linf=False).epsilon_l1
    assert b == pytest.approx(a, abs=1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5))
def test_general_rotation_changes_epsilon_only_by_cone_discretisation(seed, c) -> None:
    # A tilt turns each k-gon pyramid about its normal relative to the contact geometry, so
    # epsilon moves by the pyramid's approximation error, small once k is large.
    p = _sphere_grasp(seed, c)
    rot = Rotation.random(random_state=seed).as_matrix()
    a = grasp_quality(p, p, np.zeros(3), 1.0, cone_edges=48, linf=False).epsilon_l1
    b = grasp_quality(p @ rot.T, p @ rot.T, np.zeros(3), 1.0, cone_edges=48, linf=False)
    assert b.epsilon_l1 == pytest.approx(a, rel=0.03, abs=1e-3)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5), s=st.floats(0.01, 100.0))
def test_scale_invariance_is_exact(seed, c, s) -> None:
    p = _sphere_grasp(seed, c)
    a = grasp_quality(p, p, np.zeros(3), 1.0, linf=False).epsilon_l1
    b = grasp_quality(s * p, p, np.zeros(3), 1.0 / s, linf=False).epsilon_l1
    assert b == pytest.approx(a, abs=1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5))
def test_monotone_in_friction(seed: int, c: int) -> None:
    p = _sphere_grasp(seed, c)
    eps = [grasp_quality(p, p, np.zeros(3), 1.0, friction=mu, linf=False).epsilon_l1
           for mu in (0.2, 0.4, 0.8, 1.2)]
    assert all(b >= a - 1e-9 for a, b in zip(eps, eps[1:], strict=False))
