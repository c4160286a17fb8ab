"""Work limits (issue 14): memory bounded by the input's size, not its geometry.

The memory tests run the attack in a child process under an address-space limit
(``RLIMIT_AS``), so a regression fails the test with a MemoryError in the child instead of taking
the test machine's memory. ``LIMIT_MB`` is well above what the bounded code needs (about 250 MB
resident, 800 MB of address space including the interpreter and libraries) and far below what
the unbounded code took (one-edge fan of 6,000 triangles: 3.4 GB for the descriptor; an OBJ face
of 8 million corners: 1 GB).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

import graspcore.adaptation as adaptation
import graspcore.descriptor as descriptor
import graspcore.features as features
from graspcore.constants import WORK
from graspcore.errors import GraspError, MeshError
from graspcore.mesh_io import load_mesh, mesh_from_arrays
from graspcore.mesh_scan import triangle_count
from graspcore.pipeline import refine_mesh, refined_faces_bound
from tests.reliability import attacks

ROOT = Path(__file__).resolve().parents[2]
LIMIT_MB = 800


def run_limited(code: str, limit_mb: int = LIMIT_MB, timeout: float = 300) -> dict:
    """Run ``code`` (which prints one JSON line last) in a child under RLIMIT_AS."""

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit_mb << 20, limit_mb << 20))

    prelude = ("import json, resource, sys\n"
               f"sys.path.insert(0, {str(ROOT)!r})\n")
    p = subprocess.run([sys.executable, "-c", prelude + code], capture_output=True, text=True,
                       timeout=timeout, preexec_fn=cap,
                       env=dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1",
                                OMP_NUM_THREADS="1"))
    assert p.returncode == 0, f"child failed under {limit_mb} MB:\n{p.stderr[-2000:]}"
    return json.loads(p.stdout.strip().splitlines()[-1])


PEAK = "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024"


def test_fan_descriptor_fits_the_memory_limit() -> None:
    out = run_limited(f"""
from tests.reliability import attacks
from graspcore.mesh_io import load_mesh
from graspcore.descriptor import compute_descriptor, SAMPLE_STEP
d = compute_descriptor(load_mesh(attacks.fan_ply(6000), "ply"))
print(json.dumps({{"step": d.sample_step, "base": SAMPLE_STEP, "rss": {PEAK}}}))
""")
    assert out["step"] > out["base"]  # the cap coarsened the lattice: 6,000 folds in a 6 cm box


def test_fan_adaptation_fits_the_memory_limit() -> None:
    out = run_limited(f"""
import numpy as np, trimesh
from tests.reliability import attacks
from graspcore.grasp import parse_grasp
from graspcore.mesh_io import load_mesh, mesh_from_arrays
from graspcore.pipeline import Candidate, adapt
cyl = trimesh.creation.cylinder(radius=0.03, height=0.05, sections=24)
cyl.apply_translation([0, 0, 0.025])
demo = mesh_from_arrays(cyl.vertices, cyl.faces)
g = parse_grasp({{"contacts": [{{"position": [0.03 * np.cos(a), 0.03 * np.sin(a), 0.025]}}
                               for a in (0.0, 2.1, 4.2)]}})
r = adapt(load_mesh(attacks.fan_ply(6000), "ply"), [Candidate(demo_id=1, mesh=demo, grasps=[g])])
print(json.dumps({{"attempts": len(r.attempts), "refined": r.refined_vertices, "rss": {PEAK}}}))
""")
    assert out["attempts"] == 1  # a result (good or not), not an exception or a MemoryError


@pytest.mark.parametrize("fmt", ["obj", "ply-ascii", "ply-binary", "off"])
def test_huge_polygon_is_refused_before_triangulating(fmt: str) -> None:
    make = {"obj": "attacks.ngon_obj(8_000_000), 'obj'",
            "ply-ascii": "attacks.ngon_ply(8_000_000), 'ply'",
            "ply-binary": "attacks.ngon_ply(8_000_000, binary=True), 'ply'",
            "off": "attacks.ngon_off(8_000_000), 'off'"}[fmt]
    out = run_limited(f"""
