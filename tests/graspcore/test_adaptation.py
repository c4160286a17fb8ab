"""Tests of graspcore.adaptation: search graph, transfer, hill climbing, shape keeping."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
import trimesh

from graspcore import adaptation as A
from graspcore.errors import GraspSpecError
from graspcore.mesh import Mesh
from graspcore.mesh_io import mesh_from_arrays
from graspcore.quality import grasp_quality


def cylinder(r: float = 0.04, h: float = 0.1, n_h: int = 30, sections: int = 72) -> Mesh:
    """A closed cylinder standing on z = 0 with a fine, regular side tessellation."""
    z = np.linspace(0, h, n_h)
    prof = np.concatenate([[[0, 0]], np.stack([np.full(n_h, r), z], 1), [[0, h]]])
    tm = trimesh.creation.revolve(prof, sections=sections)
    return mesh_from_arrays(tm.vertices, tm.faces)


@pytest.fixture(scope="module")
def cyl() -> Mesh:
    return cylinder()


def ring(mesh: Mesh, degrees, z: float, r: float = 0.04) -> np.ndarray:
    a = np.radians(degrees)
    pts = np.stack([r * np.cos(a), r * np.sin(a), np.full(len(a), z)], axis=1)
    return np.asarray(mesh.nearest_vertices(pts))


def test_search_graph_partitions_vertices_and_is_symmetric(cyl: Mesh) -> None:
    g = A.search_graph(cyl, 0.08)
    assert g.owner.shape == (cyl.n_vertices,) and (g.owner >= 0).all()
    assert (g.owner[g.nodes] == np.arange(g.n_nodes)).all()  # a node owns itself
    adj = np.zeros((g.n_nodes, g.n_nodes), dtype=bool)
    for k in range(g.n_nodes):
        adj[k, g.indices[g.indptr[k]:g.indptr[k + 1]]] = True
    assert (adj == adj.T).all() and not adj.diagonal().any()
    # coarser than the mesh, and neighbours about one spacing apart
    assert g.n_nodes < 0.5 * cyl.n_vertices
    i, j = np.nonzero(np.triu(adj))
    d = np.linalg.norm(cyl.vertices[g.nodes[i]] - cyl.vertices[g.nodes[j]], axis=1)
    assert 0.5 * g.spacing < np.median(d) < 2.5 * g.spacing
    assert g.n_nodes < A.search_graph(cyl, 0.04).n_nodes


def test_search_graph_keeps_both_sides_of_a_thin_wall() -> None:
    # a 2 mm thick plate: the voxels see both faces, the normal buckets keep them apart
    tm = trimesh.creation.box(extents=(0.1, 0.1, 0.002)).subdivide().subdivide().subdivide()
    m = mesh_from_arrays(tm.vertices, tm.faces)
    g = A.search_graph(m, 0.1)
    z = m.vertices[g.nodes, 2]
    assert (z > 0).sum() > 10 and (z < 0).sum() > 10
    face = np.abs(m.vertex_normals[:, 2]) > 0.9  # on the plate's faces, not its rim
    top = m.vertices[face, 2] > 0
    assert (top == (m.vertices[g.nodes[g.owner[face]], 2] > 0)).all()


def test_neighbours_exclude_the_vertex_itself(cyl: Mesh) -> None:
    g = A.search_graph(cyl, 0.05)
    for v in [0, 100, 555]:
        nb = g.neighbours(v)
        assert v not in nb and len(nb) >= 1


def test_transfer_identity_and_scaled_copy(cyl: Mesh) -> None:
    contacts = cyl.vertices[ring(cyl, [0, 120, 240], 0.05)] + 1e-4  # near, not on, vertices
    samples = np.concatenate([cyl.nearest_vertices(contacts), np.arange(0, cyl.n_vertices, 37)])
    v, gap = A.transfer_contacts(cyl, contacts, samples, samples)
    assert (v == cyl.nearest_vertices(contacts)).all() and (gap == 0).all()

    big = cyl.transformed(np.diag([1.3, 1.3, 1.3, 1.0]))
    mapped = big.nearest_vertices(1.3 * cyl.vertices[samples])
    v2, _ = A.transfer_contacts(cyl, contacts, samples, mapped)
    np.testing.assert_allclose(big.vertices[v2], 1.3 * cyl.vertices[v], atol=1e-9)


def test_transfer_without_the_contact_sample_uses_the_nearest_one(cyl: Mesh) -> None:
    contacts = cyl.vertices[ring(cyl, [0, 120], 0.05)]
    samples = np.arange(1, cyl.n_vertices, 50)
    samples = samples[~np.isin(samples, cyl.nearest_vertices(contacts))]
    v, gap = A.transfer_contacts(cyl, contacts, samples, samples)
    d = np.linalg.norm(cyl.vertices[samples][None] - contacts[:, None], axis=2)
    assert (v == samples[d.argmin(axis=1)]).all() and (gap > 0).all()


def test_good_initial_grasp_is_kept(cyl: Mesh) -> None:
    v0 = ring(cyl, [0, 120, 240], 0.05)
    r = A.hill_climb(cyl, v0)
    q = grasp_quality(cyl.vertices[v0], cyl.vertex_normals[v0], cyl.center_of_mass,
                      1 / cyl.rho, linf=False)
    assert r.stop_reason == "epsilon_reached" and r.rounds == 0 and r.evaluations == 1
    assert (r.vertices == v0).all()
    assert r.initial_epsilon == pytest.approx(q.epsilon_l1, abs=1e-9) == r.final_epsilon


def test_hill_climb_reaches_force_closure_from_a_bunched_start(cyl: Mesh) -> None:
    v0 = ring(cyl, [0, 25, 50], 0.05)
    r = A.hill_climb(cyl, v0, spacing=0.05, max_rounds=60)
    assert r.initial_epsilon == 0.0
    assert r.stop_reason == "epsilon_reached" and r.final_epsilon > 0.01
    q = grasp_quality(r.positions, r.normals, cyl.center_of_mass, 1 / cyl.rho, linf=False)
    assert r.final_epsilon == pytest.approx(q.epsilon_l1, abs=1e-9)  # honest final value
    np.testing.assert_allclose(r.normals, cyl.vertex_normals[r.vertices])
    np.testing.assert_allclose(r.positions, cyl.vertices[r.vertices])
    assert r.evaluations > r.rounds >= 1
    np.testing.assert_allclose(
        r.drift, np.linalg.norm(r.positions - cyl.vertices[v0], axis=1) / cyl.rho)


def test_max_drift_bounds_every_contact(cyl: Mesh) -> None:
    v0 = ring(cyl, [0, 25, 50], 0.05)
    r = A.hill_climb(cyl, v0, spacing=0.05, max_rounds=60, max_drift=0.15)
    assert r.max_drift <= 0.15 + 1e-12
    assert r.stop_reason == "local_maximum"  # the limit forbids the grasp found without it


def test_zero_rounds_and_bad_parameters(cyl: Mesh) -> None:
    v0 = ring(cyl, [0, 25, 50], 0.05)
    r = A.hill_climb(cyl, v0, max_rounds=0)
    assert r.stop_reason == "max_rounds" and r.rounds == 0 and (r.vertices == v0).all()
    with pytest.raises(GraspSpecError, match="moves"):
        A.hill_climb(cyl, v0, moves="every")
    with pytest.raises(GraspSpecError, match="max_neighbours"):
        A.hill_climb(cyl, v0, moves="all", max_neighbours=10)
    with pytest.raises(GraspSpecError, match="vertices"):
        A.hill_climb(cyl, np.array([0, cyl.n_vertices]))
    with pytest.raises(GraspSpecError, match="spacing"):
        A.search_graph(cyl, 0.0)


def _moves(cur: np.ndarray, opts: list[np.ndarray], moves: str) -> list[tuple[int, ...]]:
    out = A._neighbour_grasps(cur, opts, moves, 100)
    assert out.ndim == 2 and out.shape[1] == len(cur)
    return [tuple(int(v) for v in g) for g in out]


def test_neighbour_moves_by_content() -> None:
    """single: one contact to one of its options; pairs: also every two at once; all: any subset."""
    cur = np.array([0, 10, 20])
    opts = [np.array([1, 2]), np.array([11, 12, 13]), np.array([21])]
    single = {(1, 10, 20), (2, 10, 20), (0, 11, 20), (0, 12, 20), (0, 13, 20), (0, 10, 21)}
    got = _moves(cur, opts, "single")
    assert len(got) == len(set(got)) and set(got) == single
    two = {(a, b, 20) for a in (1, 2) for b in (11, 12, 13)} \
        | {(a, 10, 21) for a in (1, 2)} | {(0, b, 21) for b in (11, 12, 13)}
    got = _moves(cur, opts, "pairs")
    assert len(got) == len(set(got)) and set(got) == single | two
    every = {(a, b, c) for a in (0, 1, 2) for b in (10, 11, 12, 13) for c in (20, 21)}
    every.discard((0, 10, 20))  # the current grasp is not a move
    got = _moves(cur, opts, "all")
    assert len(got) == len(set(got)) and set(got) == every
    assert every - single - two == {(a, b, 21) for a in (1, 2) for b in (11, 12, 13)}


def test_neighbour_moves_never_put_two_contacts_on_one_vertex() -> None:
    cur = np.array([0, 10, 20])
    opts = [np.array([1, 10]), np.array([0, 11]), np.array([], dtype=np.int64)]
    single = {(1, 10, 20), (0, 11, 20)}  # (10, 10, 20) and (0, 0, 20) are dropped
    assert sorted(_moves(cur, opts, "single")) == sorted(single)
    swaps = {(1, 0, 20), (1, 11, 20), (10, 0, 20), (10, 11, 20)}  # two contacts may trade places
    assert sorted(_moves(cur, opts, "pairs")) == sorted(single | swaps)
    assert _moves(np.array([0, 10]), [np.array([], dtype=np.int64)] * 2, "pairs") == []


def test_shape_penalty_is_zero_for_the_same_grasp_and_scale_free(cyl: Mesh) -> None:
    p = cyl.vertices[ring(cyl, [0, 120, 240], 0.05)]
    ref = A.grasp_shape(cyl, p)
    assert A.shape_penalty(ref, cyl, p[None])[0] == pytest.approx(0.0, abs=1e-12)
    big = cyl.transformed(np.diag([2.0, 2.0, 2.0, 1.0]))
    assert A.shape_penalty(ref, big, 2 * p[None])[0] == pytest.approx(0.0, abs=1e-12)
    lower = p.copy()
    lower[:, 2] -= 0.02  # 0.2 of the height
    assert A.shape_penalty(ref, cyl, lower[None])[0] == pytest.approx(0.2, abs=1e-9)


def test_outside_distance_matches_a_qp(cyl: Mesh) -> None:
    from graspcore.quality import primitive_wrenches

    for degs, inside in (([0, 120, 240], True), ([0, 20, 40], False), ([0, 10], False)):
        v = ring(cyl, degs, 0.05)
        p, n = cyl.vertices[v], cyl.vertex_normals[v]
        d = A.outside_distance(p[None], n[None], cyl.center_of_mass, 1 / cyl.rho,
                               iterations=400)[0]
        w = primitive_wrenches(p, n, cyl.center_of_mass, 1 / cyl.rho)
        big = 1e3  # sum(a) = 1 as a heavily weighted row
        a, _ = scipy.optimize.nnls(np.vstack([w.T, big * np.ones(len(w))]),
                                   np.concatenate([np.zeros(6), [big]]))
        exact = np.linalg.norm(w.T @ a)
        assert d >= exact - 1e-6
        assert d == pytest.approx(exact, rel=0.01, abs=2e-2 if inside else 1e-3)
        assert (d < 0.02) if inside else (d > 0.01)


def test_contact_signature_is_invariant_to_yaw_scale_and_translation(cyl: Mesh) -> None:
    v = ring(cyl, [0, 120, 240], 0.07)
    sig = A.contact_signature(cyl, cyl.vertices[v], cyl.vertex_normals[v])
    np.testing.assert_allclose(sig[:, 0], 0.7, atol=0.03)  # height fraction
    np.testing.assert_allclose(sig[:, 1:], [[0, 1]] * 3, atol=0.05)  # side wall, outward
    t = np.eye(4)
    t[:3, :3] = 1.7 * np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t[:3, 3] = [0.3, -0.2, 0.5]
    moved = cyl.transformed(t)
    sig2 = A.contact_signature(moved, moved.vertices[v], moved.vertex_normals[v])
    np.testing.assert_allclose(sig2, sig, atol=1e-9)


def test_snap_moves_a_contact_from_the_inner_to_the_outer_wall() -> None:
    from tests.graspcore.test_pipeline import cup

    m = cup(r=0.04, h=0.1, wall=0.004)
    sig = A.contact_signature(m, m.vertices, m.vertex_normals)
    inner = np.flatnonzero((sig[:, 2] < -0.9) & (np.abs(sig[:, 0] - 0.6) < 0.05))[:3]
    outer_sig = np.tile([0.6, 0.0, 1.0], (len(inner), 1))
    snapped = A.snap_contacts(m, inner, outer_sig, radius=0.1)
    s = A.contact_signature(m, m.vertices[snapped], m.vertex_normals[snapped])
    assert (s[:, 2] > 0.9).all() and (np.abs(s[:, 0] - 0.6) < 0.05).all()
    d = np.linalg.norm(m.vertices[snapped] - m.vertices[inner], axis=1)
    assert (d <= 0.1 * m.rho).all()
    assert (A.snap_contacts(m, inner, outer_sig, radius=0.0) == inner).all()


def test_contact_normals_repair_vertices_without_a_normal() -> None:
    # vertex 0 joins a triangle facing +z and one facing -z: its mean normal vanishes
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]])
    f = np.array([[0, 1, 2], [0, 4, 3]])
    m = Mesh(trimesh.Trimesh(v, f, process=False))
    # Mesh itself now falls back to a unit normal there; contact_normals must agree on unit length
    assert np.isclose(np.linalg.norm(m.vertex_normals[0]), 1.0)
    n = A.contact_normals(m)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert abs(n[0, 2]) == pytest.approx(1.0)  # the normal of a face at that vertex
    np.testing.assert_allclose(n[1:], m.vertex_normals[1:])


@pytest.mark.realmesh
def test_contact_normals_on_a_mesh_with_zero_normal_faces() -> None:
    from graspcore.mesh_io import load_mesh
    from tests.conftest import shared_mesh

    path = shared_mesh("chess_piece/makealot_lewis_bishop.ply")  # has 71 faces with no normal
    m = load_mesh(path.read_bytes(), "ply")
    np.testing.assert_allclose(np.linalg.norm(A.contact_normals(m), axis=1), 1.0)


def test_best_first_goes_on_where_the_shape_penalty_stops_the_climb(cyl: Mesh) -> None:
    # a heavy shape penalty against the bunched start stops the greedy climb below epsilon
    # (every move costs more shape than it gains quality); the best-first search orders by
    # quality, the penalty breaking ties only, and reaches epsilon
    v0 = ring(cyl, [0, 25, 50], 0.05)
    ref = A.grasp_shape(cyl, cyl.vertices[v0])
    kw = dict(spacing=0.05, max_rounds=60, reference=ref, shape_weight=1.0)
    greedy = A.hill_climb(cyl, v0, **kw)
    assert greedy.stop_reason == "local_maximum" and greedy.final_epsilon < 0.01
    best = A.hill_climb(cyl, v0, search="best_first", expansions=60, **kw)
    assert best.stop_reason == "epsilon_reached" and best.final_epsilon > 0.01
    q = grasp_quality(best.positions, best.normals, cyl.center_of_mass, 1 / cyl.rho,
                      linf=False)
    assert best.final_epsilon == pytest.approx(q.epsilon_l1, abs=1e-9)
    assert best.rounds > greedy.rounds and best.evaluations > greedy.evaluations
    # no budget: the greedy climb's result
    none = A.hill_climb(cyl, v0, search="best_first", expansions=0, **kw)
    assert (none.vertices == greedy.vertices).all() and none.rounds == greedy.rounds


def test_best_first_keeps_the_regions_and_the_drift_limit(cyl: Mesh) -> None:
    v0 = ring(cyl, [0, 25, 50], 0.05)
    allowed = np.zeros((3, cyl.n_vertices), dtype=bool)
    upper = cyl.vertices[:, 2] >= 0.03
    allowed[:] = upper
    allowed[0] &= cyl.vertices[:, 0] > 0  # contact 0: the x > 0 half only
    r = A.hill_climb(cyl, v0, spacing=0.05, max_rounds=2, epsilon=1.0, max_drift=0.3,
                     allowed=allowed, search="best_first", expansions=40)
    assert r.rounds > 2  # the search ran past the greedy climb's rounds
    assert all(allowed[i, u] for i, u in enumerate(r.vertices))
    assert r.max_drift <= 0.3 + 1e-12
    # a grasp that passes is not searched
    good = ring(cyl, [0, 120, 240], 0.05)
    k = A.hill_climb(cyl, good, search="best_first", expansions=40)
    assert k.rounds == 0 and k.evaluations == 1 and (k.vertices == good).all()
    with pytest.raises(GraspSpecError, match="search"):
        A.hill_climb(cyl, v0, search="widest")
    with pytest.raises(GraspSpecError, match="expansions"):
        A.hill_climb(cyl, v0, search="best_first", expansions=-1)
