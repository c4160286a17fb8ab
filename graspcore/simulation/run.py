"""One simulation request end to end: a grasp JSON on a mesh, for a named gripper.

This is what ``graspdb simulate`` and the service's ``POST /simulate`` job both run:

1. :func:`gripper_grasp` reads the grasp. A **gripper grasp** (an object with ``pose`` (4x4,
   grasp frame -> object frame) and ``width``, as :meth:`GripperGrasp.to_json` writes; optional
   ``pre_grasp``, ``pre_grasp_width``, ``model``) is taken as it is. A **contact grasp** (an
   object with ``contacts``, or a list of them: the first is used) is first turned into a
   configuration of the gripper by :func:`graspcore.grippers.solve.solve`; no valid one is an
   ``invalid_grasp`` error naming the solver's failure.
2. :func:`graspcore.simulation.objects.object_model` builds the object (a stored or cached
   decomposition when given).
3. :func:`graspcore.simulation.robust.simulate_grasp` runs the perturbed trials.

:class:`Simulation` holds the outcome; :meth:`Simulation.to_json` is the stored / printed result
(``SIM_VERSION``, success rate, Wilson interval, per-trial outcomes, Dex-Net's robust quality, the
decomposition used and the caveats).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspcore.errors import GraspError, GraspSpecError
from graspcore.mesh import Mesh
from graspcore.simulation.objects import (
    DEFAULT_DENSITY,
    Decomposition,
    DecompositionCache,
    DecompositionParams,
    ObjectModel,
    object_model,
)
from graspcore.simulation.robust import RobustResult, simulate_grasp

__all__ = ["Simulation", "check_grasp", "gripper_grasp", "is_gripper_grasp", "simulate"]


def is_gripper_grasp(raw: Any) -> bool:
    """True for a gripper grasp JSON (an object with ``pose``), False for contacts."""
    return isinstance(raw, Mapping) and "pose" in raw


def _matrix(raw: Any, where: str) -> np.ndarray:
    try:
        m = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise GraspSpecError(f"{where} must be a 4x4 array of numbers") from None
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise GraspSpecError(f"{where} must be a finite 4x4 array")
    return m


def _width(raw: Any, where: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise GraspSpecError(f"{where} must be a number (m)")
    w = float(raw)
    if not (np.isfinite(w) and w > 0):
        raise GraspSpecError(f"{where} must be a positive finite number (m)")
    return w


def _from_json(raw: Mapping[str, Any], gripper: str, where: str) -> Any:
    from graspcore.grippers import GripperGrasp, get_gripper
    from graspcore.grippers.frames import translate_along_approach

    g = get_gripper(gripper)
    model = raw.get("model", gripper)
    if model != gripper:
        raise GraspSpecError(f"{where}.model is {model!r} but the gripper asked for is "
                             f"{gripper!r}")
    if raw.get("failure") is not None or raw.get("valid") is False:
        raise GraspSpecError(f"{where} carries no valid configuration "
                             f"(failure {raw.get('failure')!r})")
    if g.kind != "parallel_jaw":
        raise GraspError(f"only parallel-jaw grippers are simulated, not {g.kind!r}",
                         reason="unsupported_gripper")
    pose = _matrix(raw["pose"], f"{where}.pose")
    width = _width(raw.get("width"), f"{where}.width")
    pre = raw.get("pre_grasp")
    pre_pose = (_matrix(pre, f"{where}.pre_grasp") if pre is not None
                else translate_along_approach(pose, -0.05))
    pre_w = raw.get("pre_grasp_width")
    pre_width = None if pre_w is None else _width(pre_w, f"{where}.pre_grasp_width")
    return GripperGrasp(
        model=gripper, kind="parallel_jaw", pose=pose, width=width, joints=None,
        pre_grasp=pre_pose, pre_grasp_width=pre_width, approach=pose[:3, 2].copy(),
        contacts=np.zeros((0, 3)), normals=np.zeros((0, 3)),
        epsilon=float(raw.get("epsilon", 0.0) or 0.0), contact_model="soft", failure=None,
        detail="given")


def check_grasp(raw: Any, gripper: str, *, where: str = "grasp") -> None:
    """Validate a grasp JSON and the gripper without the mesh (what a request can be refused
    for up front): the errors of :func:`gripper_grasp` except those that need the mesh (contacts
    off the surface, no configuration for them)."""
    from graspcore.grasp import parse_grasps
    from graspcore.grippers import get_gripper

    g = get_gripper(gripper)
    if g.kind != "parallel_jaw":
        raise GraspError(f"only parallel-jaw grippers are simulated, not {g.kind!r}",
                         reason="unsupported_gripper")
    if isinstance(raw, Sequence) and not isinstance(raw, str | bytes) and raw \
            and is_gripper_grasp(raw[0]):
        raw, where = raw[0], f"{where}[0]"
    if is_gripper_grasp(raw):
        _from_json(raw, gripper, where)
    else:
        parse_grasps(raw, where=where)


def gripper_grasp(raw: Any, mesh: Mesh, gripper: str, *, where: str = "grasp") -> tuple[Any, bool]:
    """The :class:`~graspcore.grippers.GripperGrasp` to simulate, and whether it was solved.

    ``raw`` is one grasp JSON or a list of them (the first is used).

    Raises
    ------
    GraspSpecError
        A malformed grasp, an unknown gripper (``unknown_gripper``), a gripper grasp of another
        model, or contacts the gripper cannot realise (``invalid_grasp``, naming the failure).
    GraspError
        ``unsupported_gripper`` for a hand (only parallel jaws are simulated).
    """
    if isinstance(raw, Sequence) and not isinstance(raw, str | bytes) and raw \
            and is_gripper_grasp(raw[0]):
        raw, where = raw[0], f"{where}[0]"
    if is_gripper_grasp(raw):
        return _from_json(raw, gripper, where), False
    from graspcore.grasp import parse_grasps
    from graspcore.grippers import get_gripper
    from graspcore.grippers.solve import solve

    g = get_gripper(gripper)
    if g.kind != "parallel_jaw":
        raise GraspError(f"only parallel-jaw grippers are simulated, not {g.kind!r}",
                         reason="unsupported_gripper")
    contacts = parse_grasps(raw, where=where)[0]
    contacts.check_on_surface(mesh)
    solved = solve(g, mesh, contacts)
    if solved.failure is not None:
        raise GraspSpecError(f"{where}: no valid {gripper} configuration for these contacts "
                             f"({solved.failure}: {solved.detail})")
    return solved, True


@dataclass(frozen=True)
class Simulation:
    """A simulated grasp: the trials' result, the grasp simulated and the object model."""

    result: RobustResult
    grasp: Any
    """The :class:`~graspcore.grippers.GripperGrasp` simulated."""
    solved: bool
    """True when ``grasp`` was solved from contacts here."""
    object: ObjectModel

    def to_json(self) -> dict[str, Any]:
        """JSON-ready result: the summary, per-trial outcomes, grasp, decomposition, notes."""
        r, d, m = self.result, self.object.decomposition, self.object.mass
        out = r.summary()
        out["wilson_interval"] = out.pop("interval")
        out["robust_quality"] = None if r.quality is None else {
            "p_force_closure": r.quality.p_force_closure,
            "robust_epsilon": r.quality.robust_epsilon,
            "contacts_found": r.quality.contacts_found,
        }
        out["trials"] = [
            {"success": t.success, "failure": t.failure, "phase": t.phase, "held": t.held,
             "height": t.height, "displacement": t.displacement, "friction": t.friction,
             "mass": t.mass} for t in r.trials]
        out["grasp"] = self.grasp.to_json()
        out["solved"] = self.solved
        out["gripper"] = self.grasp.model
        out["object"] = {"mass": m.mass, "density": m.density, "volume": m.volume,
                         "mass_source": m.source}
        out["decomposition"] = {"method": d.method, "parts": d.n_parts,
                                "single_hull": d.single_hull, "reason": d.reason,
                                "params_key": d.params_key, "mesh_hash": d.mesh_hash,
                                "from_cache": d.from_cache, "seconds": d.seconds}
        out["filmstrip"] = r.filmstrip_png is not None
        return out