from tests.reliability import attacks
from graspcore.errors import GraspError, MeshError
from graspcore.mesh_io import load_mesh
try:
    load_mesh({make})
    out = {{"reason": None}}
except MeshError as exc:
    out = {{"reason": exc.reason, "message": str(exc)}}
print(json.dumps(out))
""")
    assert out["reason"] == "too_many_faces"
    assert "7999998 triangles" in out["message"] and "500000" in out["message"]


@pytest.mark.parametrize("corners", [3, 4, 7, 100])
def test_triangle_count_matches_the_parser(corners: int) -> None:
    for data, fmt in [(attacks.ngon_obj(corners), "obj"), (attacks.ngon_ply(corners), "ply"),
                      (attacks.ngon_ply(corners, binary=True), "ply"),
                      (attacks.ngon_off(corners), "off")]:
        assert triangle_count(data, fmt) == corners - 2
        assert load_mesh(data, fmt, max_faces=corners - 2).n_faces >= 1
        if corners > 3:
            with pytest.raises(MeshError, match=f"{corners - 2} triangles") as info:
                load_mesh(data, fmt, max_faces=corners - 3)
            assert info.value.reason == "too_many_faces"


def test_triangle_count_of_exported_meshes() -> None:
    box = trimesh.creation.box()
    for fmt in ("obj", "off", "ply", "glb"):
        data = box.export(file_type=fmt)
        assert triangle_count(data.encode() if isinstance(data, str) else data, fmt) == 12


def test_glb_instances_count() -> None:
    """A node reused by many parents places its mesh many times: the count includes that."""
    scene = trimesh.Scene()
    box = trimesh.creation.box()
    for k in range(5):
        scene.add_geometry(box, geom_name="box", node_name=f"n{k}",
                           transform=trimesh.transformations.translation_matrix([k, 0, 0]))
    data = scene.export(file_type="glb")
    assert triangle_count(data, "glb") == 60
    with pytest.raises(MeshError) as info:
        load_mesh(data, "glb", max_faces=59)
    assert info.value.reason == "too_many_faces"


def test_malformed_files_leave_the_count_to_the_parser() -> None:
    assert triangle_count(b"ply\nformat ascii 1.0\nelement face 3\nend_header\n", "ply") is None
    assert triangle_count(b"glTF\x02\x00\x00\x00", "glb") is None
    assert triangle_count(b"OFF\n", "off") == 0


# -- the caps keep ordinary results identical, and bound the rest -------------------------------
def test_chunked_rasterisation_equals_the_one_shot(monkeypatch: pytest.MonkeyPatch) -> None:
    tm = trimesh.creation.annulus(r_min=0.02, r_max=0.04, height=0.08, sections=24)
    mesh = mesh_from_arrays(tm.vertices, tm.faces)
    whole = descriptor.rasterise(mesh)
    monkeypatch.setattr(descriptor, "WORK", replace(WORK, sample_chunk=997))
    pieces = descriptor.rasterise(mesh)
    assert whole.samples == pieces.samples > 997 * 3
    assert np.array_equal(whole.occupied, pieces.occupied)
    assert np.allclose(whole.anchors, pieces.anchors, atol=1e-5)
    assert whole.sample_step == descriptor.SAMPLE_STEP


def test_sample_cap_coarsens_the_step_deterministically() -> None:
    v, f = attacks.fan_arrays(300)
    mesh = mesh_from_arrays(v, f)
    free = descriptor.rasterise(mesh, max_samples=10**9)
    cap = int(free.samples * 0.6)
    capped = descriptor.rasterise(mesh, max_samples=cap)
    assert free.samples > cap >= capped.samples
    assert free.sample_step < capped.sample_step <= 1.0 + 1e-9  # sqrt(2) steps, below a voxel
    assert free.sample_step == descriptor.SAMPLE_STEP
    again = descriptor.rasterise(mesh, max_samples=cap)
    assert np.array_equal(again.occupied, capped.occupied)
    # a step still below one voxel: nearly every voxel the surface crosses is still hit
    assert np.count_nonzero(capped.occupied) > 0.9 * np.count_nonzero(free.occupied)
    far = descriptor.rasterise(mesh, max_samples=cap // 16)
    assert far.samples <= cap // 16 and far.sample_step > capped.sample_step


def test_sample_count_is_exact() -> None:
    v, f = attacks.fan_arrays(40)
    assert descriptor.surface_sample_count(v * 500, f, 0.5) == len(
        descriptor.surface_samples(v * 500, f, 0.5))


def test_refinement_is_capped() -> None:
    mesh = mesh_from_arrays(*attacks.fan_arrays(1000))
    max_edge = 4 * 0.03 * mesh.rho
    assert refined_faces_bound(mesh, max_edge) > WORK.refine_added_faces
    out = refine_mesh(mesh, max_edge, max_added_faces=20_000)
    assert mesh.n_faces < out.n_faces <= mesh.n_faces + 20_000
    assert np.array_equal(out.vertices[: mesh.n_vertices], mesh.vertices)


def test_refined_faces_bound_is_an_upper_bound() -> None:
    tm = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=12)
    mesh = mesh_from_arrays(tm.vertices, tm.faces)
    max_edge = 0.005
    out = refine_mesh(mesh, max_edge)
    assert out.n_faces - mesh.n_faces <= refined_faces_bound(mesh, max_edge)


def test_hill_climb_moves_per_contact_are_capped(monkeypatch: pytest.MonkeyPatch) -> None:
    """Around the fan's shared edge every node neighbours every other: a round stays small."""
    mesh = mesh_from_arrays(*attacks.fan_arrays(2000))
    graph = adaptation.search_graph(mesh)
    hub = int(graph.owner[0])
    assert graph.indptr[hub + 1] - graph.indptr[hub] > 2 * WORK.search_options
    seen: list[int] = []
    real = adaptation.epsilon_l1_batch

    def spy(positions, *args, **kwargs):
        seen.append(len(positions))
        return real(positions, *args, **kwargs)

    monkeypatch.setattr(adaptation, "epsilon_l1_batch", spy)
    ring = [2, 2 + 667, 2 + 1334]
    out = adaptation.hill_climb(mesh, np.array([0, *ring[1:]]), graph=graph, max_rounds=2)
    assert max(seen) <= 3 * WORK.search_options
    assert out.evaluations <= 1 + 2 * 3 * WORK.search_options


