"""One physical trial of a parallel-jaw grasp: approach, close, lift, shake, turn.

Protocol ``SIM_VERSION = "sim-1"`` (every duration and threshold is a field of
:class:`TrialProtocol`; changing one changes results, so bump :data:`SIM_VERSION` with it):

1. **Place** the gripper at the pre-grasp pose, open to ``open_width``; gravity off, so that the
   object stays where the grasp was planned (ACRONYM's floating-object setting: no table, any
   approach direction is possible).
2. **Approach** along the grasp frame's z to the grasp pose (0.4 s, smooth-step profile).
3. **Close** (0.5 s): the actuator squeezes with the gripper's maximum force.
   The object's pose relative to the palm at the end of this phase is the *reference*.
4. **Gravity** on, settle (0.3 s).
5. **Lift** 10 cm along world +z (0.6 s).
6. **Shake** +-3 cm at 2 Hz along world x, then y, then z: two cycles per axis (1 s each), the
   amplitude ramped in and out over the first and last half cycle (a smooth-step envelope) so the
   commanded motion has no velocity jump.
7. **Turn** about the grasp's closing axis through the grasp origin: 0 -> +20 deg -> -20 deg -> 0
   (0.4 s, 0.8 s, 0.4 s, smooth-step each).
8. **Hold** (0.3 s), then judge.

**Success** = at the end the object touches both pads, its centre of mass is at least 7 cm above
where it started, and it moved less than 2 cm relative to the palm since the reference. The trial
stops early (a failure) as soon as the object is more than 5 cm from its reference in the palm
frame: it has been dropped. ``failure`` names the first criterion that failed and ``phase`` the
phase at whose end the criteria first failed.

Headless and CPU only; MuJoCo is imported on first use.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from graspcore.errors import GraspError
from graspcore.simulation.objects import ObjectModel
from graspcore.simulation.scene import ContactParams, JawSpec, jaw_spec, pose_to_pos_quat, scene_xml
from graspcore.typed import FloatArray, readonly

SIM_VERSION = "sim-1"
"""Version of the protocol and thresholds below; stored with every result."""


@dataclass(frozen=True)
class TrialProtocol:
    """Durations (s), motions (m, degrees, Hz) and success thresholds of one trial."""

    approach_time: float = 0.4
    close_time: float = 0.5
    settle_time: float = 0.3
    lift_height: float = 0.10
    lift_time: float = 0.6
    shake_amplitude: float = 0.03
    shake_frequency: float = 2.0
    shake_cycles: int = 2
    turn_angle_deg: float = 20.0
    turn_time: float = 1.6
    hold_time: float = 0.3
    min_height: float = 0.07
    """Success needs the object's centre of mass at least this far above its start."""
    max_displacement: float = 0.02
    """Success needs the object to have moved less than this relative to the palm."""
    drop_displacement: float = 0.05
    """The trial stops early once the object is this far from its reference (dropped)."""
    approach_distance: float = 0.05
    """Pre-grasp stand-off along -z when no pre-grasp pose is given."""
    open_margin: float = 0.01
    """Each pad starts this far outside the grasp width (capped by the stroke)."""
    version: str = SIM_VERSION


PHASES = ("approach", "close", "settle", "lift", "shake_x", "shake_y", "shake_z", "turn", "hold")


@dataclass(frozen=True)
class TrialResult:
    """Outcome of one trial.

    Attributes
    ----------
    success : bool
    failure : str
        ``"ok"`` or the first failed criterion: ``"no_contact"`` (not touching both pads),
        ``"dropped"`` (below ``min_height``), ``"slipped"`` (moved ``>= max_displacement``),
        ``"unstable"`` (the simulation diverged and MuJoCo reset it: counted as a failure and
        reported apart, it is the simulator's, not the grasp's).
    phase : str
        The phase at whose end the criteria first failed ("" on success).
    held : bool
        Touching both pads at the end.
    height : float
        Rise of the centre of mass from its start (m).
    displacement : float
        Distance the centre of mass moved relative to the palm since the reference (m).
    friction, mass : float
        The values this trial ran with.
    pose : (4, 4) float64
        The (perturbed) grasp pose the trial ran.
    steps : int
    seconds : float
        Wall time of the simulation.
    cpu_seconds : float
        CPU time of this process during the simulation (what wall time would be on an idle core).
    sim_version : str
    """

    success: bool
    failure: str
    phase: str
    held: bool
    height: float
    displacement: float
    friction: float
    mass: float
    pose: FloatArray
    steps: int
    seconds: float = field(compare=False)
    cpu_seconds: float = field(default=0.0, compare=False)
    sim_version: str = SIM_VERSION
    frames: tuple[Any, ...] = field(default=(), compare=False, repr=False)


