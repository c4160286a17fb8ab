"""Robustness: N trials of one grasp under perturbation, and Dex-Net's analytic counterpart.

Each trial draws, independently and uniformly (defaults of :class:`Perturbation`):

* a gripper pose offset in the grasp frame: translation in [-5, 5] mm per axis, rotation by an
  angle in [-5, 5] degrees about a uniformly random axis (applied to pre-grasp and grasp alike);
* the friction coefficient mu in [0.5, 1.0];
* the object's mass (and inertia) scale in [0.7, 1.3].

All draws come from one ``numpy.random.Generator`` seeded with ``seed`` and are made before any
trial runs, so the same seed gives the same trials and the same rate with one process or many.
The success rate comes with a Wilson score 95 % interval (better behaved than the normal
approximation at rates near 0 or 1 and for small N).

Alongside, the analytic robust quality of Dex-Net 1.0/2.0 under the *same* pose offsets and
friction draws: the jaws are closed on the mesh along the closing axis (a ray from each side
towards the grasp centre, as Dex-Net's ``close_fingers``), and the two contacts are judged by
:func:`graspcore.quality.grasp_quality` with the soft-finger model (``contact_model="soft"``,
torsion ``gamma = 2/3 mu a``, the same coefficient the simulated pads have).
``p_force_closure`` is the fraction of draws in force closure (Dex-Net's probability of force
closure, PFC) and ``robust_epsilon`` the mean epsilon_L1 (its robust Ferrari-Canny).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from graspcore.errors import GraspError
from graspcore.mesh import Mesh
from graspcore.quality import grasp_quality
from graspcore.simulation.objects import ObjectModel
from graspcore.simulation.render import filmstrip, renderer
from graspcore.simulation.scene import ContactParams, JawSpec, jaw_spec
from graspcore.simulation.trial import SIM_VERSION, TrialProtocol, TrialResult, TrialScene
from graspcore.typed import FloatArray, readonly

Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default ``z``); it always
    holds ``successes / n`` (at 0 or n successes rounding alone would put a bound past it)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


@dataclass(frozen=True)
class Perturbation:
    """Ranges of the per-trial perturbations (uniform draws)."""

    translation: float = 0.005
    """m, per grasp-frame axis: offsets in [-translation, translation]."""
    rotation_deg: float = 5.0
    """degrees: rotation angle in [-rotation_deg, rotation_deg] about a random axis."""
    friction: tuple[float, float] = (0.5, 1.0)
    mass_scale: tuple[float, float] = (0.7, 1.3)


@dataclass(frozen=True)
class Draws:
    """The perturbations of N trials.

    Attributes
    ----------
    offsets : (N, 4, 4) float64
        Rigid offsets in the grasp frame.
    friction : (N,) float64
    mass_scale : (N,) float64
    """

    offsets: FloatArray
    friction: FloatArray
    mass_scale: FloatArray


def draw_perturbations(n: int, seed: int, p: Perturbation | None = None) -> Draws:
    """N perturbations from ``numpy.random.default_rng(seed)`` (vectorised, deterministic)."""
    p = p or Perturbation()
    if n < 1:
        raise GraspError(f"trials must be >= 1, got {n}", reason="invalid_trials")
    rng = np.random.default_rng(seed)
    t = rng.uniform(-p.translation, p.translation, (n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.deg2rad(rng.uniform(-p.rotation_deg, p.rotation_deg, n))
    mu = rng.uniform(*p.friction, n)
    mass = rng.uniform(*p.mass_scale, n)
    off = np.tile(np.eye(4), (n, 1, 1))
    off[:, :3, :3] = Rotation.from_rotvec(axis * angle[:, None]).as_matrix()
    off[:, :3, 3] = t
    return Draws(readonly(off), readonly(mu), readonly(mass))


@dataclass(frozen=True)
class RobustQuality:
    """Dex-Net's analytic robust quality under the trials' perturbations.

    Attributes
    ----------
    p_force_closure : float
        Fraction of draws whose closed-jaw contacts are in force closure.
    robust_epsilon : float
        Mean epsilon_L1 over the draws (0 for draws without two contacts).
    contacts_found : float
        Fraction of draws where both jaws met the surface.
    """

    p_force_closure: float
    robust_epsilon: float
    contacts_found: float


def jaw_contacts(mesh: Mesh, pose: np.ndarray, open_width: float
                 ) -> tuple[FloatArray, FloatArray] | None:
    """Where the two jaws first meet the surface when closing along the grasp's x axis.

    Returns ``(positions (2, 3), outward normals (2, 3))``, or None when a jaw meets nothing
    before the centre (the grasp closes on air on that side).
    """
    o, x = pose[:3, 3], pose[:3, 0]
    tm = mesh.trimesh
    out = []
    for sign in (1.0, -1.0):
        start = o + sign * 0.5 * open_width * x
        loc, _ray, tri = tm.ray.intersects_location(start[None], (-sign * x)[None],
                                                    multiple_hits=True)
        if len(loc) == 0:
            return None
        s = (loc - start) @ (-sign * x)
        ok = (s >= -1e-9) & (s <= 0.5 * open_width + 1e-9)
        if not ok.any():
            return None
        k = int(np.flatnonzero(ok)[np.argmin(s[ok])])
        out.append((loc[k], mesh.face_normals[tri[k]]))
    return (np.array([out[0][0], out[1][0]]), np.array([out[0][1], out[1][1]]))


def robust_quality(mesh: Mesh, pose: np.ndarray, open_width: float, draws: Draws, *,
                   patch_radius: float = 0.005, center: np.ndarray | None = None,
                   cone_edges: int = 8) -> RobustQuality:
    """PFC and robust epsilon of a parallel-jaw grasp under ``draws`` (see module docstring)."""
    c = mesh.center_of_mass if center is None else np.asarray(center, dtype=np.float64)
    fc, eps, found = 0, 0.0, 0
    for off, mu in zip(draws.offsets, draws.friction, strict=True):
        hit = jaw_contacts(mesh, pose @ off, open_width)
        if hit is None:
            continue
        found += 1
        p, n = hit
        q = grasp_quality(p, n, c, 1.0 / mesh.rho, friction=float(mu), cone_edges=cone_edges,
                          linf=False, contact_model="soft",
                          torsion=2.0 / 3.0 * float(mu) * patch_radius)
        fc += int(q.force_closure)
        eps += q.epsilon_l1
    n_draws = len(draws.friction)
    return RobustQuality(fc / n_draws, eps / n_draws, found / n_draws)


@dataclass(frozen=True)
class RobustResult:
    """N perturbed trials of one grasp.

    Attributes
    ----------
    successes, n_trials : int
    rate : float
    interval : (float, float)
        Wilson 95 % interval of the rate.
    trials : tuple of TrialResult
    quality : RobustQuality or None
        Dex-Net's analytic counterpart (None when no mesh was given).
    seed : int
    perturbation : Perturbation
    protocol : TrialProtocol
    sim_version : str
    seconds : float
        Wall time of all trials.
    seconds_per_trial : float
        Mean wall time of one trial inside its process (whatever the pool).
    cpu_seconds_per_trial : float
        Mean CPU time of one trial: the wall time it would take on an idle core.
    notes : tuple of str
        The object's caveats, and the rendering status when a filmstrip was asked for.
    filmstrip_png : bytes or None
        PNG of trial 0, one frame per phase end.
    """

    successes: int
    n_trials: int
    rate: float
    interval: tuple[float, float]
    trials: tuple[TrialResult, ...]
    quality: RobustQuality | None
    seed: int
    perturbation: Perturbation
    protocol: TrialProtocol
    sim_version: str
    seconds: float = field(compare=False)
    seconds_per_trial: float = field(compare=False)
    cpu_seconds_per_trial: float = field(default=0.0, compare=False)
    notes: tuple[str, ...] = ()
    filmstrip_png: bytes | None = field(default=None, compare=False, repr=False)

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures (no per-trial detail)."""
        q = self.quality
        return {
            "sim_version": self.sim_version, "successes": self.successes,
            "n_trials": self.n_trials, "rate": self.rate, "interval": list(self.interval),
            "p_force_closure": None if q is None else q.p_force_closure,
            "robust_epsilon": None if q is None else q.robust_epsilon,
            "seed": self.seed, "seconds": self.seconds,
            "seconds_per_trial": self.seconds_per_trial,
            "cpu_seconds_per_trial": self.cpu_seconds_per_trial,
            "failures": {f: sum(t.failure == f for t in self.trials)
                         for f in sorted({t.failure for t in self.trials})},
            "notes": list(self.notes),
        }


