"""Physical validation of grasps in MuJoCo: close, lift, shake and turn (optional ``graspdb[sim]``).

The package imports without MuJoCo or CoACD; building a scene without MuJoCo raises
:class:`graspcore.errors.GraspError` with reason ``simulation_unavailable``, and a decomposition
without CoACD falls back to the convex hull and says so. :func:`available` tells which are present.

Modules: :mod:`~graspcore.simulation.objects` (mass, convex decomposition, cache),
:mod:`~graspcore.simulation.scene` (MJCF), :mod:`~graspcore.simulation.trial` (the protocol,
``SIM_VERSION``), :mod:`~graspcore.simulation.robust` (perturbed trials, Wilson interval, Dex-Net
robust quality), :mod:`~graspcore.simulation.render` (filmstrip PNG).

Importing the package sets ``MUJOCO_GL=egl`` when it is unset and there is no display.
"""

from __future__ import annotations

import importlib.util
import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    # Headless offscreen rendering; must be set before mujoco is first imported.
    os.environ["MUJOCO_GL"] = "egl"

from graspcore.simulation.objects import (
    DEFAULT_DENSITY,
    ConvexPart,
    Decomposition,
    DecompositionCache,
    DecompositionParams,
    MassProperties,
    ObjectModel,
    decompose,
    decompose_cached,
    decomposition_bytes,
    decomposition_from_bytes,
    mass_properties,
    moved_decomposition,
    object_model,
)
from graspcore.simulation.robust import (
    Perturbation,
    RobustQuality,
    RobustResult,
    draw_perturbations,
    jaw_contacts,
    robust_quality,
    simulate_grasp,
    simulate_robust,
    wilson_interval,
)
from graspcore.simulation.scene import ContactParams, JawSpec, jaw_spec, scene_xml
from graspcore.simulation.trial import (
    SIM_VERSION,
    TrialProtocol,
    TrialResult,
    TrialScene,
    run_trial,
)


def available() -> dict[str, bool]:
    """Which optional simulation packages are importable: ``{"mujoco": ..., "coacd": ...}``."""
    return {name: importlib.util.find_spec(name) is not None for name in ("mujoco", "coacd")}


__all__ = [
    "DEFAULT_DENSITY", "SIM_VERSION", "ContactParams", "ConvexPart", "Decomposition",
    "DecompositionCache", "DecompositionParams", "JawSpec", "MassProperties", "ObjectModel",
    "Perturbation", "RobustQuality", "RobustResult", "TrialProtocol", "TrialResult", "TrialScene",
    "available", "decompose", "decompose_cached", "decomposition_bytes",
    "decomposition_from_bytes", "moved_decomposition", "draw_perturbations", "jaw_contacts",
    "jaw_spec", "mass_properties", "object_model", "robust_quality", "run_trial", "scene_xml",
    "simulate_grasp", "simulate_robust", "wilson_interval",
]
