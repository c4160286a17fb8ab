"""Adaptation on a partial point cloud: contacts only on observed surface (pipeline.Observed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspcore.adaptation import search_graph
from graspcore.datasets.families import demo_grasps, family_instances, generate
from graspcore.pipeline import AdaptParams, Candidate, Observed, adapt, restrict_to_observed

pc = pytest.importorskip("graspcore.pointcloud")


def _open3d_or_skip() -> None:
    try:
        pc.open3d()
    except Exception:  # noqa: BLE001
        pytest.skip("the pointcloud extra (Open3D) is not installed")


def test_restricted_graph_never_offers_an_unobserved_node() -> None:
    mesh = generate("mug").mesh()
    graph = search_graph(mesh, 0.03)
    unobserved = mesh.vertices[:, 0] > np.median(mesh.vertices[:, 0])  # half the mug unseen
    obs = Observed(unobserved, mesh.vertices[~unobserved], support=1e-3, observed_share=0.5)
    restricted, mask = restrict_to_observed(graph, mesh, mesh.n_vertices, obs)
    assert np.array_equal(mask, unobserved)
    offered = restricted.nodes[restricted.indices]
    assert not unobserved[offered].any()
    assert len(restricted.indices) < len(graph.indices)  # it did drop something
    seen_nodes = np.flatnonzero(~unobserved[graph.nodes])
    for k in seen_nodes[:50]:  # moves between observed nodes are all kept
        full = graph.indices[graph.indptr[k]: graph.indptr[k + 1]]
        kept = restricted.indices[restricted.indptr[k]: restricted.indptr[k + 1]]
        assert set(kept) == {j for j in full if not unobserved[graph.nodes[j]]}


def test_confidence_falls_with_what_was_not_seen() -> None:
    obs = Observed(np.zeros(3, bool), np.zeros((1, 3)), support=0.002, observed_share=0.8)
    assert obs.confidence(np.zeros(3)) == pytest.approx(0.8)
    assert obs.confidence(np.full(3, 0.004)) == pytest.approx(0.8 * math.exp(-4))


def test_a_partial_cloud_of_a_mug_adapts_its_handle_grasp_onto_the_observed_handle() -> None:
    _open3d_or_skip()
    demo = generate("mug")
    handle = [g for g in demo_grasps(demo) if g.label == "handle"][0]
    new = family_instances("mug", 1, seed=3)[0]
    mesh = new.mesh()
    centre = mesh.area_centroid
    h = mesh.vertices[new.part_vertices("handle")].mean(axis=0) - centre
    azimuth = math.degrees(math.atan2(h[1], h[0]))
    # two views from the handle's side, 60 degrees either way: the far side stays unseen
    poses = [pc.ring_poses(centre, distance=0.5, n=1, elevation_deg=30.0,
                           azimuth0_deg=azimuth + a)[0] for a in (-60.0, 60.0)]
    views = [pc.cloud_from_depth(pc.read_depth(pc.encode_depth_png(
        pc.render_depth(mesh, pc.BENCH_CAMERA, p, noise=0.001, seed=i)), "png"),
        pc.BENCH_CAMERA, p) for i, p in enumerate(poses)]
    cloud = pc.estimate_normals(pc.fuse(views))
    rec = pc.reconstruct(cloud, depth=7)
    assert rec.observed_share < 0.9  # a partial view
    observed = Observed.from_reconstruction(rec, cloud.points)
    res = adapt(rec.mesh, [Candidate("mug", demo.mesh(), [handle])],
                AdaptParams(demo_samples=40, new_samples=110, k=1), observed=observed)
    assert res.success, [a.reason for a in res.attempts]
    p = res.grasp.positions
    d_obs = observed.distance(p)
    assert (d_obs <= rec.support).all()  # contacts on observed surface
    assert mesh.closest_points(p).distance.max() < 0.005  # within 5 mm of the true surface
    part = new.vertex_part[mesh.nearest_vertices(p)]
    assert (part == new.part_index("handle")).all()
    j = res.to_json()
    assert j["observed"]["distance_to_observed"] == pytest.approx(list(d_obs))
    assert 0 < j["observed"]["confidence"] <= rec.observed_share
    assert j["attempts"][0]["distance_to_observed"] == pytest.approx(list(d_obs))


def test_judge_fails_a_grasp_touching_unobserved_surface() -> None:
    from graspcore.adaptation import AdaptedGrasp
    from graspcore.pipeline import judge

    obj = generate("mug")
    mesh = obj.mesh()
    g = [x for x in demo_grasps(obj) if x.label == "handle"][0].with_mesh_normals(mesh)
    v = mesh.nearest_vertices(g.positions)
    adapted = AdaptedGrasp(vertices=v, positions=mesh.vertices[v], normals=g.normals,
                           initial_epsilon=0.05, final_epsilon=0.05, rounds=0, evaluations=0,
                           stop_reason="epsilon_reached", initial_vertices=v,
                           drift=np.zeros(len(v)))
    params = AdaptParams()
    seen = np.zeros(mesh.n_vertices, dtype=bool)
    assert judge(mesh, g, mesh, adapted, 1.0, params, unobserved=seen) == "ok"
    one = seen.copy()
    one[v[0]] = True
    assert judge(mesh, g, mesh, adapted, 1.0, params, unobserved=one) == "unobserved_contact"


def test_snapping_keeps_contacts_on_observed_surface() -> None:
    """The snapping of the transferred contacts, like the climb, may not move a contact onto
    unobserved surface: with every other handle vertex unobserved (seeded), no contact of any
    attempt starts or ends on one, so none is refused as ``unobserved_contact``."""
    demo = generate("mug")
    handle = [g for g in demo_grasps(demo) if g.label == "handle"][0]
    new = family_instances("mug", 1, seed=3)[0]
    mesh = new.mesh()
    unobserved = np.zeros(mesh.n_vertices, dtype=bool)
    on_handle = new.part_vertices("handle")
    unobserved[on_handle] = np.random.default_rng(3).random(len(on_handle)) < 0.5
    obs = Observed(unobserved, mesh.vertices[~unobserved], support=1e-4,
                   observed_share=float(1 - unobserved.mean()))
    res = adapt(mesh, [Candidate("mug", demo.mesh(), [handle])],
                AdaptParams(demo_samples=40, new_samples=110, k=1, refine_coarse=False),
                observed=obs)
    assert res.attempts
    for a in res.attempts:
        assert a.reason != "unobserved_contact"
        assert a.grasp is not None
        assert not unobserved[np.asarray(a.grasp.initial_vertices)].any()
        assert not unobserved[np.asarray(a.grasp.vertices)].any()