_SCENES: dict[str, TrialScene] = {}
"""Per-process cache of compiled scenes (a pool worker builds each grasp's scene once)."""


def _run_chunk(key: str, args: tuple[Any, ...], kwargs: dict[str, Any],
               jobs: list[tuple[np.ndarray, float, float]]) -> list[TrialResult]:
    scene = _SCENES.get(key)
    if scene is None:
        if len(_SCENES) >= 8:
            _SCENES.clear()
        scene = _SCENES[key] = TrialScene(*args, **kwargs)
    return [scene.run(offset=o, friction=mu, mass_scale=s) for o, mu, s in jobs]


def simulate_robust(obj: ObjectModel, gripper: Any, pose: np.ndarray, width: float, *,
                    mesh: Mesh | None = None, pre_grasp: np.ndarray | None = None,
                    open_width: float | None = None, trials: int = 16, seed: int = 0,
                    perturbation: Perturbation | None = None,
                    protocol: TrialProtocol | None = None, contact: ContactParams | None = None,
                    workers: int = 1, executor: Executor | None = None,
                    filmstrip_png: bool = False,
                    progress: Callable[[int, int], None] | None = None) -> RobustResult:
    """Run ``trials`` perturbed trials of one parallel-jaw grasp.

    Parameters
    ----------
    obj : ObjectModel
    gripper : JawSpec or gripper model
    pose : (4, 4) float
        Grasp pose (grasp frame -> object frame).
    width : float
        Grasp width (m).
    mesh : Mesh, optional
        The object's mesh, for Dex-Net's robust quality (skipped when None).
    trials, seed : int
    workers : int
        Processes to spread the trials over (1 = in this process, unless ``executor`` is given).
        Results do not depend on it: the draws are made first and each chunk of trials keeps
        its order.
    executor : concurrent.futures.Executor, optional
        A process pool to run the trials on (the service's or a bench's, kept warm across
        grasps: each worker compiles a grasp's scene once); ``workers`` chunks are submitted
        (at least 2 when an executor is given).
    filmstrip_png : bool
        Render trial 0 again with frames (the result's notes say when rendering is unavailable).
    progress : callable, optional
        ``progress(done, trials)`` after each trial (in this process), or after each chunk of
        trials when they run on a pool; it does not change the results.
    """
    p = perturbation or Perturbation()
    pr = protocol or TrialProtocol()
    draws = draw_perturbations(trials, seed, p)
    kwargs: dict[str, Any] = {"pre_grasp": pre_grasp, "open_width": open_width, "protocol": pr,
                              "contact": contact}
    t0 = time.perf_counter()
    scene = TrialScene(obj, gripper, pose, width, **kwargs)  # validates inputs here
    jobs = list(zip(draws.offsets, draws.friction, draws.mass_scale, strict=True))
    if (workers > 1 or executor is not None) and trials > 1:
        import hashlib
        import multiprocessing as mp

        n_chunks = min(max(workers, 2), trials)
        chunks = [list(c) for c in np.array_split(np.arange(trials), n_chunks)]
        key = hashlib.sha256(scene.xml.encode() + repr(pr).encode()).hexdigest()
        args = (obj, gripper, pose, width)
        own = executor is None
        ex = executor or ProcessPoolExecutor(max_workers=n_chunks,
                                             mp_context=mp.get_context("spawn"))
        try:
            futures = [ex.submit(_run_chunk, key, args, kwargs, [jobs[i] for i in c])
                       for c in chunks]
            if progress is not None:
                done = 0
                for f in as_completed(futures):
                    done += len(f.result())
                    progress(done, trials)
            results = [r for f in futures for r in f.result()]
        finally:
            if own:
                ex.shutdown()
    else:
        results = []
        for o, mu, s in jobs:
            results.append(scene.run(offset=o, friction=mu, mass_scale=s))
            if progress is not None:
                progress(len(results), trials)
    seconds = time.perf_counter() - t0
    notes = list(obj.notes)
    png = None
    if filmstrip_png:
        rend, status = renderer(scene.model, *scene.render_size)
        if rend is None:
            notes.append(status)
        else:
            try:
                o, mu, s = jobs[0]
                shot = scene.run(offset=o, friction=mu, mass_scale=s, render=True, renderer=rend)
                png = filmstrip(list(shot.frames))
            finally:
                rend.close()
    quality = None
    if mesh is not None:
        quality = robust_quality(mesh, pose, scene.open_width, draws,
                                 patch_radius=scene.contact.patch_radius,
                                 center=obj.mass.center_of_mass)
    k = sum(r.success for r in results)
    return RobustResult(
        successes=k, n_trials=trials, rate=k / trials, interval=wilson_interval(k, trials),
        trials=tuple(results), quality=quality, seed=seed, perturbation=p, protocol=pr,
        sim_version=pr.version, seconds=seconds,
        seconds_per_trial=float(np.mean([r.seconds for r in results])),
        cpu_seconds_per_trial=float(np.mean([r.cpu_seconds for r in results])),
        notes=tuple(notes),
        filmstrip_png=png,
    )


