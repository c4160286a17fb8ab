"""Tests of the parametric object families and their ground-truth correspondences."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspcore.datasets import families as F
from graspcore.grasp import parse_grasps
from graspcore.mesh_io import export_mesh, load_mesh, mesh_from_arrays
from graspcore.quality import evaluate_grasp

LIBRARY = Path(__file__).resolve().parents[2] / "seed_data" / "library"

HEIGHT_PARAM = {"mug": "height", "glass": "height", "cup": "height", "bowl": "height",
                "bottle": "height", "flask": "height", "chess_piece": "height",
                "hat": "crown_height", "tiki_glass": "height"}
REQUIRED_PARTS = {
    "mug": {"body", "rim", "handle"}, "glass": {"body", "rim"}, "cup": {"body", "rim"},
    "bowl": {"body", "rim"}, "bottle": {"body", "shoulder", "neck", "cap"},
    "flask": {"body", "neck"}, "coffee_pot": {"body", "spout", "handle", "knob"},
    "chess_piece": {"base", "stem", "head"}, "hat": {"crown", "brim"},
    "tiki_glass": {"body", "rim"},
}
PRIMARY_GRASP = {"mug": "handle", "glass": "rim", "cup": "rim", "bowl": "rim", "bottle": "body",
                 "flask": "neck", "coffee_pot": "handle", "chess_piece": "head", "hat": "brim",
                 "tiki_glass": "rim"}


def test_required_categories_exist():
    assert set(REQUIRED_PARTS) <= set(F.CATEGORIES)


@pytest.mark.parametrize("category", F.CATEGORIES)
def test_default_object_is_a_valid_watertight_mesh(category):
    obj = F.generate(category)
    mesh = mesh_from_arrays(obj.vertices, obj.faces)
    assert mesh.n_vertices == len(obj.vertices)  # cleaning merged or dropped nothing
    assert mesh.n_faces == len(obj.faces)
    np.testing.assert_array_equal(mesh.vertices, obj.vertices)
    assert mesh.watertight and obj.watertight
    assert mesh.volume > 0
    # our own winding is already outward: cleaning leaves the faces as they are
    np.testing.assert_array_equal(mesh.faces, obj.faces)
    assert obj.vertices[:, 2].min() == 0.0
    assert 1000 <= len(obj.faces) <= 6000
    assert REQUIRED_PARTS[category] <= set(obj.part_names)
    assert set(np.unique(obj.vertex_part)) == set(range(len(obj.part_names)))
    assert set(np.unique(obj.face_part)) == set(range(len(obj.part_names)))
    assert ((obj.vertex_uv >= 0) & (obj.vertex_uv <= 1)).all()
    if category in HEIGHT_PARAM:
        height = obj.params[HEIGHT_PARAM[category]]
        # the parametric surface reaches exactly the height; the mesh up to its chord error
        v = np.linspace(0, 1, 4001)
        top = max(obj.surface_point(np.full(len(v), k), np.stack([0 * v, v], 1))[:, 2].max()
                  for k in range(len(obj.part_names)))
        assert top == pytest.approx(height, abs=1e-9)
        assert height - 1e-3 * height < obj.vertices[:, 2].max() <= height + 1e-12


@pytest.mark.parametrize("category", F.CATEGORIES)
def test_surface_point_reproduces_every_vertex(category):
    for obj in [F.generate(category, resolution=0.6), *F.family_instances(category, 2, seed=3)]:
        pts = obj.surface_point(obj.vertex_part, obj.vertex_uv)
        np.testing.assert_allclose(pts, obj.vertices, rtol=0, atol=1e-12)


def _profile_crossings(poly: np.ndarray) -> int:
    """Proper crossings between non-adjacent edges of a closed polygon (k, 2)."""
    a, b = poly, np.roll(poly, -1, axis=0)

    def orient(p, q, r):
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))

    k, count = len(a), 0
    for i in range(k):
        j = np.arange(i + 2, k)
        j = j[j != (i - 1) % k]
        o1, o2 = orient(a[i], b[i], a[j]), orient(a[i], b[i], b[j])
        o3, o4 = orient(a[j], b[j], a[i]), orient(a[j], b[j], b[i])
        count += int(((o1 * o2 < 0) & (o3 * o4 < 0)).sum())
    return count


@pytest.mark.parametrize("category", F.CATEGORIES)
def test_family_profiles_do_not_cross_themselves(category):
    """Inner walls stay inside outer walls over the whole parameter range."""
    objs = F.family_instances(category, 8, seed=11, resolution=0.7)
    lo = {k: s.low for k, s in F.param_specs(category).items()}
    hi = {k: s.high for k, s in F.param_specs(category).items()}
    for params in (lo, hi):
        objs.append(F.generate(category, params=params, resolution=0.7))
    for obj in objs:
        # each closed surface starts with its pole at (u, v) = (0, 0), which no ring has; the
        # u = 0 vertices of the first (revolved) surface, in ring order, trace its profile
        starts = np.flatnonzero((obj.vertex_uv == 0).all(axis=1))
        end = starts[1] if len(starts) > 1 else len(obj.vertices)
        sel = np.flatnonzero(obj.vertex_uv[:end, 0] == 0)
        poly = obj.vertices[sel][:, [0, 2]]
        assert len(poly) > 20
        assert _profile_crossings(poly) == 0, obj.name
        assert obj.mesh().watertight


def test_mug_handle_end_caps_are_buried_in_the_wall():
    for obj in F.family_instances("mug", 4, seed=5):
        body = obj.vertex_part != obj.part_index("handle")
        idx = np.flatnonzero(body)
        remap = np.full(len(obj.vertices), -1)
        remap[idx] = np.arange(len(idx))
        faces = remap[obj.faces[body[obj.faces].all(axis=1)]]
        wall = trimesh.Trimesh(obj.vertices[idx], faces, process=False)
        handle = obj.part_vertices("handle")
        v = obj.vertex_uv[handle, 1]
        caps = handle[(v < 0.1) | (v > 0.9)]  # the end caps take v in [0, 0.1] and [0.9, 1]
        assert wall.contains(obj.vertices[caps]).all(), obj.name
        mid = handle[(v > 0.3) & (v < 0.7)]
        assert not wall.contains(obj.vertices[mid]).any()


@pytest.mark.parametrize("category", F.CATEGORIES)
def test_true_image_between_resolutions_is_the_same_point(category):
    src = F.family_instances(category, 1, seed=2, resolution=1.0)[0]
    dst = F.generate(category, params=src.params, resolution=1.7)
    assert len(dst.faces) > len(src.faces)
    q = np.arange(0, len(src.vertices), 7)
    img = F.true_image(src, q, dst)
    np.testing.assert_allclose(img, src.vertices[q], atol=1e-12)  # same surface, same point
    # and the point lies on the re-meshed surface up to the tessellation's chord error
    cp = dst.mesh().closest_points(img)
    assert cp.distance.max() < 0.01 * dst.mesh().rho
    assert np.median(cp.distance) < 1e-3 * dst.mesh().rho


@pytest.mark.parametrize("category", F.CATEGORIES)
def test_true_image_between_family_members_lands_on_the_same_part(category):
    a, b = F.family_instances(category, 2, seed=4)
    q = np.arange(len(a.vertices))
    img = F.true_image(a, q, b)
    cp = b.mesh().closest_points(img)
    assert cp.distance.max() < 0.01 * b.mesh().rho
    same_part = b.face_part[cp.face] == a.vertex_part[q]
    assert same_part.mean() > 0.9
    # differently shaped members really are different
    assert np.linalg.norm(img - a.vertices, axis=1).max() > 1e-3


def test_true_image_refuses_other_families():
    with pytest.raises(ValueError, match="one family"):
        F.true_image(F.generate("mug"), [0], F.generate("glass"))
    with pytest.raises(ValueError, match="src_vertices"):
        F.true_image(F.generate("mug"), [10**6], F.generate("mug"))


@pytest.mark.parametrize("category", ["mug", "bottle", "hat"])
def test_generation_is_deterministic(category):
    a, b = F.generate(category, seed=9), F.generate(category, seed=9)
    assert export_mesh(a.mesh(), "ply") == export_mesh(b.mesh(), "ply")
    np.testing.assert_array_equal(a.vertex_uv, b.vertex_uv)
    fa, fb = F.family_instances(category, 3, seed=1), F.family_instances(category, 3, seed=1)
    assert [o.params for o in fa] == [o.params for o in fb]
    assert fa[0].params != fa[1].params
    assert F.family_instances(category, 1, seed=2)[0].params != fa[0].params


@pytest.mark.parametrize("category", F.CATEGORIES)
def test_family_parameters_vary_within_their_ranges(category):
    specs = F.param_specs(category)
    objs = F.family_instances(category, 5, seed=0, resolution=0.5)
    for name, spec in specs.items():
        values = [o.params[name] for o in objs]
        assert all(spec.low <= x <= spec.high for x in values)
        assert len(set(values)) == 5
    assert F.generate(category).params == {k: s.default for k, s in specs.items()}


def test_resolution_scales_the_tessellation():
    counts = [len(F.generate("mug", resolution=r).faces) for r in (0.5, 1.0, 2.0)]
    assert counts[0] < counts[1] < counts[2]
    assert 3.0 < counts[2] / counts[1] < 5.0  # both directions scale: about resolution squared


def test_bad_arguments_name_the_parameter():
    with pytest.raises(ValueError, match="category"):
        F.generate("teapot")
    with pytest.raises(ValueError, match="wingspan"):
        F.generate("mug", params={"wingspan": 1.0})
    with pytest.raises(ValueError, match="handle_reach"):
        F.generate("mug", params={"handle_reach": 0.5})
    with pytest.raises(ValueError, match="resolution"):
        F.generate("mug", resolution=0)
    with pytest.raises(ValueError, match="seed"):
        F.generate("mug", seed=-1)
    with pytest.raises(ValueError, match="part"):
        F.generate("glass").part_index("handle")


@pytest.mark.parametrize("category", F.CATEGORIES)
def test_demo_grasps_are_force_closure_on_their_part(category):
    for obj in [F.generate(category), *F.family_instances(category, 2, seed=6)]:
        grasps = F.demo_grasps(obj)
        labels = [g.label for g in grasps]
        assert PRIMARY_GRASP[category] in labels, obj.name
        mesh = obj.mesh()
        for g in grasps:
            q = evaluate_grasp(mesh, g.positions, g.normals, linf=False)
            assert q.force_closure and q.epsilon_l1 > 0.01, (obj.name, g.label)
            assert g.n_contacts >= 3
            idx = mesh.nearest_vertices(g.positions)
            np.testing.assert_allclose(mesh.vertices[idx], g.positions, atol=1e-12)
            np.testing.assert_allclose(mesh.vertex_normals[idx], g.normals, atol=1e-12)
            parts = {obj.part_names[k] for k in obj.vertex_part[idx]}
            if g.label == "rim":  # a top grasp at the rim: on it, or just under it either side
                assert parts <= {"rim", "body", "inside"}
                top = obj.vertices[:, 2].max()
                assert (g.positions[:, 2] > top - max(0.015, 0.15 * top)).all()
            else:
                assert parts == {g.label}


def test_demo_grasp_report_covers_dropped_grasp_types():
    obj = F.generate("coffee_pot")
    report = dict(F.demo_grasp_report(obj))
    kept = {g.label for g in F.demo_grasps(obj, min_epsilon=0.05)}
    assert kept == {label for label, eps in report.items() if eps > 0.05}
    assert kept < set(report)


def _library_items() -> list[tuple[Path, Path]]:
    return sorted((p, p.with_name(p.name[: -len(".ply")] + ".grasp.json"))
                  for p in LIBRARY.glob("*/*.ply"))


def test_seed_library_is_complete():
    items = _library_items()
    assert len(items) >= 24
    assert len({p.parent.name for p, _ in items}) >= 8
    for _, grasp_file in items:
        assert grasp_file.exists(), grasp_file
    total = sum(p.stat().st_size + g.stat().st_size for p, g in items)
    assert total < 3_000_000


@pytest.mark.parametrize("ply", [p for p, _ in _library_items()], ids=lambda p: p.stem)
def test_seed_library_files_load_and_grasps_are_force_closure(ply):
    mesh = load_mesh(ply.read_bytes(), "ply")
    assert mesh.watertight
    grasps = parse_grasps(json.loads(ply.with_name(ply.stem + ".grasp.json").read_text()))
    assert grasps
    for g in grasps:
        assert g.label
        q = evaluate_grasp(mesh, g.positions, g.normals, linf=False)
        assert q.epsilon_l1 > 0.01, g.label