def test_many_parts_are_refused_for_geodesics(monkeypatch: pytest.MonkeyPatch) -> None:
    mesh = load_mesh(attacks.disjoint_ply(60), "ply")
    monkeypatch.setattr(features, "WORK", replace(WORK, mesh_parts=50))
    with pytest.raises(MeshError, match="60 disconnected parts.*limit of 50") as info:
        features.compute_features(mesh, 20)
    assert info.value.reason == "too_complex"


# -- retrieval features: silhouettes and shape statistics (issue 14, full-size run) ------------
def test_folded_surface_silhouettes_are_refused_before_rasterising() -> None:
    """6,000 triangles sharing an edge: their silhouettes would test 226 million pixel centres
    (15 s and 900 MB before the count); now refused at once, naming the limit."""
    out = run_limited(f"""
from tests.reliability import attacks
from graspcore.errors import GraspError
from graspcore.mesh_io import load_mesh
from graspcore.rerank import compute_features
try:
    compute_features(load_mesh(attacks.fan_ply(6000), "ply"))
    out = {{"reason": None}}
except GraspError as exc:
    out = {{"reason": exc.reason, "message": str(exc)}}
out["rss"] = {PEAK}
print(json.dumps(out))
""", timeout=120)
    assert out["reason"] == "too_complex", out
    assert "WorkLimits.silhouette_tests" in out["message"]
    assert f"{WORK.silhouette_tests:,}" in out["message"] and "225,767,424" in out["message"]


