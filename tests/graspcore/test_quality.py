"""Ferrari-Canny quality: DESIGN section 3 reference values and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from graspcore.errors import GraspSpecError
from graspcore.quality import (
    _hull_min_offset,
    epsilon_l1,
    epsilon_l1_batch,
    epsilon_linf,
    epsilon_linf_minkowski,
    friction_cones,
    grasp_quality,
    primitive_wrenches,
)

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


# --- The nearest-facet search against the plain full hull ------------------------------------


def _random_grasp(seed: int, c: int, kind: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Contacts, outward normals and a torque scale of assorted (also degenerate) grasps."""
    rng = np.random.default_rng(seed)
    if kind == "sphere":
        p = _sphere_grasp(seed, c)
        return p, p, 1.0
    if kind == "planar":  # every contact and normal in the z = 0 plane: many ties
        a = np.sort(rng.uniform(0, 2 * np.pi, c))
        p = np.stack([np.cos(a), np.sin(a), np.zeros(c)], axis=1)
        return p, p, 1.0
    if kind == "regular":  # symmetric polygon on the equator: coplanar facets everywhere
        a = 2 * np.pi * np.arange(c) / c
        p = np.stack([np.cos(a), np.sin(a), np.zeros(c)], axis=1)
        return p, p, 1.0
    if kind == "repeated":  # two contacts at the same place
        p = _sphere_grasp(seed, c)
        p[-1] = p[0]
        return p, p, 1.0
    # "general": off-centre points, normals not radial, any torque scale
    p = rng.normal(size=(c, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True) + 0.4 * rng.normal(size=(c, 3))
    return p + rng.normal(scale=0.3, size=3), n, float(rng.uniform(0.2, 3.0))


KINDS = ["sphere", "planar", "regular", "repeated", "general"]


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(2, 6), kind=st.sampled_from(KINDS),
       k=st.sampled_from([3, 4, 8, 16]), mu=st.sampled_from([0.3, 0.8, 1.5]))
def test_epsilon_l1_equals_full_hull(seed, c, kind, k, mu) -> None:
    p, n, lam = _random_grasp(seed, c, kind)
    w = primitive_wrenches(p, n, np.zeros(3), lam, mu, k)
    ref, reason = _hull_min_offset(w)
    if reason == "hull_failed":  # Qhull's precision error on degenerate input: joggle it
        ref, reason = _hull_min_offset(w, "QJ")
    assert epsilon_l1(w) == pytest.approx(ref, abs=1e-9)


def test_near_duplicate_planar_contacts_where_plain_qhull_fails() -> None:
    # Two contacts 1.5 mm apart, everything in z = 0: scipy's default Qhull stops with a
    # precision error (the plain baseline then says 0); the joggled hull and an LP agree with
    # the search that the origin is inside, at 0.152676459...
    p, n, lam = _random_grasp(5396 + 10**6, 5, "planar")
    w = primitive_wrenches(p, n, np.zeros(3), lam, 0.5, 8)
    assert _hull_min_offset(w)[1] == "hull_failed"
    assert epsilon_l1(w) == pytest.approx(_hull_min_offset(w, "QJ")[0], abs=1e-9)
    assert epsilon_l1(w) == pytest.approx(0.1526764594, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(2, 5), kind=st.sampled_from(KINDS))
def test_grasp_quality_reason_matches_full_hull(seed, c, kind) -> None:
    p, n, lam = _random_grasp(seed, c, kind)
    q = grasp_quality(p, n, np.zeros(3), lam, linf=False)
    eps, reason = _hull_min_offset(primitive_wrenches(p, n, np.zeros(3), lam))
    assert q.epsilon_l1 == pytest.approx(eps, abs=1e-9)
    if eps > 1e-9 or reason == "rank_deficient":
        assert q.reason == reason
    assert q.force_closure == (q.epsilon_l1 > 0)


def _neighbours(seed: int, b: int, c: int) -> tuple[np.ndarray, np.ndarray]:
    """``b`` grasps that each move one contact of a base grasp a little (as hill climbing does)."""
    rng = np.random.default_rng(seed)
    base = _sphere_grasp(seed, c)
    p = np.repeat(base[None], b, axis=0)
    moved = rng.integers(0, c, b)
    p[np.arange(b), moved] += rng.normal(scale=0.15, size=(b, 3))
    p /= np.linalg.norm(p, axis=2, keepdims=True)
    return p, p.copy()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5))
def test_batch_equals_one_by_one(seed, c) -> None:
    p, n = _neighbours(seed, 12, c)
    got = epsilon_l1_batch(p, n, np.zeros(3), 1.0)
    want = [grasp_quality(p[i], n[i], np.zeros(3), 1.0, linf=False).epsilon_l1 for i in range(12)]
    assert got.shape == (12,)
    assert np.allclose(got, want, rtol=0, atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5), quantile=st.floats(0.0, 1.0))
def test_batch_with_beat_is_exact_above_beat_and_bounded_below(seed, c, quantile) -> None:
    p, n = _neighbours(seed, 16, c)
    exact = epsilon_l1_batch(p, n, np.zeros(3), 1.0)
    beat = float(np.quantile(exact, quantile))
    got = epsilon_l1_batch(p, n, np.zeros(3), 1.0, beat=beat)
    above = exact > beat
    assert np.allclose(got[above], exact[above], rtol=0, atol=1e-9)
    assert (got[~above] <= beat + 1e-12).all()
    assert (got >= exact - 1e-9).all()  # what a skipped grasp returns is an upper bound
    assert np.argmax(got) == np.argmax(exact) or got.max() == pytest.approx(exact.max(), abs=1e-9)


