"""Typed requests of the jobs (frozen, plain data: they cross the process boundary).

:class:`AdaptRequest` is what ``POST /adapt`` asks for. It is stored as the job row's
``options`` (:meth:`AdaptRequest.to_options`, the JSON the API serves) and read back by
whichever process runs the job (:meth:`AdaptRequest.from_options`); graspcore's parameters are
built from it field by field (:meth:`AdaptRequest.params`), so a field graspcore does not know
is an error, not silently dropped.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from graspcore.constants import GRASP
from graspcore.pipeline import AdaptParams

Upright = Literal["as_is", "pca", "auto"]
Units = Literal["auto", "m", "cm", "mm", "in"]
Method = Literal["default", "thesis"]
GripperName = Literal["parallel_jaw", "robotiq_2f85", "franka_hand", "three_finger"]
"""The gripper models of :data:`graspcore.grippers.GRIPPERS` (tests pin that they agree)."""


def default_upright(*, depth: bool) -> Upright:
    """The ``upright`` mode of a request that names none: ``as_is`` for depth images, ``auto``
    for meshes and clouds.

    A depth upload always comes with one camera pose per image (camera to world), so its points
    arrive in the world frame, +z up, the frame the demos are stored in; aligning it again can
    only lose (``bench/depth_latency.py``: 8 single rendered views of a mug, ``auto`` 6 of 8
    adapted, ``as_is`` 8 of 8; ``bench/real_input.py``'s view rows run ``as_is``). A mesh or a
    bare cloud may be in any frame, and ``auto`` never lost to ``as_is`` on upright meshes.
    """
    return "as_is" if depth else "auto"


@dataclass(frozen=True)
class AdaptRequest:
    """The options of one adaptation job (the form fields of ``POST /adapt``)."""

    k: int = 5
    """Candidates to try, nearest first."""
    demo_id: int | None = None
    """Adapt from this demo only (no ranking)."""
    category: str | None = None
    """Only demos of this category."""
    epsilon: float = 0.01
    friction: float = GRASP.friction
    upright: Upright = "auto"
    """How the upload is stood up: ``auto`` (the default: aligned to the best candidate),
    ``as_is`` or ``pca``."""
    units: Units = "auto"
    """Length unit of the upload (graspcore.units); auto guesses cm/mm with a warning."""
    label: str | None = None
    """Only demo grasps with this label."""
    seed: int = 0
    require_similar: bool = False
    """When the upload is novel (no stored demo is similar), adapt nothing: the result is
    ``success: false``, ``outcome: "no_similar_demo"``."""
    labels: tuple[str, ...] | None = None
    """Only demo grasps with these labels, in order of preference (overrides ``label``)."""
    method: Method = "default"
    """``thesis``: the thesis's algorithm as written (graspcore.pipeline.method_params)."""
    gripper: GripperName | None = None
    """Also solve this gripper's configuration (None: contacts only)."""
    simulate: int = 0
    """Physical validation of the chosen grasp's gripper configuration: this many MuJoCo trials
    (0: off). Needs a parallel-jaw ``gripper``; the result gets a ``simulation`` member."""
    simulate_rank: int = 0
    """Choose by simulation (``AdaptParams.simulate_rank``): this many seeded MuJoCo trials of
    every accepted grasp's gripper configuration, the best reported (0: off). Needs a
    parallel-jaw ``gripper``; the result gets a ``simulation_ranking`` member."""
    complete: Literal["none", "revolution"] = "none"
    """Cloud and depth uploads: how the partial cloud was completed (the stored bundle
    carries it too, :class:`service.jobs.uploads.CloudUpload`; here so the job's options say
    it). Not a pipeline parameter."""

    def to_options(self) -> dict[str, Any]:
        """The stored ``options`` JSON (every field, in declaration order)."""
        return asdict(self)

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> AdaptRequest:
        """The request a stored ``options`` JSON describes (unknown keys are an error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown adaptation options: {', '.join(unknown)}")
        options = dict(options)
        if options.get("labels") is not None:  # a JSON list
            options["labels"] = tuple(options["labels"])
        return cls(**options)

    def params(self, *, demo_samples: int, simulate_geometry: str = "coacd") -> AdaptParams:
        """graspcore's pipeline parameters for this request (``simulate_geometry``: the
        collision geometry of ``simulate_rank``'s trials, ``Settings.sim_decomposition``)."""
        return AdaptParams(k=self.k, epsilon=self.epsilon, friction=self.friction,
                           upright=self.upright, units=self.units, label=self.label,
                           seed=self.seed, demo_samples=demo_samples, labels=self.labels,
                           method=self.method, gripper=self.gripper,
                           simulate_rank=self.simulate_rank,
                           simulate_geometry=simulate_geometry)

    def no_demos_detail(self) -> str:
        """The ``no-demos`` problem's detail for this request."""
        return "no stored demo to adapt from" + (
            f" in category {self.category!r}" if self.category else "")


SIMULATE_RANK_FORM_MAX = 32
"""Most ``POST /adapt simulate_rank`` trials per grasp (graspcore allows more): with up to
``k`` candidates of a few grasps each, 32 trials a grasp stay within the extra
``cpu_timeout`` the job gets (:attr:`service.settings.Settings.longest_job`) on small meshes."""


SIMULATE_KIND = "simulate"
"""``adaptations.kind`` of a simulation job (an adaptation job's is ``"adapt"``)."""


@dataclass(frozen=True)
class SimulateRequest:
    """The options of one simulation job (the form fields of ``POST /simulate``).

    The mesh is the job row's upload (or the stored mesh of ``demo_id``, copied into the row).
    """

    grasp: Any
    """The grasp JSON: a gripper grasp (``pose``, ``width``) or a contact grasp."""
    gripper: str
    trials: int = 16
    seed: int = 0
    density: float = 500.0
    demo_id: int | None = None
    """The mesh came from this stored demo."""
    filmstrip: bool = True
    """Render a filmstrip PNG of trial 0 (when rendering is available)."""

    def to_options(self) -> dict[str, Any]:
        """The stored ``options`` JSON (every field, in declaration order)."""
        return asdict(self)

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> SimulateRequest:
        """The request a stored ``options`` JSON describes (unknown keys are an error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown simulation options: {', '.join(unknown)}")
        return cls(**options)


def request_of(kind: str, options: dict[str, Any]) -> AdaptRequest | SimulateRequest:
    """The request of a stored job of ``kind``."""
    if kind == SIMULATE_KIND:
        return SimulateRequest.from_options(options)
    return AdaptRequest.from_options(options)
