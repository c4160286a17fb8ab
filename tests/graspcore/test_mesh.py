"""Mesh properties: centre of mass, rho, normals, closest points, adjacency, content hash."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspcore.mesh_io import export_mesh, load_mesh, mesh_from_arrays


def test_center_of_mass_is_volume_centroid_when_watertight() -> None:
    # a cone: the volume centroid is at h/4 above the base, the area centroid elsewhere
    c = trimesh.creation.cone(radius=0.05, height=0.2, sections=64)
    m = mesh_from_arrays(c.vertices, c.faces)
    assert m.watertight
    assert m.center_of_mass[2] == pytest.approx(0.05, abs=1e-4)
    assert abs(m.area_centroid[2] - 0.05) > 2e-3


def test_center_of_mass_is_area_centroid_when_open() -> None:
    c = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32)
    keep = c.face_normals[:, 2] < 0.5  # drop the top cap: open
    m = mesh_from_arrays(c.vertices, c.faces[keep])
    assert not m.watertight
    assert np.allclose(m.center_of_mass, m.area_centroid)
    assert m.center_of_mass[2] < 0  # the bottom cap pulls the area centroid down


def test_rho_and_normals_on_sphere() -> None:
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    m = mesh_from_arrays(s.vertices + [1, 2, 3], s.faces)
    assert m.rho == pytest.approx(0.5, rel=1e-6)
    radial = (m.vertices - m.center_of_mass) / 0.5
    assert np.einsum("ij,ij->i", m.vertex_normals, radial).min() > 0.99


def test_closest_points() -> None:
    box = trimesh.creation.box(extents=[2, 2, 2])
    m = mesh_from_arrays(box.vertices, box.faces)
    q = np.array([[0, 0, 3.0], [0.2, 0.1, 0.5], [-5, 0, 0]])
    cp = m.closest_points(q)
    assert np.allclose(cp.position, [[0, 0, 1], [0.2, 0.1, 1], [-1, 0, 0]], atol=1e-9)
    assert np.allclose(cp.normal, [[0, 0, 1], [0, 0, 1], [-1, 0, 0]])
    assert np.allclose(cp.distance, [2, 0.5, 4])


def test_adjacency_is_symmetric_with_edge_lengths() -> None:
    b = trimesh.creation.box(extents=[1, 1, 1])
    m = mesh_from_arrays(b.vertices, b.faces)
    a = m.vertex_adjacency
    assert (a != a.T).nnz == 0
    assert a.nnz == 2 * len(m.edges) == 36
    i, j = m.edges[0]
    assert a[i, j] == pytest.approx(np.linalg.norm(m.vertices[i] - m.vertices[j]))
    assert all(len(n) >= 3 for n in m.vertex_neighbors)


def test_content_hash_stable_and_sensitive() -> None:
    s = trimesh.creation.icosphere(2)
    a = load_mesh(export_mesh(s, "ply"), "ply")
    b = load_mesh(export_mesh(s, "ply"), "ply")
    assert a.content_hash == b.content_hash
    moved = mesh_from_arrays(s.vertices + [0, 0, 1e-3], s.faces)
    assert moved.content_hash != a.content_hash


def test_arrays_are_read_only() -> None:
    m = mesh_from_arrays(np.eye(3), [[0, 1, 2]])
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 5.0


def test_sliver_faces_still_have_unit_normals() -> None:
    b = trimesh.creation.box(extents=[0.1, 0.06, 0.2])
    # split the top face with a sliver of about 1e-15 m^2, thinner than trimesh resolves
    v = np.vstack([b.vertices, [[0.0, 0.0, 0.1], [1e-7, 0.0, 0.1], [0.0, 2e-8, 0.1]]])
    f = np.vstack([b.faces, [[8, 9, 10]]])
    m = mesh_from_arrays(v, f)
    assert np.allclose(np.linalg.norm(m.face_normals, axis=1), 1.0)
    assert np.allclose(np.linalg.norm(m.vertex_normals, axis=1), 1.0)


def test_opposite_points_cross_the_material_along_the_inward_normal() -> None:
    # a 40 x 60 x 100 mm box: from a side face the ray leaves through the opposite face
    b = trimesh.creation.box(extents=(0.04, 0.06, 0.1))
    m = mesh_from_arrays(b.vertices, b.faces)
    pts = np.array([[0.02, 0.01, 0.03], [0.0, -0.03, -0.02], [0.005, 0.0, 0.05]])
    nrm = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    idx, q, nq = m.opposite_points(pts, nrm)
    np.testing.assert_array_equal(idx, [0, 1, 2])
    np.testing.assert_allclose(q, [[-0.02, 0.01, 0.03], [0.0, 0.03, -0.02], [0.005, 0.0, -0.05]],
                               atol=1e-9)
    np.testing.assert_allclose(nq, -nrm, atol=1e-12)  # the far faces face the other way
    # a ray that would have to cross more than the material's depth to count finds nothing
    idx, _, _ = m.opposite_points(pts, nrm, min_depth=0.07)
    np.testing.assert_array_equal(idx, [2])  # only the 100 mm crossing is deeper than 70 mm
    # an open sheet: nothing behind it, no hit; no points, empty results
    sheet = mesh_from_arrays(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float),
                             np.array([[0, 1, 2]]))
    idx, q, nq = sheet.opposite_points([[0.2, 0.2, 0.0]], [[0.0, 0.0, 1.0]])
    assert idx.shape == (0,) and q.shape == (0, 3) and nq.shape == (0, 3)
    idx, q, _ = m.opposite_points(np.zeros((0, 3)), np.zeros((0, 3)))
    assert idx.shape == (0,) and q.shape == (0, 3)