def simulate_grasp(obj: ObjectModel, grasp: Any, *, gripper: Any = None,
                   **kwargs: Any) -> RobustResult:
    """:func:`simulate_robust` of a :class:`graspcore.grippers.GripperGrasp`: its pose, width,
    pre-grasp pose and opening; the gripper is looked up by ``grasp.model`` unless given.

    Raises
    ------
    GraspError
        ``reason="invalid_grasp"`` for a grasp without a configuration (``failure`` set),
        ``"unsupported_gripper"`` for a hand (only parallel jaws are simulated).
    """
    if getattr(grasp, "failure", None) is not None or grasp.width is None:
        raise GraspError(f"the gripper grasp has no valid configuration "
                         f"({getattr(grasp, 'failure', None)})", reason="invalid_grasp")
    g = jaw_spec(gripper if gripper is not None else grasp.model)
    return simulate_robust(obj, g, grasp.pose, float(grasp.width), pre_grasp=grasp.pre_grasp,
                           open_width=grasp.pre_grasp_width, **kwargs)


__all__ = ["Draws", "JawSpec", "Perturbation", "RobustQuality", "RobustResult",
           "SIM_VERSION", "draw_perturbations", "jaw_contacts", "robust_quality",
           "simulate_grasp", "simulate_robust", "wilson_interval"]