def test_batch_rank_deficient_and_shapes() -> None:
    p = np.stack([ANTIPODAL, TET[:2]])
    assert np.array_equal(epsilon_l1_batch(p, p, np.zeros(3), 1.0), [0.0, 0.0])
    assert epsilon_l1_batch(np.zeros((0, 3, 3)), np.ones((0, 3, 3)), np.zeros(3), 1.0).shape == (0,)
    with pytest.raises(GraspSpecError, match="positions"):
        epsilon_l1_batch(TET, TET, np.zeros(3), 1.0)
    with pytest.raises(GraspSpecError, match="normals"):
        epsilon_l1_batch(TET[None], TET[None, :3], np.zeros(3), 1.0)
    with pytest.raises(GraspSpecError, match="beat"):
        epsilon_l1_batch(TET[None], TET[None], np.zeros(3), 1.0, beat=float("nan"))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(3, 5), soft=st.booleans())
def test_batch_with_one_friction_per_grasp_equals_scalar_calls(seed, c, soft) -> None:
    p, n = _neighbours(seed, 10, c)
    mu = np.random.default_rng(seed).uniform(0.2, 1.2, 10)
    model = "soft" if soft else "hard"
    got = epsilon_l1_batch(p, n, np.zeros(3), 1.0, friction=mu, contact_model=model)
    one = [epsilon_l1_batch(p[i:i + 1], n[i:i + 1], np.zeros(3), 1.0, friction=float(mu[i]),
                            contact_model=model)[0] for i in range(10)]
    ref = [grasp_quality(p[i], n[i], np.zeros(3), 1.0, friction=float(mu[i]), linf=False,
                         contact_model=model).epsilon_l1 for i in range(10)]
    assert got.shape == (10,)
    assert np.allclose(got, one, rtol=0, atol=1e-12)
    assert np.allclose(got, ref, rtol=0, atol=1e-12)
    # a different mu per grasp really is used: all grasps at one mu give other values
    assert not np.allclose(got, epsilon_l1_batch(p, n, np.zeros(3), 1.0, contact_model=model),
                           rtol=0, atol=1e-9) or not got.any()


def test_batch_friction_per_grasp_is_checked() -> None:
    p = np.stack([TET, TET])
    with pytest.raises(GraspSpecError, match="friction"):
        epsilon_l1_batch(p, p, np.zeros(3), 1.0, friction=np.array([0.5, 0.5, 0.5]))
    with pytest.raises(GraspSpecError, match="friction"):
        epsilon_l1_batch(p, p, np.zeros(3), 1.0, friction=np.array([0.5, -0.1]))
    with pytest.raises(GraspSpecError, match="friction"):
        epsilon_l1_batch(p, p, np.zeros(3), 1.0, friction=np.array([0.5, np.nan]))
    with pytest.raises(GraspSpecError, match="friction"):
        epsilon_l1_batch(p, p, np.zeros(3), 1.0, friction=np.ones((2, 1)))


# --- L-infinity ----------------------------------------------------------------------------


@pytest.mark.parametrize(("seed", "kind"), [(3, "general"), (2, "planar")])
def test_epsilon_linf_equals_explicit_minkowski_hull(seed, kind) -> None:
    # The reference forms all (k + 1)^c sums and their hull: about 1 s for 3 contacts.
    p, n, lam = _random_grasp(seed, 3, kind)
    w = primitive_wrenches(p, n, np.zeros(3), lam)
    ref = epsilon_linf_minkowski(w, 8)
    assert ref > 0.01  # a force-closure case, so the comparison means something
    assert epsilon_linf(w, 8) == pytest.approx(ref, abs=1e-9)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), c=st.integers(2, 5), kind=st.sampled_from(KINDS))
def test_epsilon_linf_between_l1_and_c_times_l1(seed, c, kind) -> None:
    # GS_L1 is inside GS_Linf, which is inside c * GS_L1.
    p, n, lam = _random_grasp(seed, c, kind)
    q = grasp_quality(p, n, np.zeros(3), lam)
    assert q.epsilon_l1 - 1e-9 <= q.epsilon_linf <= c * q.epsilon_l1 + 1e-9


def test_batch_of_large_wrench_sets_takes_the_one_by_one_path() -> None:
    # 8 contacts x 16 edges = 128 wrenches, beyond the lock-step key range: the one-at-a-time
    # search with probe directions must keep the same contract.
    p, n = _neighbours(5, 6, 8)
    exact = np.array([epsilon_l1(primitive_wrenches(p[i], n[i], np.zeros(3), 1.0, 0.8, 16))
                      for i in range(6)])
    assert np.allclose(epsilon_l1_batch(p, n, np.zeros(3), 1.0, cone_edges=16), exact,
                       rtol=0, atol=1e-9)
    beat = float(np.median(exact))
    got = epsilon_l1_batch(p, n, np.zeros(3), 1.0, cone_edges=16, beat=beat)
    above = exact > beat
    assert above.any() and (~above).any()
    assert np.allclose(got[above], exact[above], rtol=0, atol=1e-9)
    assert (got[~above] <= beat + 1e-12).all() and (got >= exact - 1e-9).all()
