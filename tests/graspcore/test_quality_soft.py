"""Soft-finger contacts (DESIGN section 3, gripper grasps): layout, reference values, invariants."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from graspcore.constants import GRASP
from graspcore.errors import GraspSpecError
from graspcore.mesh import Mesh
from graspcore.quality import (
    epsilon_l1,
    epsilon_l1_batch,
    epsilon_linf_minkowski,
    evaluate_grasp,
    generators_per_contact,
    grasp_quality,
    primitive_wrenches,
)

ANTIPODAL = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
EQUATOR = np.array([[np.cos(a), np.sin(a), 0.0] for a in 2 * np.pi * np.arange(3) / 3])


def _antipodal_soft_analytic(gamma: float, mu: float = 0.8, k: int = 8) -> float:
    """epsilon_L1 of two antipodal soft contacts on the unit sphere (c = 0, lambda = 1).

    In the rotated coordinates ``a, b = (f_y +- tau_z) / sqrt2``, ``c, d = (f_z -+ tau_y) / sqrt2``
    each contact's cone edges form a regular k-gon of radius ``R = sqrt2 mu / sqrt(1 + mu^2)`` in
    its own plane ((a, c) or (b, d)), while torsion about x comes only from the torsional
    generators ``(f_x, tau_x) = (-+1, +-gamma)``. The support function is smallest along
    ``u = (tau_x: alpha, k-gon face normals: beta, beta)``, where ``alpha gamma = R cos(pi/k) beta``
    and ``alpha^2 + 2 beta^2 = 1``, which gives the value below (binding for gamma <~ 0.5).
    """
    r = np.sqrt(2.0) * mu / np.sqrt(1.0 + mu**2) * np.cos(np.pi / k)
    return float((1.0 / gamma**2 + 2.0 / r**2) ** -0.5)


def _soft_wrenches_by_hand(points, normals, gamma, mu=0.8, k=8) -> np.ndarray:
    """Independent construction of the soft-finger generators (c = 0, lambda = 1)."""
    rows = []
    for p, n in zip(points, normals, strict=True):
        t1 = np.cross([0.0, 0.0, 1.0], n)
        t1 = t1 / np.linalg.norm(t1) if np.linalg.norm(t1) > 1e-9 else np.array([1.0, 0, 0])
        t2 = np.cross(n, t1)
        for j in range(k):
            th = 2 * np.pi * j / k
            f = -n + mu * (np.cos(th) * t1 + np.sin(th) * t2)
            f = f / np.linalg.norm(f)
            rows.append(np.r_[f, np.cross(p, f)])
        for sign in (1.0, -1.0):
            rows.append(np.r_[-n, np.cross(p, -n) + sign * gamma * n])
    return np.array(rows)


def _hull_epsilon(w: np.ndarray) -> float:
    hull = ConvexHull(w)
    return float(max(0.0, -hull.equations[:, -1].max()))


@pytest.mark.parametrize("gamma", [0.05, 0.1, 0.2, 0.5])
def test_two_antipodal_soft_contacts_reference(gamma: float) -> None:
    q = grasp_quality(ANTIPODAL, ANTIPODAL, np.zeros(3), 1.0, contact_model="soft",
                      torsion=gamma, linf=False)
    expected = _antipodal_soft_analytic(gamma)
    assert q.force_closure and q.reason == "ok"
    assert q.epsilon_l1 == pytest.approx(expected, rel=1e-9)
    assert _hull_epsilon(_soft_wrenches_by_hand(ANTIPODAL, ANTIPODAL, gamma)) == pytest.approx(
        expected, rel=1e-9)
    assert q.contact_model == "soft" and q.torsion == gamma


def test_pinned_values_at_gamma_0_1() -> None:
    q = grasp_quality(ANTIPODAL, ANTIPODAL, np.zeros(3), 1.0, contact_model="soft", torsion=0.1)
    assert q.epsilon_l1 == pytest.approx(0.098532, abs=1e-6)
    w = primitive_wrenches(ANTIPODAL, ANTIPODAL, np.zeros(3), 1.0, contact_model="soft",
                           torsion=0.1)
    assert q.epsilon_linf == pytest.approx(epsilon_linf_minkowski(w, 10), rel=1e-9)


def test_hard_antipodal_stays_zero_and_soft_without_torsion_cannot_resist_spin() -> None:
    hard = grasp_quality(ANTIPODAL, ANTIPODAL, np.zeros(3), 1.0)
    assert hard.epsilon_l1 == 0 and hard.contact_model == "hard" and hard.torsion == 0.0
    zero = grasp_quality(ANTIPODAL, ANTIPODAL, np.zeros(3), 1.0, contact_model="soft", torsion=0)
    assert zero.epsilon_l1 == 0 and not zero.force_closure


def test_layout_and_backward_compatibility() -> None:
    hard = primitive_wrenches(EQUATOR, EQUATOR, np.zeros(3), 1.0)
    assert hard.shape == (24, 6)
    np.testing.assert_array_equal(
        hard, primitive_wrenches(EQUATOR, EQUATOR, np.zeros(3), 1.0, contact_model="hard"))
    soft = primitive_wrenches(EQUATOR, EQUATOR, np.zeros(3), 1.0, contact_model="soft",
                              torsion=0.2).reshape(3, 10, 6)
    np.testing.assert_array_equal(soft[:, :8].reshape(-1, 6), hard)
    np.testing.assert_allclose(soft[:, 8, :3], -EQUATOR)  # unit normal push
    np.testing.assert_allclose(soft[:, 8, 3:] - soft[:, 9, 3:], 2 * 0.2 * EQUATOR, atol=1e-15)
    assert generators_per_contact(8, "soft") == 10 and generators_per_contact(8) == 8
    with pytest.raises(GraspSpecError):
        primitive_wrenches(EQUATOR, EQUATOR, np.zeros(3), 1.0, contact_model="squishy")
    with pytest.raises(GraspSpecError):
        primitive_wrenches(EQUATOR, EQUATOR, np.zeros(3), 1.0, contact_model="soft", torsion=-1)


def test_torsion_scales_with_lambda_like_other_torques() -> None:
    """Scaling the object and gamma together leaves epsilon unchanged (lambda = 1 / rho)."""
    base = grasp_quality(EQUATOR, EQUATOR, np.zeros(3), 1.0, contact_model="soft", torsion=0.05,
                         linf=False).epsilon_l1
    s = 0.04
    scaled = grasp_quality(EQUATOR * s, EQUATOR, np.zeros(3), 1.0 / s, contact_model="soft",
                           torsion=0.05 * s, linf=False).epsilon_l1
    assert scaled == pytest.approx(base, rel=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_soft_is_at_least_hard_and_monotone_in_gamma(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(3, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    hard = grasp_quality(p, p, np.zeros(3), 1.0, linf=False).epsilon_l1
    values = [grasp_quality(p, p, np.zeros(3), 1.0, contact_model="soft", torsion=g,
                            linf=False).epsilon_l1 for g in (0.0, 0.05, 0.2)]
    assert values[0] >= hard - 1e-12
    assert values[0] <= values[1] + 1e-12 <= values[2] + 2e-12
    w = _soft_wrenches_by_hand(p, p, 0.2)
    assert epsilon_l1(w) == pytest.approx(_hull_epsilon(w), abs=1e-10)


def test_batch_and_mesh_evaluation_accept_soft() -> None:
    rng = np.random.default_rng(3)
    p = rng.normal(size=(4, 2, 3))
    p /= np.linalg.norm(p, axis=2, keepdims=True)
    p[0] = ANTIPODAL
    eps = epsilon_l1_batch(p, p, np.zeros(3), 1.0, contact_model="soft", torsion=0.1)
    one = [grasp_quality(g, g, np.zeros(3), 1.0, contact_model="soft", torsion=0.1,
                         linf=False).epsilon_l1 for g in p]
    np.testing.assert_allclose(eps, one, atol=1e-12)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    mesh = Mesh(sphere)
    q = evaluate_grasp(mesh, 0.05 * ANTIPODAL, contact_model="soft", linf=False)
    assert q.contact_model == "soft" and q.torsion == GRASP.torsion
    assert q.force_closure
    assert evaluate_grasp(mesh, 0.05 * ANTIPODAL, linf=False).epsilon_l1 == 0
