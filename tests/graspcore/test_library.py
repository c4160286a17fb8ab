"""graspcore.library.adapt_meshes: the one-call API equals building the candidates by hand."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from graspcore.descriptor import compute_descriptor
from graspcore.errors import GraspError
from graspcore.grasp import parse_grasps
from graspcore.library import adapt_meshes, library_entries, prepare_demo, rank
from graspcore.mesh_io import load_mesh
from graspcore.pipeline import AdaptParams, Candidate, adapt

LIB = Path(__file__).resolve().parents[2] / "seed_data" / "library"
MUG, BOWL = LIB / "mug" / "mug_2007_00", LIB / "bowl" / "bowl_2007_00"
NEW = LIB / "mug" / "mug_2007_01.ply"


def _pair(stem: Path) -> tuple[Path, Path, str]:
    return stem.with_suffix(".ply"), stem.with_suffix(".grasp.json"), stem.name


def test_adapt_meshes_equals_the_hand_built_pipeline_call():
    result = adapt_meshes(NEW, [_pair(BOWL), _pair(MUG)], k=2, seed=0)
    assert result.success and result.demo_id == "mug_2007_00"
    # by hand: load, rank by descriptor distance, Candidate objects, pipeline.adapt
    new = load_mesh(NEW.read_bytes(), "ply")
    cands = []
    for stem in (BOWL, MUG):
        m = load_mesh(stem.with_suffix(".ply").read_bytes(), "ply")
        gs = [g.with_mesh_normals(m) for g in parse_grasps(
            __import__("json").loads(stem.with_suffix(".grasp.json").read_text()))]
        d = compute_descriptor(new).distance(compute_descriptor(m))
        cands.append(Candidate(stem.name, m, gs, distance=d, name=stem.name))
    cands.sort(key=lambda c: c.distance)
    by_hand = adapt(new, cands, AdaptParams(k=2, seed=0))
    assert by_hand.demo_id == result.demo_id
    assert by_hand.grasp.final_epsilon == pytest.approx(result.grasp.final_epsilon, rel=1e-9)


def test_a_library_folder_and_prepared_demos(tmp_path):
    for stem in (MUG, BOWL):
        (tmp_path / stem.parent.name).mkdir()
        for suffix in (".ply", ".grasp.json"):
            shutil.copy(stem.with_suffix(suffix),
                        tmp_path / stem.parent.name / (stem.name + suffix))
    names = [e[0] for e in library_entries(tmp_path)]
    assert names == ["bowl/bowl_2007_00", "mug/mug_2007_00"]
    folder = adapt_meshes(NEW, tmp_path, k=1)
    assert folder.success and folder.demo_id == "mug/mug_2007_00"
    demo = prepare_demo(*_pair(MUG))
    assert demo.features is not None and len(demo.grasps) >= 1
    ranked = rank(load_mesh(NEW.read_bytes(), "ply"), [prepare_demo(*_pair(BOWL)), demo])
    assert [c.demo_id for c in ranked] == ["mug_2007_00", "bowl_2007_00"]
    assert ranked[0].features is demo.features
    assert adapt_meshes(NEW, [demo], k=1).success


def test_bad_inputs_are_grasp_errors(tmp_path):
    with pytest.raises(GraspError):
        adapt_meshes(tmp_path / "none.ply", [_pair(MUG)])
    with pytest.raises(GraspError):
        adapt_meshes(NEW, tmp_path)  # an empty folder
    with pytest.raises(GraspError):
        adapt_meshes(NEW, [(MUG.with_suffix(".ply"), {"contacts": []}, "x")])
    with pytest.raises(GraspError):
        adapt_meshes(NEW, [_pair(MUG)], k=0)