def _mujoco() -> Any:
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"  # headless offscreen rendering
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise GraspError("physical simulation needs the 'mujoco' package: pip install "
                         "'graspdb[sim]'", reason="simulation_unavailable") from exc
    return mujoco


def _smooth(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _check_pose(pose: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4) or not np.isfinite(p).all():
        raise GraspError(f"{what} must be a finite 4x4 matrix", reason="invalid_pose")
    r = p[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise GraspError(f"{what} rotation must be orthonormal and proper", reason="invalid_pose")
    return p


@dataclass(frozen=True)
class Trajectory:
    """Commanded palm poses per step.

    Attributes
    ----------
    pos : (s, 3) float64
    quat : (s, 4) float64  (w, x, y, z)
    ctrl : (s,) float64  tendon target
    gravity : (s,) bool
    phase_end : dict  phase name -> index of its last step
    frames : dict  step index -> label of the filmstrip frame taken after it
    """

    pos: FloatArray
    quat: FloatArray
    ctrl: FloatArray
    gravity: np.ndarray
    phase_end: dict[str, int]
    frames: dict[int, str] = field(default_factory=dict)


def trajectory(pose: np.ndarray, pre_grasp: np.ndarray, jaw: JawSpec, open_width: float,
               protocol: TrialProtocol, timestep: float) -> Trajectory:
    """The commanded palm trajectory of the protocol, one pose per step (vectorised)."""
    pr = protocol
    r0 = Rotation.from_matrix(pose[:3, :3])
    p_pre, p_g = pre_grasp[:3, 3], pose[:3, 3]

    def steps(t: float) -> np.ndarray:
        n = max(1, int(round(t / timestep)))
        return (np.arange(n) + 1) / n

    q_open = jaw.stroke - open_width
    pos: list[np.ndarray] = []
    rots: list[Rotation] = []
    ctrl: list[np.ndarray] = []
    grav: list[np.ndarray] = []
    names: list[str] = []

    def phase(name: str, p: np.ndarray, r: Rotation, target: float, gravity: bool) -> None:
        """Append one phase: palm positions ``p`` (n, 3), orientations ``r`` (n), the closing
        target and whether gravity is on."""
        pos.append(p)
        rots.append(r)
        ctrl.append(np.full(len(p), target))
        grav.append(np.full(len(p), gravity, bool))
        names.append(name)

    def hold(name: str, at: np.ndarray, duration: float, gravity: bool) -> None:
        n = len(steps(duration))
        phase(name, np.repeat(at[None], n, 0), Rotation.concatenate([r0] * n), jaw.stroke,
              gravity)

    # approach (orientation of the pre-grasp -> grasp, position along the line)
    s = _smooth(steps(pr.approach_time))
    r_pre = Rotation.from_matrix(pre_grasp[:3, :3])
    from scipy.spatial.transform import Slerp

    slerp = Slerp([0.0, 1.0], Rotation.concatenate([r_pre, r0]))
    phase("approach", p_pre + s[:, None] * (p_g - p_pre), slerp(s), q_open, False)
    hold("close", p_g, pr.close_time, False)
    hold("settle", p_g, pr.settle_time, True)  # gravity on
    # lift
    s = _smooth(steps(pr.lift_time))
    up = np.array([0.0, 0.0, pr.lift_height])
    phase("lift", p_g + s[:, None] * up, Rotation.concatenate([r0] * len(s)), jaw.stroke, True)
    top = p_g + up
    # shake along each world axis
    period = 1.0 / pr.shake_frequency
    dur = pr.shake_cycles * period
    for axis in range(3):
        t = steps(dur) * dur
        env = _smooth(t / (0.5 * period)) * _smooth((dur - t) / (0.5 * period))
        disp = pr.shake_amplitude * np.sin(2 * np.pi * pr.shake_frequency * t) * env
        d = np.zeros((len(t), 3))
        d[:, axis] = disp
        phase("shake_" + "xyz"[axis], top + d, Rotation.concatenate([r0] * len(t)),
              jaw.stroke, True)
    # turn about the closing axis (grasp x) through the grasp origin
    a = np.deg2rad(pr.turn_angle_deg)
    quarter = pr.turn_time / 4
    ang = np.concatenate([
        a * _smooth(steps(quarter)),
        a - 2 * a * _smooth(steps(2 * quarter)),
        -a + a * _smooth(steps(quarter)),
    ])
    x_axis = pose[:3, 0]
    turn = Rotation.from_rotvec(ang[:, None] * x_axis[None])
    phase("turn", np.repeat(top[None], len(ang), 0), turn * r0, jaw.stroke, True)
    hold("hold", top, pr.hold_time, True)

    ends = np.cumsum([len(p) for p in pos]) - 1
    end = dict(zip(names, (int(e) for e in ends), strict=True))
    start = {k: end[k] - len(p) + 1 for k, p in zip(names, pos, strict=True)}
    peak = int(round((pr.shake_cycles - 0.75) * period / timestep))  # a +amplitude peak
    n_quarter = len(steps(quarter))
    frames = {0: "pre-grasp", end["approach"]: "grasp", end["close"]: "closed",
              end["lift"]: "lifted", start["shake_x"] + peak: "shake x",
              start["shake_y"] + peak: "shake y", start["shake_z"] + peak: "shake z",
              start["turn"] + n_quarter - 1: "turn +", start["turn"] + 3 * n_quarter - 1: "turn -",
              end["hold"]: "end"}
    q = Rotation.concatenate(rots).as_quat()  # x y z w
    return Trajectory(
        pos=readonly(np.concatenate(pos)),
        quat=readonly(np.concatenate([q[:, 3:], q[:, :3]], axis=1)),
        ctrl=readonly(np.concatenate(ctrl)),
        gravity=readonly(np.concatenate(grav)),
        phase_end=end,
        frames=frames,
    )


class TrialScene:
    """A compiled scene, reused for many trials of the same grasp (compile once, run many).

    Parameters
    ----------
    obj : ObjectModel
    gripper : JawSpec or a gripper model (see :func:`graspcore.simulation.scene.jaw_spec`)
    pose : (4, 4) float
        Grasp pose (grasp frame -> object frame).
    width : float
        Grasp width between the pads (m).
    pre_grasp : (4, 4) float, optional
        Pre-grasp pose; default ``pose`` backed off by ``protocol.approach_distance`` along -z.
    open_width : float, optional
        Opening at the pre-grasp; default ``width + 2 protocol.open_margin`` within the stroke.
    protocol : TrialProtocol
    contact : ContactParams
        Nominal contact model (each trial may override the friction).
    """

    def __init__(self, obj: ObjectModel, gripper: Any, pose: np.ndarray, width: float, *,
                 pre_grasp: np.ndarray | None = None, open_width: float | None = None,
                 protocol: TrialProtocol | None = None, contact: ContactParams | None = None,
                 render_size: tuple[int, int] = (320, 240)) -> None:
        mj = _mujoco()
        self.obj = obj
        self.jaw = jaw_spec(gripper)
        self.protocol = protocol or TrialProtocol()
        self.contact = contact or ContactParams()
        self.pose = _check_pose(pose, "pose")
        if pre_grasp is None:
            back = np.eye(4)
            back[2, 3] = -self.protocol.approach_distance
            self.pre_grasp = self.pose @ back
        else:
            self.pre_grasp = _check_pose(pre_grasp, "pre_grasp")
        if not (np.isfinite(width) and 0 <= width <= self.jaw.stroke):
            raise GraspError(f"width {width!r} m outside the gripper's stroke "
                             f"[0, {self.jaw.stroke:g}]", reason="width_beyond_stroke")
        self.width = float(width)
        if open_width is None:
            open_width = min(self.jaw.stroke, self.width + 2 * self.protocol.open_margin)
        if not (np.isfinite(open_width) and self.width <= open_width <= self.jaw.stroke + 1e-12):
            raise GraspError(f"open width {open_width!r} m must lie between the grasp width and "
                             f"the stroke {self.jaw.stroke:g}", reason="width_beyond_stroke")
        self.open_width = float(min(open_width, self.jaw.stroke))
        self.render_size = render_size
        self.xml = scene_xml(obj, self.jaw, self.pre_grasp, self.open_width, self.contact,
                             render_size=render_size)
        self.model = mj.MjModel.from_xml_string(self.xml)
        m = self.model
        name = mj.mjtObj
        self._obj_body = mj.mj_name2id(m, name.mjOBJ_BODY, "object")
        self._palm_body = mj.mj_name2id(m, name.mjOBJ_BODY, "palm")
        self._pad_a = mj.mj_name2id(m, name.mjOBJ_GEOM, "pad_a")
        self._pad_b = mj.mj_name2id(m, name.mjOBJ_GEOM, "pad_b")
        self._obj_geoms = np.flatnonzero(m.geom_bodyid == self._obj_body)
        self._mass0 = float(m.body_mass[self._obj_body])
        self._inertia0 = np.array(m.body_inertia[self._obj_body])
        self._friction0 = np.array(m.geom_friction)
        self._palm_q = m.jnt_qposadr[mj.mj_name2id(m, name.mjOBJ_JOINT, "palm")]
        self._gravity = np.array([0.0, 0.0, -9.81])

    # -- per trial -----------------------------------------------------------------------------
    def _set_friction(self, friction: float) -> None:
        f = self._friction0.copy()
        f[:, 0] = friction
        f[:, 1] = 2.0 / 3.0 * friction * self.contact.patch_radius
        self.model.geom_friction[:] = f

    def _contacts(self, d: Any) -> tuple[bool, bool]:
        n = d.ncon
        if n == 0:
            return False, False
        g = d.contact.geom[:n]
        obj = np.isin(g, self._obj_geoms)
        a = ((g == self._pad_a) & obj[:, ::-1]).any()
        b = ((g == self._pad_b) & obj[:, ::-1]).any()
        return bool(a), bool(b)

    def _relative(self, d: Any) -> np.ndarray:
        rot = d.xmat[self._palm_body].reshape(3, 3)
        return rot.T @ (d.xipos[self._obj_body] - d.xpos[self._palm_body])

    def run(self, *, offset: np.ndarray | None = None, friction: float | None = None,
            mass_scale: float = 1.0, render: bool = False, renderer: Any = None) -> TrialResult:
        """Run one trial.

        Parameters
        ----------
        offset : (4, 4) float, optional
            A rigid perturbation applied in the grasp frame (pose @ offset, pre-grasp @ offset).
        friction : float, optional
            mu of this trial (default the scene's).
        mass_scale : float
            The object's mass and inertia are multiplied by this.
        render : bool
            Capture one frame at the end of each phase (needs a ``renderer``).
        """
        mj = _mujoco()
        t0, c0 = time.perf_counter(), time.process_time()
        m, pr = self.model, self.protocol
        mu = self.contact.friction if friction is None else float(friction)
        if not (np.isfinite(mu) and mu >= 0):
            raise GraspError(f"friction must be a finite number >= 0, got {friction!r}",
                             reason="invalid_friction")
        if not (np.isfinite(mass_scale) and mass_scale > 0):
            raise GraspError(f"mass_scale must be > 0, got {mass_scale!r}", reason="invalid_mass")
        self._set_friction(mu)
        m.body_mass[self._obj_body] = self._mass0 * mass_scale
        m.body_inertia[self._obj_body] = self._inertia0 * mass_scale
        off = np.eye(4) if offset is None else _check_pose(offset, "offset")
        pose, pre = self.pose @ off, self.pre_grasp @ off
        traj = trajectory(pose, pre, self.jaw, self.open_width, pr, m.opt.timestep)
        d = mj.MjData(m)
        mj.mj_resetDataKeyframe(m, d, 0)
        ppos, pquat = pose_to_pos_quat(pre)
        d.qpos[self._palm_q:self._palm_q + 3] = ppos
        d.qpos[self._palm_q + 3:self._palm_q + 7] = pquat
        d.mocap_pos[0], d.mocap_quat[0] = ppos, pquat
        mj.mj_forward(m, d)
        z0 = float(d.xipos[self._obj_body][2])
        ends = {v: k for k, v in traj.phase_end.items()}
        ref: np.ndarray | None = None
        first_fail, frames = "", []
        status = ("ok", True, 0.0, 0.0)
        gravity_on = False
        dt = float(m.opt.timestep)
        bad = [int(w) for w in (mj.mjtWarning.mjWARN_BADQACC, mj.mjtWarning.mjWARN_BADQVEL,
                                mj.mjtWarning.mjWARN_BADQPOS)]
        i = -1
        for i in range(len(traj.ctrl)):
            d.mocap_pos[0] = traj.pos[i]
            d.mocap_quat[0] = traj.quat[i]
            d.ctrl[0] = traj.ctrl[i]
            if traj.gravity[i] != gravity_on:
                gravity_on = bool(traj.gravity[i])
                m.opt.gravity[:] = self._gravity if gravity_on else 0.0
            mj.mj_step(m, d)
            phase = ends.get(i)
            if i % 25 == 0 and (d.time < (i + 0.5) * dt or
                                any(d.warning[w].number > 0 for w in bad)):
                # MuJoCo reset the state after a diverging step: the outcome means nothing
                status = ("unstable", False, 0.0, 0.0)
                first_fail = first_fail or self._phase_at(i, traj)
                break
            if ref is not None and i % 25 == 0:
                if np.linalg.norm(self._relative(d) - ref) > pr.drop_displacement:
                    status = self._judge(d, ref, z0)
                    first_fail = first_fail or self._phase_at(i, traj)
                    break
            if render and renderer is not None and i in traj.frames:
                frames.append(self._frame(renderer, d, z0))
            if phase is None:
                continue
            if phase == "close":
                ref = self._relative(d)
            if ref is not None and phase not in ("approach", "close", "settle"):
                st = self._judge(d, ref, z0, need_height=True)
            elif ref is not None:
                st = self._judge(d, ref, z0, need_height=False)
            else:
                continue
            status = st
            if st[0] != "ok" and not first_fail:
                first_fail = phase
        m.opt.gravity[:] = 0.0
        reset = d.time < (i + 0.5) * dt  # MuJoCo's auto-reset sets the time back to 0
        if (reset or any(d.warning[w].number > 0 for w in bad)) and status[0] != "unstable":
            status, first_fail = ("unstable", False, 0.0, 0.0), first_fail or "hold"
        if ref is None and status[0] == "ok":  # pragma: no cover - the close phase always ends
            status = ("no_contact", False, 0.0, 0.0)
        failure, held, height, disp = status
        return TrialResult(
            success=failure == "ok", failure=failure,
            phase="" if failure == "ok" else (first_fail or "hold"),
            held=held, height=height, displacement=disp, friction=mu,
            mass=self._mass0 * mass_scale, pose=readonly(pose), steps=i + 1,
            seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0,
            sim_version=pr.version, frames=tuple(frames),
        )

    @staticmethod
    def _phase_at(i: int, traj: Trajectory) -> str:
        for name, end in traj.phase_end.items():
            if i <= end:
                return name
        return "hold"

    def _judge(self, d: Any, ref: np.ndarray, z0: float,
               need_height: bool = True) -> tuple[str, bool, float, float]:
        a, b = self._contacts(d)
        height = float(d.xipos[self._obj_body][2] - z0)
        disp = float(np.linalg.norm(self._relative(d) - ref))
        pr = self.protocol
        if not (a and b):
            return "no_contact", False, height, disp
        if need_height and height < pr.min_height:
            return "dropped", True, height, disp
        if disp >= pr.max_displacement:
            return "slipped", True, height, disp
        return "ok", True, height, disp

    def _frame(self, renderer: Any, d: Any, z0: float) -> np.ndarray:
        mj = _mujoco()
        cam = mj.MjvCamera()
        com = np.array(self.obj.mass.center_of_mass)
        cam.lookat[:] = com + [0.0, 0.0, 0.8 * self.protocol.lift_height]
        cam.distance = 1.8 * max(self.obj.size, 0.1) + 0.25
        cam.azimuth, cam.elevation = 135.0, -20.0
        renderer.update_scene(d, camera=cam)
        return np.array(renderer.render())


def run_trial(obj: ObjectModel, gripper: Any, pose: np.ndarray, width: float, *,
              pre_grasp: np.ndarray | None = None, friction: float = 0.8,
              protocol: TrialProtocol | None = None, contact: ContactParams | None = None,
              mass_scale: float = 1.0) -> TrialResult:
    """One unperturbed trial (see the module docstring for the protocol)."""
    c = contact or ContactParams(friction=friction)
    scene = TrialScene(obj, gripper, pose, width, pre_grasp=pre_grasp, protocol=protocol,
                       contact=c)
    return scene.run(friction=friction, mass_scale=mass_scale)