def simulate(mesh: Mesh, raw_grasp: Any, gripper: str, *, trials: int = 16, seed: int = 0,
             density: float = DEFAULT_DENSITY, decomposition: Decomposition | None = None,
             params: DecompositionParams | None = None, cache: DecompositionCache | None = None,
             method: str = "coacd", filmstrip_png: bool = False,
             progress: Callable[[int, int], None] | None = None, workers: int = 1,
             executor: Executor | None = None, where: str = "grasp") -> Simulation:
    """Read the grasp, build the object and run ``trials`` perturbed trials (module docstring).

    ``decomposition`` (e.g. read from the database) skips the decomposition; otherwise it is
    computed through ``cache`` with ``params`` and ``method`` (``"coacd"`` or
    ``"convex_hull"``). ``progress(done, trials)`` is called as trials finish.
    """
    if not (isinstance(density, int | float) and np.isfinite(density) and density > 0):
        raise GraspSpecError("density must be a positive number (kg/m^3)",
                             reason="invalid_parameter")
    grasp, solved = gripper_grasp(raw_grasp, mesh, gripper, where=where)
    obj = object_model(mesh, density=float(density), decomposition=decomposition,
                       params=params, cache=cache, method=method)
    r = simulate_grasp(obj, grasp, mesh=mesh, trials=trials, seed=seed,
                       filmstrip_png=filmstrip_png, progress=progress, workers=workers,
                       executor=executor)
    return Simulation(result=r, grasp=grasp, solved=solved, object=obj)