def test_folded_surface_silhouettes_fit_the_memory_limit_when_allowed() -> None:
    """With the work cap lifted, 4,000 folds (150 million tests) rasterise in chunks within the
    limit (one shot, each (k, 64, 64) temporary was 130 MB and the peak about 700 MB)."""
    out = run_limited(f"""
from dataclasses import replace
import graspcore.silhouette as silhouette
from graspcore.constants import WORK
from graspcore.mesh_io import load_mesh
from tests.reliability import attacks
silhouette.WORK = replace(WORK, silhouette_tests=10**12)
s = silhouette.compute_silhouettes(load_mesh(attacks.fan_ply(4000), "ply"))
print(json.dumps({{"finite": bool((s.moments == s.moments).all()), "rss": {PEAK}}}))
""", limit_mb=600, timeout=300)
    assert out["finite"]


def test_silhouette_work_count_and_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    import graspcore.silhouette as silhouette

    tm = trimesh.creation.annulus(r_min=0.02, r_max=0.04, height=0.08, sections=24)
    mesh = mesh_from_arrays(tm.vertices, tm.faces)
    whole = silhouette.render_silhouettes(mesh)
    monkeypatch.setattr(silhouette, "WORK", replace(WORK, raster_chunk=5))
    assert np.array_equal(whole, silhouette.render_silhouettes(mesh))
    # the count is the tests made: one triangle whose box is 3 x 5 pixels tests an 8 x 8 block
    tri = np.array([[[0.2, 0.2], [2.9, 0.2], [0.2, 4.9]]])
    assert silhouette.raster_work(tri, 64) == 64
    assert silhouette.raster_work(np.array([[[0.1, 0.1], [0.2, 0.1], [0.1, 0.2]]]), 64) == 0
    monkeypatch.setattr(silhouette, "WORK", replace(WORK, silhouette_tests=1000))
    with pytest.raises(GraspError, match="silhouette_tests") as info:
        silhouette.render_silhouettes(mesh)
    assert info.value.reason == "too_complex"


def test_shape_statistics_of_cocircular_vertices_are_bounded() -> None:
    """24,000 cocircular vertices (a one-edge fan) took qhull's default hull 40 s on a quiet
    machine (superquadratic facet merging); the joggled hull takes well under a second."""
    out = run_limited(f"""
from tests.reliability import attacks
from graspcore.mesh_io import load_mesh
from graspcore.shape_stats import compute_shape_stats
s = compute_shape_stats(load_mesh(attacks.fan_ply(24000), "ply"))
print(json.dumps({{"shell": s.shell, "rss": {PEAK}}}))
""", timeout=20)
    assert np.isfinite(out["shell"])


def test_huge_obj_face_line_is_scanned_in_bounded_memory() -> None:
    """A 52 MB OBJ face line of 26 million corners: the pre-scan held it as one block (+400 MB
    of temporaries); in fixed chunks it adds almost nothing to the file itself."""
    out = run_limited(f"""
from tests.reliability import attacks
from graspcore.errors import GraspError, MeshError
from graspcore.mesh_io import load_mesh
data = attacks.ngon_obj(26_000_000)
before = {PEAK}
try:
    load_mesh(data, "obj", max_bytes=len(data))
    out = {{"reason": None}}
except MeshError as exc:
    out = {{"reason": exc.reason, "message": str(exc)}}
out["grew"] = {PEAK} - before
print(json.dumps(out))
""")
    assert out["reason"] == "too_many_faces"
    assert "25999998 triangles" in out["message"] and "500000" in out["message"]
    assert out["grew"] < 64, out


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64])
def test_chunked_obj_scan_carries_lines_over_chunk_ends(chunk: int) -> None:
    import graspcore.mesh_scan as mesh_scan

    data = (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 1 2\n# f 1 2 3 4\nf\tx y z w\n"
            b"ff 1 2 3 4\n  f 1 2 3 4\nf 1/1 2/2 3/3\r\nf")
    assert mesh_scan._obj(data, chunk) == 3 + 0 + 2 + 0 + 0 + 1 + 0
    assert mesh_scan._obj(data + b" 1 2 3 4", chunk) == 6 + 2
    assert mesh_scan._obj(b"", chunk) == 0
