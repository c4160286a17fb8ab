"""Part descriptors from the radius profile (graspcore.parts) and their use as a gate in adapt."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from graspcore.datasets import families
from graspcore.mesh_io import mesh_from_arrays
from graspcore.parts import body_profile, part_mask, profile_of
from graspcore.pipeline import AdaptParams, Candidate, adapt


def _parts(obj, positions: np.ndarray, mesh=None) -> list[str]:
    """Construction part of the vertex nearest each position (``mesh``: a copy of obj's
    vertex order, e.g. stretched)."""
    near = (mesh or obj.mesh()).nearest_vertices(positions)
    return [obj.part_names[obj.vertex_part[i]] for i in near]


def _names(obj, mask_row: np.ndarray) -> set[str]:
    return {obj.part_names[k] for k in np.unique(obj.vertex_part[mask_row])}


@pytest.fixture(scope="module")
def mugs():
    short = families.generate("mug")
    tall = families.generate("mug", params={"height": 0.11, "handle_reach": 0.04})
    return short, tall


def test_the_profile_sees_the_handle_and_not_an_oval_body() -> None:
    mug = families.generate("mug")
    m = mug.mesh()
    desc = body_profile(m).descriptor(m.vertices)
    handle = np.asarray([mug.part_names[k] == "handle" for k in mug.vertex_part])
    app = desc[:, 2] > 0.5
    # nearly all of the handle stands out of the body, nearly nothing else does
    assert app[handle].mean() > 0.8 and app[~handle].mean() < 0.02
    # an oval (1.4 : 1) cylinder off the origin has no appendage and a constant profile
    cyl = trimesh.creation.cylinder(radius=0.04, height=0.12, sections=64)
    v = cyl.vertices * [1.4, 1.0, 1.0] + [0.3, -0.2, 0.06]
    oval = mesh_from_arrays(v, cyl.faces)
    d = body_profile(oval).descriptor(oval.vertices)
    assert not (d[:, 2] > 0.5).any()
    assert np.ptp(d[:, 1]) < 0.05  # one body radius at every height


def test_a_cap_contact_matches_the_cap_and_not_the_body_of_a_stretched_bottle() -> None:
    obj = families.generate("bottle")
    v = obj.vertices.copy()
    v[:, 2] *= 1.3
    new = mesh_from_arrays(v, obj.faces)
    cap = next(g for g in families.demo_grasps(obj) if g.label == "cap")
    body = next(g for g in families.demo_grasps(obj) if g.label == "body")
    desc = profile_of(obj.mesh()).descriptor(cap.positions)
    # a cap is narrower than the body
    assert desc[:, 1].max() < profile_of(obj.mesh()).descriptor(body.positions)[:, 1].min()
    mask = part_mask(profile_of(new), new.vertices, desc)
    for row in mask:
        assert row.any() and "body" not in _names(obj, row)


def test_a_handle_grasp_stays_on_the_handle_of_a_taller_mug(mugs) -> None:
    short, tall = mugs
    cand = Candidate("mug", short.mesh(), families.demo_grasps(short),
                     vertex_parts=short.vertex_part, part_names=short.part_names)
    res = adapt(tall.mesh(), [cand], AdaptParams(labels=("handle",)))
    assert res.success and res.grasp is not None and all(res.grasp.in_region)
    assert _parts(tall, res.grasp.positions) == ["handle"] * len(res.grasp.positions)


def test_a_contact_no_vertex_matches_is_not_a_success() -> None:
    """A handle grasp transferred to a glass (no handle) cannot stay on a handle: the handle's
    contacts match no vertex, so they are outside their region and the grasp fails, where the
    region image alone (``part_check=False``) follows the correspondence onto the body."""
    mug = families.generate("mug")
    glass = families.generate("glass")
    cand = Candidate("mug", mug.mesh(), families.demo_grasps(mug))
    params = AdaptParams(labels=("handle",), fallback=False)
    res = adapt(glass.mesh(), [cand], params)
    assert not res.success and res.grasp is not None
    handle = profile_of(mug.mesh()).descriptor(
        next(g for g in cand.grasps if g.label == "handle").positions)[:, 2] > 0.5
    assert handle.any()
    assert not any(np.asarray(res.grasp.in_region)[handle])
    off = adapt(glass.mesh(), [cand], replace(params, part_check=False))
    assert off.grasp is not None and all(off.grasp.in_region)


def test_the_thesis_method_has_no_part_check() -> None:
    from graspcore.pipeline import method_params

    assert method_params(AdaptParams(method="thesis")).part_check is False
    assert AdaptParams().part_check is True
