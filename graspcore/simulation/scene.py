"""The MJCF scene of one trial: a mocap-driven parallel-jaw gripper and a free object.

Gripper (grasp frame of DESIGN.md section 3: origin midway between the pads, x the closing axis,
z the approach from palm to object):

* ``palm``: a free body welded to the mocap body ``target`` (the standard way to drive a robot
  hand along a trajectory in MuJoCo: the weld is a stiff soft constraint, so the solver sees the
  palm's real velocity and contact friction acts as it should; a teleported mocap body would not).
  Gravity compensation keeps the weld from sagging.
* two fingers, each a box (the pad is its inner face) on a slide joint along x. A fixed tendon
  sums their travel and one ``position`` actuator on it closes the gripper; its force range is
  the gripper's maximum force, so a blocked finger pair squeezes with exactly that force (each pad
  pushes with ``max_force``). A joint equality keeps the fingers symmetric about the origin, as
  the linkage of a real parallel gripper does, and joint damping limits the closing speed.
* the object: a free body with the mesh's mass, centre of mass and full inertia tensor, and one
  convex mesh geom per decomposition part.

Contacts use ``condim=4``: tangential friction plus torsional friction about the contact normal,
the soft-finger model (Dex-Net, GraspIt!) that the quality module uses for gripper grasps. Two
point contacts cannot resist torque about the line between them without it, and the "turn"
phase of the trial loads exactly that. ``condim=6`` would add rolling friction, which a rigid pad
does not have (its resistance to rolling comes from a contact patch, which ``multiccd`` already
gives as several contact points), so it would count that resistance twice. The torsional
coefficient is ``2/3 mu a`` (uniform pressure on a disc of radius ``a``, the patch radius).
Cones are elliptic (exact Coulomb cones rather than pyramids), with ``impratio=10`` as MuJoCo's
documentation advises against slip in grasping. Contacts are over-damped (``solref`` damping
ratio 2): a rigid pad on a rigid object does not bounce, and with the critically damped default a
light finger squeezed at full force chatters on the object (measured: the fingers oscillated by
+-0.75 mm and a 2.2 kg cylinder held at mu = 0.5 slid 2.5 cm; with ratio 2 it moved 1.6 mm).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from graspcore.errors import GraspError
from graspcore.simulation.objects import ObjectModel


@dataclass(frozen=True)
class JawSpec:
    """What the simulator needs of a parallel-jaw gripper (metres, newtons, kilograms).

    Build one from a gripper model with :func:`jaw_spec`.

    Attributes
    ----------
    stroke : float
        Largest opening between the pad surfaces.
    finger_length : float
        From the palm face to the fingertip along z.
    finger_thickness : float
        Finger extent along x (behind the pad surface).
    pad_width, pad_height : float
        Pad extent along y and along z; the pad's centre lies at the grasp origin's height (z=0).
    palm_size : (float, float, float)
        Palm box extent along x, y, z; it sits behind the fingers' base.
    max_force : float
        Largest squeezing force of each pad.
    finger_mass, palm_mass : float
    close_speed : float
        m/s of each finger while closing freely (sets the joint damping).
    name : str
    """

    stroke: float = 0.085
    finger_length: float = 0.047
    finger_thickness: float = 0.008
    pad_width: float = 0.022
    pad_height: float = 0.035
    palm_size: tuple[float, float, float] = (0.14, 0.05, 0.08)
    max_force: float = 70.0
    finger_mass: float = 0.05
    palm_mass: float = 0.5
    close_speed: float = 0.1
    name: str = "parallel_jaw"

    def __post_init__(self) -> None:
        for k in ("stroke", "finger_length", "finger_thickness", "pad_width", "pad_height",
                  "max_force", "finger_mass", "palm_mass", "close_speed"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise GraspError(f"gripper {k} must be a finite number > 0, got {v!r}",
                                 reason="invalid_gripper")
        if self.pad_height > self.finger_length:
            raise GraspError("gripper pad_height must not exceed finger_length",
                             reason="invalid_gripper")


def jaw_spec(gripper: Any) -> JawSpec:
    """A :class:`JawSpec` from a :class:`graspcore.grippers.ParallelJawGripper` (its
    ``stroke_max``, finger, pad, palm and ``max_force``), a registry name, or the spec itself.

    The models carry no masses: the spec's defaults (50 g fingers, 0.5 kg palm) are used.
    """
    if isinstance(gripper, JawSpec):
        return gripper
    if isinstance(gripper, str):
        from graspcore.grippers import get_gripper

        gripper = get_gripper(gripper)
    if getattr(gripper, "kind", "parallel_jaw") != "parallel_jaw":
        raise GraspError(f"only parallel-jaw grippers are simulated, not {gripper.kind!r}",
                         reason="unsupported_gripper")
    try:
        return JawSpec(
            stroke=float(gripper.stroke_max), finger_length=float(gripper.finger_length),
            finger_thickness=float(gripper.finger_thickness),
            pad_width=float(gripper.pad_width), pad_height=float(gripper.pad_height),
            palm_size=tuple(float(x) for x in gripper.palm_size),  # type: ignore[arg-type]
            max_force=float(gripper.max_force), name=str(gripper.name),
        )
    except AttributeError as exc:
        raise GraspError(f"not a parallel-jaw gripper model: {exc}",
                         reason="unsupported_gripper") from None


@dataclass(frozen=True)
class ContactParams:
    """Contact model of the scene.

    Attributes
    ----------
    friction : float
        Coulomb coefficient mu of pad-object contacts.
    patch_radius : float
        m; torsional friction coefficient = 2/3 mu patch_radius.
    timestep : float
        s; MuJoCo's step (``solref`` time constants stay >= 2 steps).
    """

    friction: float = 0.8
    patch_radius: float = 0.005
    timestep: float = 0.002

    @property
    def torsional(self) -> float:
        return 2.0 / 3.0 * self.friction * self.patch_radius


def _f(x: Any) -> str:
    return " ".join(f"{float(v):.7g}" for v in np.ravel(x))


def pose_to_pos_quat(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) homogeneous pose -> position (3,) and MuJoCo quaternion (4,) ``w, x, y, z``."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(pose)[:3, :3]).as_quat()  # x, y, z, w
    return np.asarray(pose)[:3, 3].copy(), np.array([q[3], q[0], q[1], q[2]])


def scene_xml(obj: ObjectModel, jaw: JawSpec, palm_pose: np.ndarray, open_width: float,
              contact: ContactParams | None = None, *, render_size: tuple[int, int] = (320, 240)
              ) -> str:
    """The MJCF text of a trial scene.

    Parameters
    ----------
    obj : ObjectModel
        Placed at its mesh coordinates (the object frame is the world frame; z up).
    jaw : JawSpec
    palm_pose : (4, 4) float
        Initial grasp-frame pose in the world (the pre-grasp pose).
    open_width : float
        Initial distance between the pad surfaces (<= stroke).
    contact : ContactParams
    render_size : (width, height)
        Offscreen buffer size for the filmstrip.
    """
    c = contact or ContactParams()
    if not 0 < open_width <= jaw.stroke + 1e-12:
        raise GraspError(f"open width {open_width:.4g} m outside the stroke (0, {jaw.stroke:g}]",
                         reason="width_beyond_stroke")
    pos, quat = pose_to_pos_quat(palm_pose)
    q0 = 0.5 * (jaw.stroke - open_width)  # each finger's travel from fully open
    fr = f"{c.friction:.6g} {c.torsional:.6g} 0.0001"
    t = jaw.finger_thickness
    # finger box centre (at q = 0, fully open): inner face at x = +-stroke/2
    fz = 0.5 * jaw.pad_height - 0.5 * jaw.finger_length  # tip at +pad_height/2
    fx = 0.5 * jaw.stroke + 0.5 * t
    px, py, pz = jaw.palm_size
    palm_z = 0.5 * jaw.pad_height - jaw.finger_length - 0.5 * pz
    m = obj.mass
    inertia = m.inertia
    full = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2],
            inertia[1, 2]]
    meshes, geoms = [], []
    for i, part in enumerate(obj.decomposition.parts):
        meshes.append(f'<mesh name="part{i}" vertex="{_f(part.vertices)}"/>')
        geoms.append(f'<geom name="obj{i}" class="object" type="mesh" mesh="part{i}"/>')
    span = max(obj.size, 0.05)
    ts = max(2 * c.timestep, 0.004)
    w, h = render_size
    return f"""<mujoco model="graspdb-trial">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{c.timestep:g}" gravity="0 0 0" integrator="implicitfast" cone="elliptic"
          impratio="10">
    <flag multiccd="enable"/>
  </option>
  <visual><global offwidth="{w}" offheight="{h}"/><quality shadowsize="0"/></visual>
  <default>
    <geom condim="4" friction="{fr}" solref="{ts:g} 2" solimp="0.95 0.99 0.001"/>
    <default class="object"><geom rgba="0.85 0.6 0.3 1" mass="0"/></default>
    <default class="gripper"><geom rgba="0.3 0.3 0.35 1"/></default>
  </default>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="1 1 1" rgb2="0.75 0.8 0.88"
             width="64" height="64"/>
    {"".join(meshes)}
  </asset>
  <worldbody>
    <light pos="{_f(np.asarray(m.center_of_mass) + [0, -span, 3 * span])}" dir="0 0.3 -1"
           directional="true"/>
    <body name="target" mocap="true" pos="{_f(pos)}" quat="{_f(quat)}"/>
    <body name="palm" pos="{_f(pos)}" quat="{_f(quat)}" gravcomp="1">
      <freejoint name="palm"/>
      <geom name="palm" class="gripper" type="box" size="{_f([px / 2, py / 2, pz / 2])}"
            pos="0 0 {palm_z:.7g}" mass="{jaw.palm_mass:g}"/>
      <body name="finger_a" gravcomp="1">
        <joint name="finger_a" type="slide" axis="-1 0 0" range="0 {jaw.stroke / 2:.7g}"
               damping="{jaw.max_force / jaw.close_speed:.6g}" ref="0"/>
        <geom name="pad_a" class="gripper" type="box" mass="{jaw.finger_mass:g}"
              size="{_f([t / 2, jaw.pad_width / 2, jaw.finger_length / 2])}"
              pos="{fx:.7g} 0 {fz:.7g}"/>
      </body>
      <body name="finger_b" gravcomp="1">
        <joint name="finger_b" type="slide" axis="1 0 0" range="0 {jaw.stroke / 2:.7g}"
               damping="{jaw.max_force / jaw.close_speed:.6g}"/>
        <geom name="pad_b" class="gripper" type="box" mass="{jaw.finger_mass:g}"
              size="{_f([t / 2, jaw.pad_width / 2, jaw.finger_length / 2])}"
              pos="{-fx:.7g} 0 {fz:.7g}"/>
      </body>
    </body>
    <body name="object">
      <freejoint name="object"/>
      <inertial pos="{_f(m.center_of_mass)}" mass="{m.mass:.7g}" fullinertia="{_f(full)}"/>
      {"".join(geoms)}
    </body>
  </worldbody>
  <tendon>
    <fixed name="close"><joint joint="finger_a" coef="1"/><joint joint="finger_b" coef="1"/></fixed>
  </tendon>
  <equality>
    <weld body1="target" body2="palm" solref="{ts:g} 1"/>
    <joint joint1="finger_a" joint2="finger_b" solref="{ts:g} 1"/>
  </equality>
  <actuator>
    <position name="close" tendon="close" kp="{jaw.max_force / 0.002:.6g}"
              ctrlrange="0 {jaw.stroke:.7g}" forcerange="{-jaw.max_force:.6g} {jaw.max_force:.6g}"/>
  </actuator>
  <contact>
    <exclude body1="finger_a" body2="finger_b"/>
  </contact>
  <keyframe>
    <key name="start" qpos="{_f(np.concatenate([pos, quat, [q0, q0], [0, 0, 0, 1, 0, 0, 0]]))}"
         mpos="{_f(pos)}" mquat="{_f(quat)}" ctrl="{2 * q0:.7g}"/>
  </keyframe>
</mujoco>
"""
