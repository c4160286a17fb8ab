"""A user's own parallel-jaw gripper from an MJCF file (issue #15: "bring your own gripper").

The file is compiled by MuJoCo and reduced to a :class:`~graspcore.grippers.parallel_jaw.
ParallelJawGripper` (palm box + two finger boxes, the geometry every parallel-jaw solve and
check in :mod:`graspcore.grippers.solve` uses), so it works with :func:`~graspcore.grippers.
solve.solve`, :func:`~graspcore.grippers.solve.close_gripper` and the exports unchanged.

What the file must contain (the convention, checked; anything else is a
:class:`~graspcore.errors.GraspSpecError` with ``reason="unsupported_gripper"``):

* two **sites** named ``pad_left`` and ``pad_right`` at the centres of the pads' contact
  surfaces; their size gives the pad's extent (a box site's half sizes, a sphere's radius);
* exactly one **actuator**, whose transmission is a joint (hinge or slide) with a range
  (``limited``, or the actuator's ``ctrlrange``): the closing. Other joints may follow it
  through ``<equality><joint polycoef=...>`` (mimic joints); joints neither actuated nor coupled
  stay at ``qpos0``;
* collision geoms (``contype`` or ``conaffinity`` non-zero; all geoms when none are): those on
  bodies moved by a joint are the fingers, the others (outside the world body) the palm.

How it is reduced: the actuated joint is swept over its range in :data:`SWEEP` steps with
MuJoCo's forward kinematics (``mj_kinematics``; coupled joints set from their polynomials).
The pads must close in parallel: along one line (the closing axis ``x``, from the left pad to
the right), staying within :data:`PARALLEL_TOL` of it across it; the stroke is the range of the
pads' distance. The grasp frame (:mod:`graspcore.grippers.frames`) is taken at the open
configuration: origin midway between the pads, ``x`` the closing axis, ``z`` from the palm
geoms' centre towards that origin (square to ``x``). The palm box bounds the palm geoms'
bounding boxes (centred on the closing line, as the parametric model's palm is); the finger
thickness is the fingers' largest extent behind the pad surfaces; the finger length runs from
the palm face to the top of the pads; the pad friction is the finger geoms' median sliding
friction; the force the actuator's ``forcerange`` (100 N when unlimited).

Scope, honestly: parallel-jaw grippers only (a multi-finger MJCF hand is not reduced to the
three-finger model); the collision geometry is bounding boxes of the MJCF's geoms, not the geoms
themselves (conservative for fingers that stay within their boxes; a finger reaching past the
pad top is reported in :attr:`MjcfGripper.notes`, its extra length is not modelled); tendon and
connect/weld couplings are not evaluated. Files with ``<include>``, asset files (meshes,
textures, height fields), plugins or a DOCTYPE are refused: a gripper description read from an
upload must not read the server's files, and its geoms here are primitives.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graspcore.errors import GraspSpecError
from graspcore.grippers.parallel_jaw import ParallelJawGripper
from graspcore.typed import FloatArray

MAX_MJCF_BYTES = 256 * 1024
"""Largest MJCF file accepted (a gripper made of primitives is a few kB)."""

SWEEP = 21
"""Configurations of the actuated joint evaluated across its range."""

PARALLEL_TOL = 2e-3
"""How far (m) the pads may leave the closing line across it over the stroke."""

_FORBIDDEN = ("include", "mesh", "hfield", "texture", "skin", "plugin", "extension", "model")
"""Elements that read files or load code (``model`` is MJCF's attach-a-file)."""


def _error(message: str) -> GraspSpecError:
    return GraspSpecError(f"gripper MJCF: {message}", reason="unsupported_gripper")


@dataclass(frozen=True)
class MjcfGripper:
    """A parallel-jaw gripper derived from an MJCF file.

    Attributes
    ----------
    gripper : ParallelJawGripper
        The reduced model the solvers use (its name ``"mjcf:<model name>"``).
    joint, actuator : str
        The actuated joint and its actuator (MJCF names, or ``"#<id>"``).
    widths : (SWEEP,) float64
        Distance between the pad sites over the joint's range, low to high end.
    notes : tuple of str
        What the reduction left out (see the module docstring).
    """

    gripper: ParallelJawGripper
    joint: str
    actuator: str
    widths: FloatArray
    notes: tuple[str, ...] = field(default=())

    def to_json(self) -> dict[str, object]:
        g = self.gripper
        return {"name": g.name, "stroke": [g.stroke_min, g.stroke_max],
                "finger_length": g.finger_length, "finger_thickness": g.finger_thickness,
                "pad_width": g.pad_width, "pad_height": g.pad_height,
                "palm_size": list(g.palm_size), "max_force": g.max_force,
                "pad_friction": g.pad_friction, "joint": self.joint,
                "actuator": self.actuator, "notes": list(self.notes)}


def check_mjcf_text(data: bytes | str) -> str:
    """The MJCF text when it passes the checks before compiling (size, XML, no file access)."""
    raw = data.encode() if isinstance(data, str) else bytes(data)
    if len(raw) > MAX_MJCF_BYTES:
        raise _error(f"{len(raw)} bytes; at most {MAX_MJCF_BYTES} accepted")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise _error("not UTF-8 text") from None
    if "<!DOCTYPE" in text.upper() or "<!ENTITY" in text.upper():
        raise _error("a DOCTYPE or entity declaration is not accepted")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise _error(f"not XML: {exc}") from None
    if root.tag != "mujoco":
        raise _error(f"the root element is <{root.tag}>, not <mujoco>")
    for el in root.iter():
        if el.tag in _FORBIDDEN:
            raise _error(f"<{el.tag}> is not accepted (no file access; primitive geoms only)")
        if "file" in el.attrib or "meshdir" in el.attrib or "texturedir" in el.attrib:
            raise _error(f"<{el.tag}> reads a file ({', '.join(sorted(el.attrib))}); "
                         "not accepted")
    return text


def load_mjcf_gripper(source: bytes | str | Path) -> MjcfGripper:
    """The parallel-jaw gripper an MJCF file describes (see the module docstring).

    Parameters
    ----------
    source : bytes, str or Path
        The file's content (bytes or str) or its path.

    Raises
    ------
    GraspSpecError
        ``reason="unsupported_gripper"``: too large, not MJCF, refused elements, MuJoCo's
        compile error, or a model that breaks the convention.
    """
    if isinstance(source, Path):
        try:
            size = source.stat().st_size
        except OSError as exc:
            raise _error(f"cannot read {source}: {exc.strerror}") from None
        if size > MAX_MJCF_BYTES:
            raise _error(f"{size} bytes; at most {MAX_MJCF_BYTES} accepted")
        source = source.read_bytes()
    text = check_mjcf_text(source)
    try:
        import mujoco
    except ImportError:  # pragma: no cover - mujoco is a dependency
        raise GraspSpecError("MuJoCo is not installed", reason="simulation_unavailable") from None
    try:
        model = mujoco.MjModel.from_xml_string(text)
    except ValueError as exc:  # MuJoCo's compile errors
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else "compile error"
        raise _error(f"MuJoCo rejects it: {first}") from None
    name = ET.fromstring(text).get("model") or "gripper"
    return _reduce(mujoco, model, name[:64])


def _name(mujoco: object, model: object, kind: object, i: int) -> str:
    return mujoco.mj_id2name(model, kind, i) or f"#{i}"  # type: ignore[attr-defined]


def _reduce(mujoco, model, model_name: str) -> MjcfGripper:  # noqa: ANN001 - mujoco, MjModel
    obj = mujoco.mjtObj
    sites = [mujoco.mj_name2id(model, obj.mjOBJ_SITE, s) for s in ("pad_left", "pad_right")]
    for s, i in zip(("pad_left", "pad_right"), sites, strict=True):
        if i < 0:
            raise _error(f"no site named {s!r} (the pads' contact centres)")
    if model.nu != 1:
        raise _error(f"{model.nu} actuators; exactly one (the closing) is needed")
    if int(model.actuator_trntype[0]) != int(mujoco.mjtTrn.mjTRN_JOINT):
        raise _error("the actuator must drive a joint (tendon and site transmissions are not "
                     "evaluated)")
    joint = int(model.actuator_trnid[0, 0])
    if int(model.jnt_type[joint]) not in (int(mujoco.mjtJoint.mjJNT_SLIDE),
                                         int(mujoco.mjtJoint.mjJNT_HINGE)):
        raise _error("the actuated joint must be a hinge or a slide")
    if model.jnt_limited[joint]:
        lo, hi = (float(v) for v in model.jnt_range[joint])
    elif model.actuator_ctrllimited[0]:
        lo, hi = (float(v) for v in model.actuator_ctrlrange[0])
    else:
        raise _error("the actuated joint has no range (limited joint or ctrlrange needed)")
    if not hi > lo:
        raise _error("the actuated joint's range is empty")
    couplings = []  # (qpos address of the follower, of the leader, polycoef)
    for e in range(model.neq):
        if int(model.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT):
            j1, j2 = int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
            if j2 >= 0:
                couplings.append((model.jnt_qposadr[j1], model.jnt_qposadr[j2],
                                  np.asarray(model.eq_data[e, :5], dtype=np.float64)))
    data = mujoco.MjData(model)
    adr = model.jnt_qposadr[joint]
    pos = np.zeros((SWEEP, 2, 3))
    for k, q in enumerate(np.linspace(lo, hi, SWEEP)):
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        for _ in range(3):  # chains of mimic joints settle in a few passes
            for follower, leader, c in couplings:
                d = data.qpos[leader] - model.qpos0[leader]
                data.qpos[follower] = model.qpos0[follower] + c @ d ** np.arange(5)
        mujoco.mj_kinematics(model, data)
        pos[k] = data.site_xpos[sites]
    gap = pos[:, 1] - pos[:, 0]
    widths = np.linalg.norm(gap, axis=1)
    k_open = int(np.argmax(widths))
    if widths[k_open] < 1e-4:
        raise _error("the pad sites coincide over the whole range")
    x = gap[k_open] / widths[k_open]
    mid = pos[k_open].mean(axis=0)
    # parallel closing: each pad stays on the closing line through the open pads
    off = pos - mid
    across = off - (off @ x)[..., None] * x
    drift = float(np.linalg.norm(across, axis=2).max())
    if drift > PARALLEL_TOL:
        raise _error(f"the pads leave the closing line by {drift * 1e3:.1f} mm over the "
                     f"stroke (at most {PARALLEL_TOL * 1e3:.0f} mm): not a parallel jaw")
    signed = gap @ x
    if (signed < -1e-9).any():
        raise _error("the pads cross over the stroke")
    # open configuration again, for the geometry
    data.qpos[:] = model.qpos0
    data.qpos[adr] = np.linspace(lo, hi, SWEEP)[k_open]
    for _ in range(3):
        for follower, leader, c in couplings:
            d = data.qpos[leader] - model.qpos0[leader]
            data.qpos[follower] = model.qpos0[follower] + c @ d ** np.arange(5)
    mujoco.mj_kinematics(model, data)
    moved = np.zeros(model.nbody, dtype=bool)
    for b in range(1, model.nbody):
        parent = int(model.body_parentid[b])
        moved[b] = moved[parent] or model.body_jntnum[b] > 0
    geoms = np.arange(model.ngeom)
    geoms = geoms[model.geom_bodyid[geoms] != 0]  # the world body's geoms (a floor) are scenery
    colliding = geoms[(model.geom_contype[geoms] != 0) | (model.geom_conaffinity[geoms] != 0)]
    geoms = colliding if len(colliding) else geoms
    if (model.geom_type[geoms] == int(mujoco.mjtGeom.mjGEOM_PLANE)).any():
        raise _error("a plane geom on the gripper has no bounding box")
    # the grasp frame: z from the palm towards the pads' midpoint
    palm = geoms[~moved[model.geom_bodyid[geoms]]]
    fingers = geoms[moved[model.geom_bodyid[geoms]]]
    if len(palm) == 0:
        raise _error("no palm geom (a geom on a body no joint moves)")
    if len(fingers) == 0:
        raise _error("no finger geom (a geom on a body a joint moves)")
    z = mid - data.geom_xpos[palm].mean(axis=0)
    z = z - (z @ x) * x
    if np.linalg.norm(z) < 1e-6:
        raise _error("the palm's centre lies on the closing line: no approach direction")
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    frame = np.stack([x, y, z], axis=1)  # columns: grasp axes in the MJCF world frame

    def corners(g: int) -> FloatArray:
        """The 8 corners of geom g's bounding box, in the grasp frame."""
        c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        local = c + signs * h
        world = local @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
        return (world - mid) @ frame

    def site_extent(s: int) -> FloatArray:
        """Half extents of a pad site along the grasp axes."""
        size = np.asarray(model.site_size[s], dtype=np.float64)
        if int(model.site_type[s]) == int(mujoco.mjtGeom.mjGEOM_BOX):
            half = size
        else:
            half = np.full(3, size[0])
        rot = data.site_xmat[s].reshape(3, 3)
        return np.abs(frame.T @ rot) @ half

    w_open = float(widths[k_open])
    pad = np.maximum(site_extent(sites[0]), site_extent(sites[1]))
    pad_width, pad_height = 2.0 * float(pad[1]), 2.0 * float(pad[2])
    if min(pad_width, pad_height) < 1e-4:
        raise _error("the pad sites have no extent (give them a size)")
    pc = np.concatenate([corners(int(g)) for g in palm])
    fc = {int(g): corners(int(g)) for g in fingers}
    palm_top = float(pc[:, 2].max())
    tip = pad_height / 2.0
    finger_length = tip - palm_top
    if finger_length < pad_height:
        raise _error(f"the palm reaches {(palm_top + pad_height / 2) * 1e3:.1f} mm past the "
                     "pads' lower edge towards the fingertips; the pads must stand clear of it")
    left = [c for c in fc.values() if c[:, 0].mean() < 0]
    right = [c for c in fc.values() if c[:, 0].mean() >= 0]
    if not left or not right:
        raise _error("the finger geoms must lie on both sides of the closing line's middle")
    behind_left = -w_open / 2.0 - float(np.concatenate(left)[:, 0].min())
    behind_right = float(np.concatenate(right)[:, 0].max()) - w_open / 2.0
    thickness = max(behind_left, behind_right, 1e-3)
    notes = []
    reach = float(np.concatenate(list(fc.values()))[:, 2].max())
    if reach > tip + 1e-3:
        notes.append(f"the finger geoms reach {(reach - tip) * 1e3:.1f} mm past the pads' top; "
                     "the model's fingers end there")
    stale = [c for c in fc.values() if c[:, 0].min() > -w_open / 2 + 1e-3
             and c[:, 0].max() < w_open / 2 - 1e-3]
    if stale:
        notes.append(f"{len(stale)} finger geom(s) lie between the pads; not modelled")
    palm_size = (2.0 * float(np.abs(pc[:, 0]).max()), 2.0 * float(np.abs(pc[:, 1]).max()),
                 float(palm_top - pc[:, 2].min()))
    friction = float(np.median(model.geom_friction[fingers, 0]))
    if model.actuator_forcelimited[0]:
        force = float(np.abs(model.actuator_forcerange[0]).max())
    else:
        force = 100.0
        notes.append("the actuator has no forcerange; 100 N assumed")
    try:
        gripper = ParallelJawGripper(
            name=f"mjcf:{model_name}", stroke_min=float(max(signed.min(), 0.0)),
            stroke_max=float(signed.max()), finger_length=finger_length,
            finger_thickness=thickness, pad_width=pad_width, pad_height=pad_height,
            palm_size=palm_size, max_force=force, min_force=0.0, pad_friction=friction)
    except GraspSpecError as exc:
        raise _error(str(exc)) from None
    return MjcfGripper(gripper, _name(mujoco, model, obj.mjOBJ_JOINT, joint),
                       _name(mujoco, model, obj.mjOBJ_ACTUATOR, 0), widths, tuple(notes))
