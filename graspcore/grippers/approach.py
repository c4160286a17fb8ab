"""What the gripper solvers share: their parameters and the approach directions they search.

:class:`SolveParams` configures both :mod:`graspcore.grippers.solve` (parallel jaw) and
:mod:`graspcore.grippers.hand_ik` (three-finger hand); :func:`approach_candidates` and
:func:`default_approach` give the approach directions both search about a closing axis. Kept in
their own module so that neither solver imports the other (``solve`` dispatches to
``hand_ik``; ``hand_ik`` needs only these).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graspcore.constants import GRASP
from graspcore.errors import GraspSpecError
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray


@dataclass(frozen=True)
class SolveParams:
    """Parameters of the gripper solvers (lengths in metres).

    Attributes
    ----------
    approach_steps : int
        Approach directions tried about the closing axis (36: every 10 degrees).
    depth_offsets : tuple of float
        Where the contacts sit along the pad, as fractions of ``pad_height`` above its centre
        (0: centred; 0.35: the gripper backed off, contacts nearer the fingertips).
    opening_margin : float
        The pre-grasp opening exceeds the grasp width by this (clipped to the stroke).
    standoff : float
        Pre-grasp distance back along the approach.
    clearance : float
        Touching within this distance is contact, not collision (pads on the surface).
    pad_rays : int
        Rays per pad side when closing (``pad_rays ** 2`` per pad).
    contact_model : str
        Contact model of the resulting contacts' quality (``"soft"``, DESIGN section 3).
    torsion : float
        Soft-finger gamma.
    min_epsilon : float
        A configuration whose contacts' epsilon_L1 does not exceed this is ``low_quality``.
    slide : float
        How far (m) a pinch may slide from a target contact along the surface when no
        configuration encloses the contacts and no pinch at a contact is free (0: never; the
        parallel-jaw search before this option). The result's ``residual`` and
        ``diagnostics["slid"]`` say how far it went.
    slide_points : int
        Directions about each pinched contact's normal along which the pinch slides (to
        ``slide / 2`` and ``slide``), the first towards the palm's side.
    ik_starts, ik_iterations : int
        Seeded starts and damped-least-squares iterations of the hand's IK.
    ik_tolerance : float
        Largest fingertip-to-contact distance of a solved hand configuration.
    seed : int
    select : str
        ``"first"`` (default): the first valid configuration, nearest the hint. ``"robust"``:
        the valid configurations (approach directions x depths, nearest the hint first), each
        with its widest collision-free pre-grasp opening among ``wide_openings``, are scored by
        :func:`graspcore.grippers.solve.robustness`; the first scoring at least
        ``robust_enough`` is taken (the demo's approach is kept when it is robust enough), else
        the best of the first ``select_candidates`` (ties: the nearest the hint). Between
        strategies the pre-grasp margin counts
        (:func:`graspcore.grippers.solve.robust_score`): an enclosing configuration that is not
        firm (its margin-discounted score below ``robust_enough``) is replaced by a firm pinch
        at a contact when there is one.
    select_candidates : int
        Most valid configurations scored with ``select="robust"``.
    robust_enough : float
        A configuration scoring this (fraction of the draws) is taken without looking further.
    robust_draws, robust_translation, robust_rotation_deg, robust_friction
        The perturbations of the robustness score (seeded by ``seed``): pose offsets in the
        grasp frame uniform in +-``robust_translation`` per axis and +-``robust_rotation_deg``
        about a random axis, mu uniform in ``robust_friction`` -- by default the ranges of the
        simulated trials (:class:`graspcore.simulation.Perturbation`), so the proxy scores the
        errors a trial will apply.
    wide_openings : tuple of float
        With ``select="robust"``: margins over the grasp width tried (widest first, within the
        stroke) for the pre-grasp opening; the widest whose approach sweep is collision-free is
        kept, else ``opening_margin``. A wider opening leaves room for pose error: with 5 mm a
        side, a 5 mm offset along the closing axis makes a pad strike the object on approach.
    """

    approach_steps: int = 36
    depth_offsets: tuple[float, ...] = (0.0, 0.35)
    opening_margin: float = 0.01
    standoff: float = 0.05
    clearance: float = 0.001
    pad_rays: int = 5
    contact_model: str = "soft"
    torsion: float = GRASP.torsion
    min_epsilon: float = GRASP.good_epsilon
    slide: float = 0.02
    slide_points: int = 4
    ik_starts: int = 8
    ik_iterations: int = 40
    ik_tolerance: float = 0.005
    seed: int = 0
    select: str = "first"
    select_candidates: int = 12
    robust_draws: int = 16
    robust_translation: float = 0.005
    robust_rotation_deg: float = 5.0
    robust_friction: tuple[float, float] = (0.5, 1.0)
    wide_openings: tuple[float, ...] = (0.03, 0.02)
    robust_enough: float = 0.8

    def __post_init__(self) -> None:
        if int(self.approach_steps) != self.approach_steps or self.approach_steps < 1:
            raise GraspSpecError("approach_steps must be an integer >= 1")
        if not all(0.0 <= d < 0.5 for d in self.depth_offsets) or not self.depth_offsets:
            raise GraspSpecError("depth_offsets must be fractions in [0, 0.5)")
        for key in ("opening_margin", "standoff", "clearance", "ik_tolerance", "slide"):
            if not getattr(self, key) >= 0:
                raise GraspSpecError(f"{key} must be >= 0")
        if int(self.slide_points) != self.slide_points or self.slide_points < 0:
            raise GraspSpecError("slide_points must be an integer >= 0")
        if self.pad_rays < 2 or self.ik_starts < 1 or self.ik_iterations < 1:
            raise GraspSpecError("pad_rays must be >= 2, ik_starts and ik_iterations >= 1")
        if self.select not in SELECT_MODES:
            raise GraspSpecError(f"select must be one of {', '.join(SELECT_MODES)}")
        if self.select_candidates < 1 or self.robust_draws < 1:
            raise GraspSpecError("select_candidates and robust_draws must be >= 1")
        lo, hi = self.robust_friction
        if not (self.robust_translation >= 0 and self.robust_rotation_deg >= 0 and 0 <= lo <= hi):
            raise GraspSpecError("robust perturbations must be >= 0 and friction lo <= hi")
        if not all(m >= 0 for m in self.wide_openings):
            raise GraspSpecError("wide_openings must be >= 0")
        if not 0 <= self.robust_enough <= 1:
            raise GraspSpecError("robust_enough must be in [0, 1]")


SELECT_MODES = ("first", "robust")
"""``SolveParams.select``: the first valid configuration nearest the hint, or the most robust."""


DEFAULT_PARAMS = SolveParams()


def approach_candidates(axis: np.ndarray, z0: np.ndarray, steps: int) -> FloatArray:
    """Unit directions ``(steps, 3)`` perpendicular to ``axis``, ordered by angle from ``z0``."""
    z0 = z0 - (z0 @ axis) * axis
    z0 = z0 / np.linalg.norm(z0)
    w = np.cross(axis, z0)
    step = 2.0 * np.pi / steps
    angles = approach_steps_order(steps) * step
    return np.cos(angles)[:, None] * z0 + np.sin(angles)[:, None] * w


def approach_steps_order(steps: int) -> np.ndarray:
    """The signed angle steps of :func:`approach_candidates`, in its order: 0, 1, -1, 2, -2, ..."""
    order = [0]
    for k in range(1, steps):
        order.append((k + 1) // 2 if k % 2 else -(k // 2))
    return np.array(order[:steps])


def default_approach(axis: np.ndarray, origin: np.ndarray, mesh: Mesh) -> FloatArray:
    """From the contacts' outside towards the centre of mass; top-down when that is undefined."""
    toward = np.asarray(mesh.center_of_mass) - origin
    toward = toward - (toward @ axis) * axis
    if np.linalg.norm(toward) > 0.05 * mesh.rho:
        return toward / np.linalg.norm(toward)
    down = np.array([0.0, 0.0, -1.0])
    down = down - (down @ axis) * axis
    if np.linalg.norm(down) > 1e-6:
        return down / np.linalg.norm(down)
    return np.cross(axis, [1.0, 0.0, 0.0]) / np.linalg.norm(np.cross(axis, [1.0, 0.0, 0.0]))
