"""bench/adaptation.py scores parts by name, not by each mesh's own part index."""

from types import SimpleNamespace

import numpy as np
import trimesh

from bench.adaptation import Case, Demo, score
from graspcore.grasp import Grasp
from graspcore.mesh_io import mesh_from_arrays


def _sphere():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    return mesh_from_arrays(np.asarray(s.vertices), np.asarray(s.faces))


def test_parts_listed_in_another_order_score_by_name():
    m = _sphere()
    upper = (m.vertices[:, 2] > 0).astype(np.int64)
    a = np.radians([90, 210, 330])
    pos = np.stack([0.05 * np.cos(a), 0.05 * np.sin(a), np.full(3, 0.01)], axis=1)
    v = m.nearest_vertices(pos)
    g = Grasp(m.vertices[v], m.vertices[v] / np.linalg.norm(m.vertices[v], axis=1)[:, None],
              "top")
    # the same labelling, the two meshes listing their parts in opposite orders
    demo = Demo("d", m, [g], "x", upper, ("bottom", "top"))
    new = Demo("n", m, [], "x", 1 - upper, ("top", "bottom"))
    case = Case("x", "real", demo, new, "top", [])
    adapted = SimpleNamespace(
        final_epsilon=0.05, initial_epsilon=0.05, rounds=0, evaluations=1, max_drift=0.0,
        in_region=(True, True, True), vertices=np.asarray(v), initial_vertices=np.asarray(v),
        positions=m.vertices[v], label="top")
    result = SimpleNamespace(success=True, attempts=(None,), grasp=adapted, demo_id="d")
    row = score(case, result, {"d": demo, "n": new}, 0.01)
    assert row["part_accuracy"] == 1.0
    assert row["success"]
    # and a contact really on the other part is off
    other = Demo("n", m, [], "x", upper, ("top", "bottom"))
    row = score(Case("x", "real", demo, other, "top", []), result, {"d": demo}, 0.01)
    assert row["part_accuracy"] == 0.0 and not row["success"]


def test_real_contacts_are_scored_by_the_rules_at_their_positions():
    # a low-poly cup (two rings): a wall contact 8 mm below the lip plane is nearest to a vertex
    # of the top ring, which the lip rule labels; the rules at its position say wall
    from bench.parts import label_points

    coarse = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=12)
    coarse.apply_translation([0, 0, 0.05])
    demo_mesh = mesh_from_arrays(np.asarray(coarse.vertices), np.asarray(coarse.faces))
    entry = {"axis": [0.0, 0.0], "default": "wall", "rules": [{"part": "lip", "z_min": 0.09}]}
    a = np.radians([90, 210, 330])
    pos = np.stack([0.0295 * np.cos(a), 0.0295 * np.sin(a), np.full(3, 0.082)], axis=1)
    faces = demo_mesh.closest_points(pos)
    g = Grasp(faces.position, faces.normal, "rim")
    lab = label_points(entry, demo_mesh.vertices)[0]
    assert (lab[demo_mesh.nearest_vertices(g.positions)] == 1).all()  # nearest vertex: lip
    demo = Demo("d", demo_mesh, [g], "cup", lab, ("wall", "lip"), part_rules=entry)
    fine = _sphere()  # any mesh: the new contacts are given as positions at vertices
    v = fine.nearest_vertices(np.array([[0.0, 0.05, 0.0], [0.05, 0, 0], [-0.05, 0, 0]]))
    new_entry = {"axis": [0.0, 0.0], "default": "wall", "rules": [{"part": "lip",
                                                                   "z_min": 0.04}]}
    new = Demo("n", fine, [], "cup", label_points(new_entry, fine.vertices)[0],
               ("wall", "lip"), part_rules=new_entry)
    adapted = SimpleNamespace(
        final_epsilon=0.05, initial_epsilon=0.05, rounds=0, evaluations=1, max_drift=0.0,
        in_region=(True, True, True), vertices=np.asarray(v), initial_vertices=np.asarray(v),
        positions=fine.vertices[v], label="rim")
    result = SimpleNamespace(success=True, attempts=(None,), grasp=adapted, demo_id="d")
    row = score(Case("cup", "real", demo, new, "rim", []), result, {"d": demo}, 0.01)
    assert row["part_accuracy"] == 1.0 and row["success"]
