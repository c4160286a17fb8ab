"""upright="auto" through pipeline.adapt: a generated mug under random SO(3) rotations gets its
handle grasp back in the upload's own frame, on the upload's handle."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graspcore.datasets.families import demo_grasps, family_instances, generate
from graspcore.errors import GraspSpecError
from graspcore.pipeline import AdaptParams, Candidate, adapt
from graspcore.upright import UPRIGHT_MODES, auto_upright, stand_upright

FAST = AdaptParams(demo_samples=40, new_samples=110, upright="auto", k=1)


@pytest.fixture(scope="module")
def pair():
    demo = generate("mug")
    new = family_instances("mug", 1, seed=3)[0]
    handle = [g for g in demo_grasps(demo) if g.label == "handle"]
    assert handle, "the generated mug has a handle grasp"
    return demo, new, handle[0]


def _rigid(rotation: np.ndarray, shift=(0.4, -0.1, 0.7)) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = shift
    return t


@pytest.mark.parametrize("seed", [11, 29])
def test_auto_recovers_a_random_rotation_and_answers_in_the_upload_frame(pair, seed) -> None:
    demo, new, handle = pair
    r0 = Rotation.random(random_state=np.random.default_rng(seed)).as_matrix()
    t0 = _rigid(r0)
    upload = new.mesh().transformed(t0)
    res = adapt(upload, [Candidate("mug", demo.mesh(), [handle])], FAST)
    assert res.success, [a.reason for a in res.attempts]
    assert res.alignment is not None
    # the alignment undid the rotation's tilt: the upload's up axis goes back to +z
    up_in_upload = r0 @ np.array([0.0, 0.0, 1.0])
    turned_up = np.asarray(res.upright_transform)[:3, :3] @ up_in_upload
    assert np.degrees(np.arccos(np.clip(turned_up[2], -1, 1))) < 10
    # the grasp is on the upload's surface, in its frame, and on its handle
    g = res.grasp
    assert (upload.closest_points(g.positions).distance < 1e-7).all()
    back = np.linalg.inv(t0)
    in_new = g.positions @ back[:3, :3].T + back[:3, 3]
    part = new.vertex_part[new.mesh().nearest_vertices(in_new)]
    assert (part == new.part_index("handle")).all()
    j = res.to_json()
    assert j["alignment"]["confidence"] == res.alignment.confidence
    assert np.allclose(j["alignment"]["rotation"], res.alignment.rotation)


def test_auto_leaves_an_upright_mesh_alone_and_as_is_stays_the_default(pair) -> None:
    demo, new, handle = pair
    mesh, t, a = auto_upright(new.mesh(), demo.mesh())
    assert mesh is new.mesh() or np.allclose(t, np.eye(4))
    assert a.tilt_deg < 5
    assert AdaptParams().upright == "as_is"
    assert "auto" in UPRIGHT_MODES


def test_auto_needs_a_reference(pair) -> None:
    _, new, _ = pair
    with pytest.raises(GraspSpecError, match="reference"):
        stand_upright(new.mesh(), "auto")


def test_as_is_result_json_has_no_alignment(pair) -> None:
    demo, new, handle = pair
    res = adapt(new.mesh(), [Candidate("mug", demo.mesh(), [handle])],
                AdaptParams(demo_samples=40, new_samples=110, k=1))
    assert res.alignment is None and res.to_json()["alignment"] is None


@pytest.mark.parametrize(("factor", "unit"), [(100.0, "cm"), (1000.0, "mm")])
def test_units_auto_adapts_in_the_upload_units(pair, factor, unit) -> None:
    demo, new, handle = pair
    upload = new.mesh().transformed(np.diag([factor, factor, factor, 1.0]))
    res = adapt(upload, [Candidate("mug", demo.mesh(), [handle])],
                AdaptParams(demo_samples=40, new_samples=110, k=1, units="auto"))
    assert res.success and res.units is not None and res.units.unit == unit
    assert any(unit_name in w for w in res.warnings
               for unit_name in ("centimetres", "millimetres"))
    # the grasp is on the upload's surface, in its units, with unit normals
    assert (upload.closest_points(res.grasp.positions).distance < 1e-6 * factor).all()
    np.testing.assert_allclose(np.linalg.norm(res.grasp.normals, axis=1), 1.0)
    # ... and, read in metres, on the new mug's handle (scaling there and back is not exact in
    # floating point, so the part is compared, not the positions of a metre run)
    part = new.vertex_part[new.mesh().nearest_vertices(res.grasp.positions / factor)]
    assert (part == new.part_index("handle")).all()
    np.testing.assert_allclose(np.asarray(res.upright_transform)[:3, :3],
                               np.eye(3) / factor, rtol=1e-12)


def _fake_alignment(rotation: np.ndarray, confidence: float,
                    up_confidence: float | None = None):
    from graspcore.alignment import Alignment

    t = np.eye(4)
    t[:3, :3] = rotation
    up_confidence = confidence if up_confidence is None else up_confidence
    return Alignment(rotation=rotation, transform=t, to_reference=t, score=0.1, floor=0.05,
                     runner_up=0.1 / max(1 - confidence, 1e-9), confidence=confidence,
                     symmetric=False, equivalent=rotation[None], candidates=1, seconds=0.01,
                     up_runner_up=0.1 / max(1 - up_confidence, 1e-9),
                     up_confidence=up_confidence)


def test_consensus_outvotes_an_ambiguous_first_alignment(pair, monkeypatch) -> None:
    """The first candidate's alignment (upside down, confidence 0.01) is outvoted by two
    confident ones that agree on the up axis; a confident first alignment asks no one else."""
    import graspcore.upright as up

    _, new, _ = pair
    flip = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    yaw = Rotation.from_euler("z", 70, degrees=True).as_matrix()
    tilt = Rotation.from_euler("y", 8, degrees=True).as_matrix()  # within the agreement angle
    refs = [new.mesh().transformed(np.eye(4)) for _ in range(3)]  # three distinct meshes
    given = {id(refs[0]): _fake_alignment(flip, 0.01), id(refs[1]): _fake_alignment(yaw, 0.4),
             id(refs[2]): _fake_alignment(yaw @ tilt, 0.3)}
    calls: list[int] = []

    def fake_align(mesh, reference, params=None):
        calls.append(id(reference))
        return given[id(reference)]

    monkeypatch.setattr(up, "align", fake_align)
    _, transform, a = up.consensus_upright(new.mesh(), refs)
    assert a.reference == 1 and a.consulted == 3 and len(calls) == 3
    assert np.allclose(transform[:3, :3], yaw)
    assert a.tilt_deg < 1e-6  # the two agreeing alignments keep +z up; the flip lost
    calls.clear()
    _, _, a = up.consensus_upright(new.mesh(), refs, consult_below=0.0)  # never consult
    assert a.reference == 0 and a.tilt_deg > 179 and len(calls) == 1
    calls.clear()
    given[id(refs[0])] = _fake_alignment(flip, 0.5)  # confident: the first answers alone
    _, _, a = up.consensus_upright(new.mesh(), refs)
    assert a.reference == 0 and len(calls) == 1
    # two ambiguous voters for the flip do not outvote one confident one against it
    given[id(refs[0])] = _fake_alignment(flip, 0.01)
    given[id(refs[1])] = _fake_alignment(flip @ yaw, 0.02)
    given[id(refs[2])] = _fake_alignment(yaw, 0.3)
    _, _, a = up.consensus_upright(new.mesh(), refs)
    assert a.reference == 2 and a.tilt_deg < 1e-6


def test_consensus_consults_on_the_up_axis_confidence(pair, monkeypatch) -> None:
    """An alignment sure of its up axis but not of its yaw (a mug's handle direction:
    confidence 0.05, up_confidence 0.6) asks no one else by default; with
    ``consult_on="rotation"`` (the previous rule) it consults."""
    import graspcore.upright as up
    from graspcore.alignment import AlignParams

    _, new, _ = pair
    yaw = Rotation.from_euler("z", 70, degrees=True).as_matrix()
    refs = [new.mesh().transformed(np.eye(4)) for _ in range(2)]
    given = {id(refs[0]): _fake_alignment(np.eye(3), 0.05, up_confidence=0.6),
             id(refs[1]): _fake_alignment(yaw, 0.4)}
    calls: list[int] = []

    def fake_align(mesh, reference, params=None):
        calls.append(id(reference))
        return given[id(reference)]

    monkeypatch.setattr(up, "align", fake_align)
    _, _, a = up.consensus_upright(new.mesh(), refs)
    assert a.reference == 0 and a.consulted == 1 and len(calls) == 1
    calls.clear()
    _, _, a = up.consensus_upright(new.mesh(), refs, AlignParams(consult_on="rotation"))
    assert a.consulted == 2 and len(calls) == 2
    assert a.reference == 0  # both keep +z up: equal support, the first candidate's wins


def test_alignment_warning_tells_the_up_axis_from_the_turn_about_it() -> None:
    """A mug sure of its up axis but not of its handle's direction (confidence 0.02, up
    confidence 0.6) is not warned to be upside down; a doubtful up axis is, with its own
    figure; a confident alignment is not warned at all."""
    from graspcore.upright import LOW_ALIGNMENT_CONFIDENCE, alignment_warning

    yaw_only = alignment_warning(_fake_alignment(np.eye(3), 0.02, up_confidence=0.6))
    assert yaw_only is not None
    assert "upside down" not in yaw_only and "check the pose" not in yaw_only
    assert "up confidence 0.600" in yaw_only and "confidence 0.020" in yaw_only
    flip = alignment_warning(_fake_alignment(np.eye(3), 0.01, up_confidence=0.03))
    assert flip is not None
    assert "up axis 0.030" in flip and "upside down" in flip and "upright=as_is" in flip
    assert alignment_warning(_fake_alignment(np.eye(3), 0.3, up_confidence=0.6)) is None
    edge = LOW_ALIGNMENT_CONFIDENCE
    assert alignment_warning(_fake_alignment(np.eye(3), edge, up_confidence=edge)) is None
    assert alignment_warning(_fake_alignment(np.eye(3), edge, up_confidence=0.99 * edge)) \
        is not None


def test_pipeline_warning_uses_the_up_axis_confidence(pair, monkeypatch) -> None:
    """The pipeline's ``upright=auto`` warning is :func:`alignment_warning`'s: a yaw-only doubt
    does not tell the caller the mug may be upside down."""
    import graspcore.upright as up

    demo, new, handle = pair
    monkeypatch.setattr(up, "align",
                        lambda mesh, reference, params=None: _fake_alignment(
                            np.eye(3), 0.02, up_confidence=0.6))
    res = adapt(new.mesh(), [Candidate("mug", demo.mesh(), [handle])], FAST)
    said = [w for w in res.warnings if w.startswith("upright=auto")]
    assert len(said) == 1 and "turn about it" in said[0] and "upside down" not in said[0]
