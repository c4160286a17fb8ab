"""The spectral (functional-map / ZoomOut) refinement of a correspondence."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspcore.constants import WORK
from graspcore.correspondence import CorrespondenceParams, correspond
from graspcore.errors import GraspSpecError
from graspcore.features import compute_features
from graspcore.mesh_io import mesh_from_arrays
from graspcore.spectral import cluster_mesh, spectral_basis, spectral_refine, zoomout
from tests.graspcore.test_features import blob, rot_z

pytest.importorskip("robust_laplacian")


@pytest.fixture(scope="module")
def body():
    return blob()


@pytest.fixture(scope="module")
def demo(body):
    return compute_features(body, 40, seed=0)


def test_unit_sphere_eigenvalues_match_the_analytic_spectrum():
    # a sphere scaled to unit area has radius^2 = 1 / (4 pi): lambda_l = 4 pi l (l + 1), each
    # with multiplicity 2 l + 1
    tm = trimesh.creation.icosphere(subdivisions=4)
    sphere = mesh_from_arrays(np.asarray(tm.vertices) * 0.05, np.asarray(tm.faces))
    b = spectral_basis(sphere, nodes=sphere.n_vertices, k=9)
    assert len(b.cluster.centres) == sphere.n_vertices
    expected = 4 * np.pi * np.array([0, 2, 2, 2, 6, 6, 6, 6, 6])
    assert abs(b.evals[0]) < 1e-6
    np.testing.assert_allclose(b.evals[1:], expected[1:], rtol=0.02)
    # M-orthonormal eigenvectors, mass sums to the (unit) area
    gram = b.evecs.T @ (b.mass[:, None] * b.evecs)
    np.testing.assert_allclose(gram, np.eye(9), atol=1e-6)
    assert b.mass.sum() == pytest.approx(1.0, rel=0.01)


def test_cluster_mesh_keeps_the_given_vertices_first_and_bounds_the_nodes(body):
    inc = [7, 3, 7, 100]
    cm = cluster_mesh(body, 300, include=inc, seed=0)
    assert list(cm.centres[:3]) == [7, 3, 100]
    assert len(cm.centres) <= 300
    assert np.array_equal(cm.owner[cm.centres], np.arange(len(cm.centres)))
    assert cm.faces.max() < len(cm.centres)
    assert (np.sort(cm.faces, axis=1)[:, :-1] != np.sort(cm.faces, axis=1)[:, 1:]).all()


def test_zoomout_on_the_same_mesh_recovers_the_identity(body, demo):
    b = spectral_basis(body, nodes=800, k=30, include=demo.sample_vertices)
    nodes = np.asarray(b.cluster.owner)[demo.sample_vertices]
    image, C = zoomout(b, b, nodes, nodes, k_start=6, k_end=30, step=4)
    assert np.mean(image == np.arange(len(image))) >= 0.98
    assert C.shape == (30, 30)
    np.testing.assert_allclose(np.abs(np.diag(C)), 1.0, atol=0.05)
    out = spectral_refine(body, body, demo.sample_vertices, demo.sample_vertices, nodes=800)
    assert np.array_equal(out, demo.sample_vertices)


def _remeshed_rotated(body, angle=1.3):
    fine = body.trimesh.subdivide()
    return mesh_from_arrays(np.asarray(fine.vertices), np.asarray(fine.faces)).transformed(
        rot_z(angle))


def test_zoomout_repairs_a_noisy_start_on_a_rotated_remeshed_copy(body, demo):
    r = rot_z(1.3)
    new = _remeshed_rotated(body)
    truth_pts = demo.points @ r[:3, :3].T
    truth = new.nearest_vertices(truth_pts)
    # every fourth sample starts at a wrong vertex about 0.15 sqrt(area) away
    rng = np.random.default_rng(3)
    start = truth.copy()
    bad = np.arange(0, demo.n_samples, 4)
    offs = rng.normal(size=(len(bad), 3))
    offs *= 0.15 * new.scale / np.linalg.norm(offs, axis=1, keepdims=True)
    start[bad] = new.nearest_vertices(truth_pts[bad] + offs)
    err0 = np.linalg.norm(new.vertices[start] - truth_pts, axis=1) / new.scale
    out = spectral_refine(body, new, demo.sample_vertices, start, nodes=1000, k_end=30)
    err = np.linalg.norm(new.vertices[out] - truth_pts, axis=1) / new.scale
    assert err[bad].mean() < 0.5 * err0[bad].mean()
    assert np.mean(err <= 0.05) >= 0.9


def test_it_keeps_the_orientation_of_its_start_on_a_mirror_symmetric_body():
    # an ellipsoid symmetric under y -> -y: both the identity and the mirror map are
    # isometries, and the refinement must keep the one it is started from (the MRF's choice)
    tm = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(tm.vertices) * [0.05, 0.03, 0.08]
    v[:, 0] += 0.02 * v[:, 2] / 0.08 * (v[:, 0] > 0)  # not symmetric in x, so one mirror only
    m = mesh_from_arrays(v, np.asarray(tm.faces))
    f = compute_features(m, 40, seed=0)
    pts = np.asarray(f.points)
    mirror = m.nearest_vertices(pts * [1.0, -1.0, 1.0])
    for start, want in ((np.asarray(f.sample_vertices), pts), (mirror, pts * [1, -1, 1])):
        out = spectral_refine(m, m, f.sample_vertices, start, nodes=1000)
        err = np.linalg.norm(m.vertices[out] - want, axis=1) / m.scale
        assert np.mean(err <= 0.05) >= 0.95


def test_it_is_deterministic(body, demo):
    new = _remeshed_rotated(body)
    start = new.nearest_vertices(demo.points @ rot_z(1.3)[:3, :3].T)
    a = spectral_refine(body, new, demo.sample_vertices, start, nodes=600)
    b = spectral_refine(body, new, demo.sample_vertices, start, nodes=600)
    assert np.array_equal(a, b)
    b1 = spectral_basis(new, nodes=600, k=20)
    b2 = spectral_basis(new, nodes=600, k=20)
    assert np.array_equal(b1.evecs, b2.evecs) and np.array_equal(b1.evals, b2.evals)


def test_work_is_bounded_by_the_parameters_not_the_mesh(body):
    big = body.trimesh.subdivide().subdivide()  # ~ 40k vertices
    m = mesh_from_arrays(np.asarray(big.vertices), np.asarray(big.faces))
    assert m.n_vertices > 30_000
    b = spectral_basis(m, nodes=500, k=20)
    assert len(b.cluster.centres) <= 500 and b.evecs.shape == (len(b.cluster.centres), 20)
    with pytest.raises(GraspSpecError, match="spectral_nodes"):
        CorrespondenceParams(spectral_nodes=WORK.spectral_nodes + 1)
    with pytest.raises(GraspSpecError, match="spectral_k"):
        CorrespondenceParams(spectral_k=WORK.spectral_eigenpairs + 1, spectral_nodes=5000)
    with pytest.raises(GraspSpecError, match="spectral_k"):
        CorrespondenceParams(spectral_nodes=400, spectral_k=101)  # more than a quarter
    with pytest.raises(GraspSpecError, match="spectral_k_start"):
        CorrespondenceParams(spectral_k_start=40, spectral_k=30)


def test_open_and_nonmanifold_meshes_get_a_basis():
    # an open tube (no caps: not watertight) with a fin sharing one edge line (non-manifold)
    tube = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)
    tube = tube.subdivide().subdivide()
    keep = np.abs(tube.face_normals[:, 2]) < 0.5
    v = np.asarray(tube.vertices)
    f = np.asarray(tube.faces)[keep]
    fin_v = np.array([[0.03, 0, -0.05], [0.03, 0, 0.05], [0.06, 0, 0.0]])
    f = np.vstack([f, len(v) + np.array([[0, 1, 2]])])
    m = mesh_from_arrays(np.vstack([v, fin_v]), f)
    assert not m.watertight
    b = spectral_basis(m, nodes=400, k=12)
    assert np.all(b.mass > 0) and np.isfinite(b.evecs).all()
    assert abs(b.evals[0]) < 1e-6 and (np.diff(b.evals) >= -1e-9).all()


def test_correspond_runs_it_only_with_both_meshes(body, demo):
    new_mesh = _remeshed_rotated(body)
    new = compute_features(new_mesh, 120, seed=1)
    p = CorrespondenceParams(spectral=True, spectral_nodes=800)
    plain = correspond(demo, new, new_mesh=new_mesh)
    without = correspond(demo, new, params=p, new_mesh=new_mesh)  # no demo mesh: skipped
    assert "spectral" not in without.seconds
    assert np.array_equal(without.new_vertices, plain.new_vertices)
    c = correspond(demo, new, params=p, new_mesh=new_mesh, demo_mesh=body)
    assert "spectral" in c.seconds and "zoomout" in c.seconds
    truth = demo.points @ rot_z(1.3)[:3, :3].T
    err = np.linalg.norm(new_mesh.vertices[c.new_vertices] - truth, axis=1) / new_mesh.scale
    assert np.mean(err <= 0.05) >= 0.95
    assert np.allclose(c.new_points, new_mesh.vertices[c.new_vertices])
