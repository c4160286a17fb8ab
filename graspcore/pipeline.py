"""The one entry point: adapt the grasps of ranked demo candidates to a new mesh.

:func:`adapt` runs four named steps:

1. :func:`prepare_target` -- stand the new mesh up (:mod:`graspcore.upright`), refine it when it
   is coarse (:func:`refine_mesh`), compute its features and its contact-search graph;
2. :func:`try_candidate` -- for each candidate, best first: correspond (thesis ch. 6,
   :func:`graspcore.correspondence.correspond`), then adapt each of its demo grasps (thesis 7.1,
   :func:`graspcore.adaptation.adapt_grasp`) and :func:`judge` it; stop at the first candidate
   with an accepted grasp, trying at most ``k`` (with ``fallback``);
3. :func:`judge` -- accept a grasp, or say why not;
4. :func:`choose` -- the successful candidate, or the one with the best attempt, marked
   unsuccessful: a poor grasp is a result, not an exception.

Every attempt is reported, in the caller's frame and vertex numbering.

Acceptance (DESIGN.md section 3): a grasp succeeds when the correspondence's mean confidence is
at least ``min_confidence``, ``epsilon_L1 > epsilon``, no contact drifted farther than
``drift_limit * rho`` from where the correspondence put it, and every contact lies in the
correspondence image of its demonstrated region (:mod:`graspcore.regions`; with
``regions=False``, the older height rule ``height_limit``: height and side of the wall) and,
with ``part_check``, matches its demo contact's part descriptor (:mod:`graspcore.parts`: a test
on the two meshes' own body profiles that does not go through the correspondence).

Selection: the result lists every adapted grasp of the chosen demo in preference order (the
demo's order, or ``labels``); the chosen grasp is the first that succeeded, not the one of
highest quality (when none succeeded, the one of highest quality, marked unsuccessful).

Methods. ``method="thesis"`` runs the thesis's algorithm as written (chs. 6-7): the MRF with
its potentials and parameters over all labels (no top-k pruning), the product over ordered
pairs of its worked example (each pair's potential squared: sigma_g, sigma_c effectively
divided by sqrt 2), no re-labelling or second BP pass, no refinement onto the full mesh, no
snapping, no regions, the neighbourhood of every stay/move combination on the mesh's own
vertex graph, quality epsilon_L1 alone (0 without force closure), no shape keeping, no refining
of coarse meshes, and acceptance by ``epsilon_L1 > epsilon`` alone (see :func:`method_params`).
``method="default"`` is the thesis plus these named additions: top-32 label pruning, one
potential per unordered pair, geodesic re-labelling and a second BP pass, affine refinement onto
the full mesh (:mod:`graspcore.correspondence`), snapping (``snap_radius``), demonstrated
regions (``regions``) checked by part descriptors (``part_check``), a coarse search graph
(``spacing``), single-contact moves (``moves``; optionally a best-first continuation past the
climb's local maximum, ``search``), the distance to force closure as the score below force
closure, shape keeping (``keep_shape``, ``drift_limit``), refining coarse meshes
(``refine_coarse``) and the confidence, drift and region gates.

With ``gripper`` set, a grasp that passes is then given a gripper configuration
(:func:`judge_gripper`, :func:`graspcore.grippers.solve.solve` on the searched mesh, preferring
the demo grasp's approach); when none is valid the grasp fails with the solver's reason
(``width_out_of_stroke``, ``no_collision_free_approach``, ``ik_residual`` ...) and the pipeline
falls back exactly as for epsilon. Among the valid configurations the solver takes the one
that stays executable under the most perturbed draws (:data:`GRIPPER_SOLVE`,
:func:`graspcore.grippers.solve.robustness`): measured in MuJoCo, the first configuration
nearest the demo's approach, opened 5 mm a side, failed mostly because a pad struck the object
on approach under the trials' +-5 mm pose error (``bench/results/simulation.md``). A grasp
whose configuration is accepted but not *firm* (:func:`firm_gripper`: the robustness score
discounted for a pre-grasp margin below twice the pose error, under ``robust_enough``) does not
end the fall back: the next candidates are tried for a firm one, and the first accepted grasp
is reported, with a warning, only when none is. Before that, a parallel jaw is also tried on
antipodal pairs inside the grasp's demonstrated regions (:func:`region_pairs`; the
configuration's contacts then differ from the climbed ones, as with the transferred contacts):
the climb maximises the point contacts' epsilon, not the jaw's pre-grasp margin.
"""

from __future__ import annotations

import hashlib
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from graspcore.adaptation import (
    MOVES,
    SEARCHES,
    SNAP_RADIUS,
    AdaptedGrasp,
    SearchGraph,
    adapt_grasp,
    contact_normals,
    contact_signature,
    search_graph,
    vertex_graph,
)
from graspcore.alignment import Alignment, AlignParams
from graspcore.constants import GRASP, WORK
from graspcore.correspondence import Correspondence, CorrespondenceParams, correspond
from graspcore.errors import GraspError, GraspSpecError, MeshError, invalid_parameter, wrong_type
from graspcore.features import MeshFeatures, compute_features, connected_graph
from graspcore.grasp import Grasp
from graspcore.grippers import GRIPPERS, GripperGrasp, ParallelJawGripper, get_gripper
from graspcore.grippers.solve import SolveParams
from graspcore.grippers.solve import solve as solve_gripper
from graspcore.mesh import Mesh
from graspcore.params import Params
from graspcore.parts import part_mask, profile_of
from graspcore.regions import REGION_RADIUS, demo_regions, region_image
from graspcore.typed import BoolArray, FloatArray, readonly
from graspcore.units import UNITS_MODES, UnitsResult, apply_units
from graspcore.upright import (
    CONSULT_CONFIDENCE,
    UPRIGHT_MODES,
    alignment_warning,
    consensus_upright,
    stand_upright,
)


@dataclass(frozen=True)
class Candidate:
    """A stored demo offered for adaptation.

    Attributes
    ----------
    demo_id : int or str
    mesh : Mesh
        The demo mesh (upright, +z up).
    grasps : sequence of Grasp
        Its demo grasps (normals may be missing; they come from the mesh).
    distance : float
        Descriptor distance to the new mesh (reported, not used).
    features : MeshFeatures, optional
        Cached features; computed (including the grasps' contact vertices) when None. Cached
        features should include the contact vertices; otherwise the nearest sample is used.
    name : str
    vertex_parts : (n,) int, optional
        Part index of each demo vertex, when the demo has part labels: each contact's
        demonstrated region is then its part (else a geodesic patch, :mod:`graspcore.regions`).
    part_names : tuple of str
        Names of the parts ``vertex_parts`` indexes.
    """

    demo_id: int | str
    mesh: Mesh
    grasps: Sequence[Grasp]
    distance: float = 0.0
    features: MeshFeatures | None = None
    name: str = ""
    vertex_parts: np.ndarray | None = field(default=None, compare=False)
    part_names: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class Observed:
    """What a sensor saw of the new mesh (a surface reconstructed from a point cloud).

    With it, :func:`adapt` places and moves contacts only on observed surface
    (:func:`restrict_to_observed`), fails a grasp with a contact on unobserved surface
    (``unobserved_contact``: the next candidate is tried), reports each contact's distance to
    the nearest observed point and a confidence (:meth:`confidence`).

    Attributes
    ----------
    vertex_unobserved : (n,) bool
        Per vertex of the new mesh: no observed point within ``support``
        (:attr:`graspcore.pointcloud.Reconstruction.vertex_unobserved`).
    points : (m, 3) float64
        The observed points, in the new mesh's frame and units.
    support : float
        Distance (the new mesh's units) within which a point supports the surface.
    observed_share : float
        Share of the surface area that is observed, in [0, 1].
    seen : (k, 3) float64, optional
        When ``points`` include inferred ones (a cloud completed by revolution,
        :func:`graspcore.pointcloud.complete_by_revolution`): the points actually observed.
        ``points`` and ``vertex_unobserved`` then say where contacts may go (the completion
        counts as support), while :meth:`distance` and :meth:`confidence` (what the result
        reports) are to ``seen``. None: ``points`` are all observed.
    """

    vertex_unobserved: BoolArray
    points: FloatArray
    support: float
    observed_share: float = 1.0
    seen: FloatArray | None = None

    @classmethod
    def from_reconstruction(cls, rec: Any, points: np.ndarray) -> Observed:
        """From a :class:`graspcore.pointcloud.Reconstruction` and its cloud's points."""
        return cls(readonly(np.asarray(rec.vertex_unobserved, dtype=bool)),
                   readonly(np.asarray(points, dtype=np.float64)), float(rec.support),
                   float(rec.observed_share))

    def distance(self, positions: np.ndarray) -> FloatArray:
        """(c,) distance of each position to the nearest observed point (``seen`` when
        given)."""
        from graspcore.pointcloud import ObservedSurface

        return ObservedSurface(self.points if self.seen is None else self.seen
                               ).distance(positions)

    def support_distance(self, positions: np.ndarray) -> FloatArray:
        """(c,) distance of each position to the nearest supporting point (``points``:
        observed or, with a completion, inferred)."""
        from graspcore.pointcloud import ObservedSurface

        return ObservedSurface(self.points).distance(positions)

    def confidence(self, distances: np.ndarray) -> float:
        """Confidence in [0, 1] of a grasp whose contacts lie ``distances`` from the nearest
        observed point: ``observed_share * mean(exp(-(d / support)^2))``: 1 for a fully
        observed object touched on observed points, lower the less was seen and the farther
        the contacts are from what was."""
        d = np.asarray(distances, dtype=np.float64)
        on = float(np.exp(-(d / max(self.support, 1e-12)) ** 2).mean()) if len(d) else 0.0
        return float(self.observed_share * on)


@dataclass(frozen=True)
class AdaptParams(Params):
    """Parameters of :func:`adapt`, valid by construction (:mod:`graspcore.params`).

    ``AdaptParams.from_options(options)`` builds one from a mapping and refuses unknown keys.

    Attributes
    ----------
    k : int
        Most candidates tried (with ``fallback``).
    epsilon : float
        Quality a grasp must exceed (thesis: 0.01).
    friction, cone_edges : float, int
    upright : {"as_is", "pca", "auto"}
        ``pca`` stands the new mesh up first (:func:`graspcore.upright.align_upright`);
        ``auto`` turns it into the best candidate's frame (:func:`graspcore.upright.auto_upright`:
        one alignment, against ``candidates[0]``, used for every candidate; when its confidence
        is below ``align_consult`` the next candidates are aligned to as well and vote on the up
        axis, :func:`graspcore.upright.consensus_upright`; the result reports the alignment
        used as ``alignment``, with a warning below
        :data:`~graspcore.upright.LOW_ALIGNMENT_CONFIDENCE` that tells a doubtful up axis from
        a doubtful turn about it, :func:`graspcore.upright.alignment_warning`). Results are
        reported in the mesh's original frame.
    align_consult : float
        ``upright="auto"``: below this confidence of the alignment to the first candidate (its
        up axis's, :attr:`~graspcore.alignment.Alignment.up_confidence`, unless
        ``alignment.consult_on`` says otherwise), up to
        :data:`~graspcore.upright.CONSULT_REFERENCES` candidates are aligned to and vote
        (0: the first candidate's alignment only).
    alignment : AlignParams, optional
        ``upright="auto"``: the alignment's parameters (None: ``AlignParams(seed=seed)``;
        ``AlignParams(**graspcore.alignment.THOROUGH)`` is the previous, slower alignment).
    units : {"auto", "m", "cm", "mm", "in"} or None
        Length unit of the new mesh's coordinates (:func:`graspcore.units.apply_units`): the
        mesh is converted to metres before anything else, and every result is reported back
        in its own units (the upright transform includes the scale). ``auto`` guesses
        centimetres or millimetres from an implausible size, with a warning; an implausible
        size is a ``MeshError("implausible_size")``. None (the default): metres, unchecked.
    label : str, optional
        Adapt only the demo grasps with this label (else every grasp of the demo).
    labels : tuple of str, optional
        Adapt only the demo grasps with these labels, in this order of preference (the chosen
        grasp is the first that succeeds); overrides ``label``.
    method : {"default", "thesis"}
        ``thesis``: the thesis's algorithm as written (the module docstring,
        :func:`method_params`); the fields it fixes are ignored.
    regions : bool
        Keep each contact in the correspondence image of its demonstrated region
        (:mod:`graspcore.regions`) while snapping and climbing, accept only grasps whose
        contacts are all inside it, and report per contact which region it is in. False: the
        height rule ``height_limit`` instead.
    region_radius : float
        Geodesic patch radius for demos without part labels, fraction of sqrt(area).
    region_margin : float
        With ``regions``: erode each region image along the surface by this multiple of the
        correspondence's sample spacing on the new mesh, ``sqrt(area / demo samples)``, before
        use (:func:`erode_regions`; a region it would empty is kept whole; 0 = off, the
        default). 0.5 keeps the vertices inside whichever way the image's border falls
        between two samples.
    core_margin : float
        With ``regions``: adapt each demo grasp first inside its regions eroded by this
        multiple of the sample spacing (as ``region_margin``, :func:`erode_regions`), but by
        at most :data:`CORE_FRACTION` of each region's depth (a narrow region keeps its
        middle), so a contact is kept away from a region's border, where the correspondence's
        image is least sure; only when that grasp is not accepted, adapt it again in the whole
        regions (the reported rounds and evaluations are those of both passes). 0 (the
        default): one pass.
        Measured at 0.5 on the 77-case quick bench (``bench/results/adaptation.md``): it fixes
        a goblet's stem/bowl junction and loses two small parts (a cup's lip, a goblet's foot),
        real 83.3 / 81.5 / 75.9 -> 81.5 / 81.5 / 75.9 % at epsilon 0.01 / 0.03 / 0.06,
        generated unchanged; so not the default.
    part_check : bool
        With ``regions``: also require each contact to match its demo contact's part
        descriptor (:mod:`graspcore.parts`: height, rank of the body radius at that height,
        appendage or not), a test on each mesh's own geometry that does not go through the
        correspondence. A contact's region is then its correspondence image intersected with
        the matching vertices (the matching vertices alone where the image has none of them);
        a contact put outside is moved into them (:func:`graspcore.adaptation.snap_contacts`),
        and a grasp with a contact outside, or a contact no vertex matches, fails
        ``off_region`` (so the pipeline falls back).
    shape_tie_break : bool
        With ``keep_shape``: the shape penalty only breaks near-ties of quality and never stops
        the climb (:func:`graspcore.adaptation.hill_climb`); False subtracts it from the score.
    demo_samples, new_samples : int
        Correspondence samples on the demo and the new mesh.
    seed : int
    keep_shape : bool
        Keep the adapted grasp's shape close to the demo's: penalise changes of the pairwise
        contact distances and heights (``shape_weight``) and never move a contact more than
        ``drift_limit * rho`` from its transferred position during the search.
    shape_weight : float
    drift_limit : float
        A grasp whose contact drifted farther than this fraction of rho fails.
    fallback : bool
        Try the next candidate when one fails (else only the first).
    snap_radius : float
        After the transfer, move each contact to the vertex within this fraction of rho that
        best matches the demo contact's height and normal
        (:func:`~graspcore.adaptation.snap_contacts`; 0 = off).
    spacing : float
        Search-graph spacing, fraction of rho.
    refine_coarse : bool
        Contacts are mesh vertices, so a low-poly mesh (a cup modelled as two rings of
        vertices) offers no contact halfway up its side. When an edge of the new mesh is longer
        than ``4 * spacing * rho``, adapt on a copy whose long edges are split to that size
        (:func:`refine_mesh`; the same surface); contacts that land on added vertices are
        reported with vertex index -1 (their positions and normals are exact).
    moves : {"single", "pairs", "all"}
    search : {"greedy", "best_first"}
        ``greedy`` (default; always with ``method="thesis"``): the hill climbing alone, ending
        at its first local maximum. ``best_first``: the candidates are first tried with the
        greedy climb; only when none has an accepted grasp are they tried again, in order and
        with their correspondences, with a best-first search that continues a climb ending
        below ``epsilon`` over the same neighbourhood inside the regions and the drift limit,
        ordered by quality with the shape penalty breaking ties only, for up to
        ``expansions`` nodes (:func:`graspcore.adaptation.hill_climb`); the attempts of both
        passes are reported (with ``simulate_rank``: one pass, searched). Measured on the
        77-case quick bench (``bench/results/adaptation.md``): real cases 83.3 / 81.5 / 75.9 ->
        85.2 / 81.5 / 77.8 % at epsilon 0.01 / 0.03 / 0.06, no case lost, generated unchanged;
        searching before falling back (the first version) lost a case the fallback demo
        solved. Not yet the default: when every candidate fails, the attempts double, and
        with one candidate and one label it is the unstaged search, which put a goblet's foot
        grasp on the stem (``bench/results/parts.md``).
    expansions : int
        Budget of the best-first search (nodes expanded, each costing one neighbourhood's
        quality evaluations).
    max_rounds : int
    min_confidence : float
        A candidate whose correspondence has lower mean confidence fails without adapting.
    height_limit : float or None
        Used only with ``regions=False``: a grasp fails (``off_region``) when a contact's
        height, as a fraction of the object's height, differs from its demo contact's by more
        than this, or when a contact lies on the opposite side of a wall (radial normal
        component of the other sign, both beyond 0.3 in magnitude: the inside of a glass for
        the outside). None disables the check.
    correspondence : CorrespondenceParams, optional
        None for the defaults.
    gripper : str or None
        A gripper model of :data:`graspcore.grippers.GRIPPERS` (``"parallel_jaw"``,
        ``"robotiq_2f85"``, ``"franka_hand"``, ``"three_finger"``): an accepted grasp must also
        get a valid configuration of it (:func:`judge_gripper`), reported in
        :attr:`AdaptationResult.gripper`. None (default): contacts only.
    gripper_solve : SolveParams or None
        The gripper solver's parameters (its ``seed`` is ``seed``). None:
        :data:`GRIPPER_SOLVE`, the solver's defaults with ``select="robust"`` (the most robust
        of the valid approaches, with the widest free pre-grasp opening).
    gripper_demo_hint : bool
        True (default): a demo grasp without a stored approach gets as the gripper's approach
        hint the approach of its own configuration on the demo (:func:`judge_gripper`); False:
        no hint (the solver's default approach).
    simulate_rank : int
        0 (default): off. N > 0 (needs a parallel-jaw ``gripper``): every accepted grasp's
        gripper configuration gets N perturbed MuJoCo trials
        (:func:`graspcore.simulation.simulate_grasp`, seeded by ``seed``) and the result
        reports the one with the highest simulated success (ties: the earlier in the ranking
        and the demo's preference order) instead of the first accepted. Candidates are tried
        down the ranking (up to ``k`` with ``fallback``) until one has an accepted grasp whose
        success reaches ``simulate_threshold``; when none does, the best simulated grasp is
        still reported, with a warning. See :attr:`AdaptationResult.simulation_ranking`.
    simulate_threshold : float
        In [0, 1]: the simulated success that ends the fall back.
    simulate_geometry : str
        Collision geometry of the simulated object: ``"coacd"`` (approximate convex
        decomposition, the faithful one) or ``"convex_hull"`` (one hull: fast, but it closes
        cavities and handles). ``adapt(simulation_model=...)`` overrides it (a cached model).
    """

    k: int = 5
    epsilon: float = GRASP.good_epsilon
    friction: float = GRASP.friction
    cone_edges: int = GRASP.cone_edges
    upright: str = "as_is"
    align_consult: float = CONSULT_CONFIDENCE
    alignment: AlignParams | None = None
    units: str | None = None
    label: str | None = None
    demo_samples: int = 60
    new_samples: int = 170
    seed: int = 0
    keep_shape: bool = True
    shape_weight: float = 0.05
    drift_limit: float = 0.3
    fallback: bool = True
    snap_radius: float = SNAP_RADIUS
    spacing: float = 0.03
    refine_coarse: bool = True
    moves: str = "single"
    max_rounds: int = 30
    min_confidence: float = 0.0
    height_limit: float | None = 0.15
    correspondence: CorrespondenceParams | None = None
    labels: tuple[str, ...] | None = None
    method: str = "default"
    regions: bool = True
    region_radius: float = REGION_RADIUS
    part_check: bool = True
    shape_tie_break: bool = False
    search: str = "greedy"
    expansions: int = 60
    region_margin: float = 0.0
    core_margin: float = 0.0
    gripper: str | None = None
    gripper_solve: SolveParams | None = None
    gripper_demo_hint: bool = True
    simulate_rank: int = 0
    simulate_threshold: float = 0.5
    simulate_geometry: str = "coacd"

    @property
    def preference(self) -> tuple[str, ...] | None:
        """The labels to adapt, in order of preference (None: every grasp, the demo's order)."""
        if self.labels is not None:
            return tuple(self.labels)
        return None if self.label is None else (self.label,)

    def validate(self) -> None:
        """Raise :func:`~graspcore.errors.invalid_parameter` for the first bad field."""
        def bad(name: str, rule: str) -> None:
            raise invalid_parameter(name, rule, getattr(self, name))

        if int(self.k) != self.k or self.k < 1:
            bad("k", "an integer >= 1")
        if not (np.isfinite(self.epsilon) and self.epsilon >= 0):
            bad("epsilon", "a finite number >= 0")
        if self.upright not in UPRIGHT_MODES:
            bad("upright", f"one of {', '.join(UPRIGHT_MODES)}")
        if not 0.0 <= float(self.align_consult) <= 1.0:
            bad("align_consult", "a number in [0, 1]")
        if self.units is not None and self.units not in UNITS_MODES:
            bad("units", f"None or one of {', '.join(UNITS_MODES)}")
        if self.moves not in MOVES:
            bad("moves", f"one of {', '.join(MOVES)}")
        if self.search not in SEARCHES:
            bad("search", f"one of {', '.join(SEARCHES)}")
        if isinstance(self.expansions, bool) or int(self.expansions) != self.expansions \
                or not 0 <= self.expansions <= 10000:
            bad("expansions", "an integer in [0, 10000]")
        for name in ("demo_samples", "new_samples"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 4:
                bad(name, "an integer >= 4")
        if not (np.isfinite(self.drift_limit) and self.drift_limit > 0):
            bad("drift_limit", "a number > 0 (a fraction of rho)")
        if not (np.isfinite(self.snap_radius) and 0 <= self.snap_radius <= 1):
            bad("snap_radius", "in [0, 1] (a fraction of rho)")
        if not (np.isfinite(self.shape_weight) and self.shape_weight >= 0):
            bad("shape_weight", "a number >= 0")
        if self.height_limit is not None and not (
                np.isfinite(self.height_limit) and self.height_limit > 0):
            bad("height_limit", "a number > 0 or None")
        if not 0 <= self.min_confidence <= 1:
            bad("min_confidence", "in [0, 1]")
        if self.gripper is not None and self.gripper not in GRIPPERS:
            bad("gripper", f"None or one of {', '.join(sorted(GRIPPERS))}")
        if self.method not in METHODS:
            bad("method", f"one of {', '.join(METHODS)}")
        if self.labels is not None and (
                isinstance(self.labels, str) or len(self.labels) == 0
                or not all(isinstance(x, str) and x for x in self.labels)):
            bad("labels", "a non-empty sequence of non-empty strings, or None")
        if not (np.isfinite(self.region_margin) and 0 <= self.region_margin < 1):
            bad("region_margin", "a number in [0, 1) (a multiple of the sample spacing)")
        if not (np.isfinite(self.core_margin) and 0 <= self.core_margin < 1):
            bad("core_margin", "a number in [0, 1) (a multiple of the sample spacing)")
        if not (np.isfinite(self.region_radius) and self.region_radius > 0):
            bad("region_radius", "a number > 0 (a fraction of sqrt(area))")
        if isinstance(self.simulate_rank, bool) or int(self.simulate_rank) != \
                self.simulate_rank or not 0 <= self.simulate_rank <= SIMULATE_RANK_MAX:
            bad("simulate_rank", f"an integer in [0, {SIMULATE_RANK_MAX}]")
        if not (np.isfinite(self.simulate_threshold) and 0 <= self.simulate_threshold <= 1):
            bad("simulate_threshold", "in [0, 1]")
        if self.simulate_geometry not in SIMULATE_GEOMETRIES:
            bad("simulate_geometry", f"one of {', '.join(SIMULATE_GEOMETRIES)}")
        if self.simulate_rank and (self.gripper is None
                                   or GRIPPERS[self.gripper].kind != "parallel_jaw"):
            bad("simulate_rank", "0 unless gripper is a parallel-jaw model")


SIMULATE_RANK_MAX = 256
"""Most trials per grasp of :attr:`AdaptParams.simulate_rank`."""

SIMULATE_GEOMETRIES = ("coacd", "convex_hull")
"""Values of :attr:`AdaptParams.simulate_geometry`."""


CORE_FRACTION = 1 / 3
"""``AdaptParams.core_margin`` erodes a region by at most this fraction of its depth."""

METHODS = ("default", "thesis")
"""Values of :attr:`AdaptParams.method`."""

THESIS_MAX_NEIGHBOURS = 65536
"""The thesis's every stay/move combination can be large (4 contacts of degree 8: 6560)."""


def method_params(params: AdaptParams) -> AdaptParams:
    """The parameters ``params.method`` runs with.

    ``default`` returns ``params``. ``thesis`` fixes: the correspondence's ``top_k=None``,
    ``relabel_iterations=0``, ``ordered_pairs=True``, ``refine=False``, ``spectral=False`` (its
    sigmas, iterations and tolerance are kept: the defaults are the thesis's 0.03 / 0.3 / 0.4 and
    30);
    ``snap_radius=0``, ``keep_shape=False``, ``moves="all"``, ``refine_coarse=False``,
    ``regions=False``, ``part_check=False``, ``height_limit=None``, ``min_confidence=0``,
    ``search="greedy"`` (the thesis's hill climbing stops at its first local maximum).
    :func:`prepare_target` then searches the mesh's vertex graph, the climb scores epsilon_L1
    alone and :func:`judge` checks epsilon alone.
    """
    if params.method != "thesis":
        return params
    corr = replace(params.correspondence or CorrespondenceParams(), top_k=None,
                   relabel_iterations=0, ordered_pairs=True, refine=False, spectral=False)
    return replace(params, snap_radius=0.0, keep_shape=False, moves="all", refine_coarse=False,
                   regions=False, part_check=False, height_limit=None, min_confidence=0.0,
                   search="greedy", correspondence=corr)


@dataclass(frozen=True)
class Attempt:
    """One (candidate, demo grasp) attempt.

    Attributes
    ----------
    demo_id, grasp_label, distance
    bp_iterations : int
    converged : bool
    mean_confidence : float
    initial_epsilon, final_epsilon : float
    outcome : {"success", "failed"}
    reason : str
        ``ok``, ``epsilon_not_reached`` (with the search's stop reason), ``drifted``,
        ``low_confidence``, ``off_region``, ``unobserved_contact`` (point-cloud input: a
        contact on surface no point supports), ``no_matching_grasp``, or (with a gripper) the
        solver's failure code (:data:`graspcore.grippers.FAILURE_REASONS`).
    seconds : dict
        ``demo_features``, ``correspond`` (carried by the first attempt on a demo; later
        attempts on the same demo share it and show 0), ``adapt``, and ``gripper`` when a
        gripper was solved.
    rounds, evaluations : int
    max_drift : float
        Largest contact drift, fraction of rho.
    grasp : AdaptedGrasp or None
    gripper : GripperGrasp or None
        The gripper configuration solved for the grasp (in the searched, upright frame), when
        ``AdaptParams.gripper`` was set and the grasp passed the other checks.
    """

    demo_id: int | str
    grasp_label: str
    distance: float
    bp_iterations: int
    converged: bool
    mean_confidence: float
    initial_epsilon: float
    final_epsilon: float
    outcome: str
    reason: str
    seconds: dict[str, float] = field(compare=False)
    rounds: int = 0
    evaluations: int = 0
    max_drift: float = 0.0
    grasp: AdaptedGrasp | None = field(default=None, compare=False)
    distance_to_observed: tuple[float, ...] | None = None
    """Point-cloud input only: each contact's distance to the nearest observed point."""
    confidence: float | None = None
    """Point-cloud input only: :meth:`Observed.confidence` of the grasp."""
    gripper: GripperGrasp | None = field(default=None, compare=False)

    def to_json(self) -> dict[str, Any]:
        out = self._base_json()
        if self.distance_to_observed is not None:
            out["distance_to_observed"] = [float(d) for d in self.distance_to_observed]
            out["confidence"] = self.confidence
        if self.gripper is not None:
            out["gripper_failure"] = self.gripper.failure
            out["gripper_detail"] = self.gripper.detail
        return out

    def _base_json(self) -> dict[str, Any]:
        return {
            "demo_id": self.demo_id, "grasp_label": self.grasp_label,
            "distance": float(self.distance), "bp_iterations": int(self.bp_iterations),
            "converged": bool(self.converged), "mean_confidence": float(self.mean_confidence),
            "initial_epsilon": float(self.initial_epsilon),
            "final_epsilon": float(self.final_epsilon), "outcome": self.outcome,
            "reason": self.reason, "rounds": int(self.rounds),
            "evaluations": int(self.evaluations), "max_drift": float(self.max_drift),
            "seconds": {k: float(v) for k, v in self.seconds.items()},
        }


@dataclass(frozen=True, eq=False)
class ChosenCorrespondence:
    """What the chosen attempt was built from, for figures (:mod:`graspcore.viz`).

    Everything is in the frames of the inputs: demo points on the demo mesh, new points on the
    new mesh *as given* (before any upright transform), like the result's grasp.

    Attributes
    ----------
    demo_vertices : (s,) int64
        Demo mesh vertex of each correspondence variable.
    new_vertices : (s,) int64
        The new-mesh vertex assigned to it (-1 where it is a vertex the pipeline added when it
        refined a coarse mesh; ``new_points`` still holds its position).
    demo_points, new_points : (s, 3) float64
        Their positions (row i matches row i).
    confidence : (s,) float64
        Max belief of each assignment.
    demo_label : str
        Label of the demo grasp the chosen grasp was adapted from.
    demo_positions, demo_normals : (c, 3) float64
        That demo grasp's contacts (outward normals), on the demo mesh; row i became contact i
        of the chosen grasp.
    """

    demo_vertices: np.ndarray
    new_vertices: np.ndarray
    demo_points: FloatArray
    new_points: FloatArray
    confidence: FloatArray
    demo_label: str
    demo_positions: FloatArray
    demo_normals: FloatArray

    def to_json(self) -> dict[str, Any]:
        return {
            "demo_vertices": [int(v) for v in self.demo_vertices],
            "new_vertices": [int(v) for v in self.new_vertices],
            "demo_points": np.asarray(self.demo_points, dtype=np.float64).tolist(),
            "new_points": np.asarray(self.new_points, dtype=np.float64).tolist(),
            "confidence": np.asarray(self.confidence, dtype=np.float64).tolist(),
            "demo_grasp": {  # the grasp JSON format
                "label": self.demo_label,
                "contacts": [{"position": [float(x) for x in q], "normal": [float(x) for x in n]}
                             for q, n in zip(self.demo_positions, self.demo_normals,
                                             strict=True)],
            },
        }


@dataclass(frozen=True)
class AdaptationResult:
    """Outcome of :func:`adapt`.

    Attributes
    ----------
    success : bool
    demo_id : int, str or None
        The chosen demo (the best attempt's when unsuccessful).
    grasp : AdaptedGrasp or None
        The chosen grasp (in the new mesh's original frame).
    grasps : tuple of AdaptedGrasp
        Every adapted grasp of the chosen demo: the chosen one first (the first success in
        preference order, else the best quality), then the others in preference order.
    attempts : tuple of Attempt
    seconds : dict
        Totals per stage (``upright``, ``new_features``, ``search_graph``, ``demo_features``,
        ``correspond``, ``adapt``, ``total``; ``gripper`` when a gripper was solved).
    upright_transform : (4, 4) float64
        The transform applied to the new mesh before adapting (identity for ``as_is``); with
        ``units`` it includes the conversion to metres (a uniform scale).
    units : UnitsResult or None
        How the new mesh's coordinates were read (None without ``units``).
    alignment : Alignment or None
        The ``upright="auto"`` alignment (rotation, confidence, symmetry); None otherwise.
    warnings : tuple of str
        What the caller should know about the result (a low-confidence alignment ...).
    correspondence : ChosenCorrespondence or None
        The chosen attempt's correspondence and demo grasp (None when nothing was adapted).
    refined_vertices : int
        Vertices the new mesh was refined to for the search (its own count when not refined).
    method : str
        The :attr:`AdaptParams.method` that ran.
    gripper : GripperGrasp or None
        The chosen grasp's gripper configuration (``AdaptParams.gripper``), in the *object
        frame*: the frame the pipeline adapted in, i.e. the upload after ``upright_transform``
        (:meth:`gripper_in_upload` maps it back to the upload's own frame). None without a
        gripper, or when the chosen grasp never reached the gripper step.
    """

    success: bool
    demo_id: int | str | None
    grasp: AdaptedGrasp | None
    grasps: tuple[AdaptedGrasp, ...]
    attempts: tuple[Attempt, ...]
    seconds: dict[str, float] = field(compare=False)
    upright_transform: FloatArray = field(default_factory=lambda: readonly(np.eye(4)))
    correspondence: ChosenCorrespondence | None = field(default=None, compare=False)
    refined_vertices: int = 0
    method: str = "default"
    alignment: Alignment | None = field(default=None, compare=False)
    warnings: tuple[str, ...] = ()
    units: UnitsResult | None = None
    observed: dict[str, Any] | None = None
    """Point-cloud input: observed_share, support, the chosen grasp's distance_to_observed
    and confidence."""
    gripper: GripperGrasp | None = field(default=None, compare=False)
    simulation_ranking: dict[str, Any] | None = field(default=None, compare=False)
    """``AdaptParams.simulate_rank``: ``trials``, ``threshold``, ``geometry``,
    ``sim_version``, ``reached_threshold``, ``grasps``: one row per simulated grasp in the
    order simulated (``demo_id``, ``label``, ``successes``, ``n_trials``, ``rate``,
    ``interval``, ``failures``), ``chosen``: the index of the reported grasp's row and
    ``chosen_grasp``: that row (None when no grasp was accepted). None without the option."""

    def gripper_in_upload(self) -> GripperGrasp | None:
        """:attr:`gripper` in the uploaded mesh's own frame (``inv(upright_transform)``)."""
        if self.gripper is None:
            return None
        return self.gripper.transformed(np.linalg.inv(self.upright_transform))

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types: what the service stores and returns (``alignment`` is None
        unless ``upright="auto"``; ``warnings`` a list, usually empty; ``gripper`` is
        :func:`gripper_json`, null without ``AdaptParams.gripper``; ``simulation_ranking``
        absent without ``AdaptParams.simulate_rank``)."""
        out = self._base_json()
        out["alignment"] = None if self.alignment is None else self.alignment.to_json()
        out["warnings"] = list(self.warnings)
        out["units"] = None if self.units is None else self.units.to_json()
        if self.observed is not None:
            out["observed"] = self.observed
        out["gripper"] = (None if self.gripper is None
                          else gripper_json(self.gripper, self.upright_transform))
        if self.simulation_ranking is not None:  # absent without simulate_rank
            out["simulation_ranking"] = self.simulation_ranking
        return out

    def _base_json(self) -> dict[str, Any]:
        return {
            "success": bool(self.success),
            "demo_id": self.demo_id,
            "epsilon_l1": None if self.grasp is None else float(self.grasp.final_epsilon),
            "grasp": None if self.grasp is None else self.grasp.to_json(),
            "grasps": [g.to_json() for g in self.grasps],
            "attempts": [a.to_json() for a in self.attempts],
            "seconds": {k: float(v) for k, v in self.seconds.items()},
            "upright_transform": np.asarray(self.upright_transform).tolist(),
            "correspondence": (None if self.correspondence is None
                               else self.correspondence.to_json()),
            "refined_vertices": int(self.refined_vertices),
            "method": self.method,
        }


def gripper_json(gripper: GripperGrasp, upright_transform: np.ndarray) -> dict[str, Any]:
    """A gripper configuration as the service stores it: both frames.

    The top-level members are :meth:`GripperGrasp.to_json` in the object frame (``frame:
    "object"``, the upload after ``upright_transform``); ``upload`` repeats ``pose``,
    ``pre_grasp``, ``approach``, ``contacts`` and ``normals`` in the uploaded mesh's own frame
    (the inverse of ``upright_transform`` applied). Poses map grasp-frame coordinates (x closing,
    z approach, y = z x x, origin midway between the pads or at the palm centre; metres) to the
    named frame.
    """
    back = gripper.transformed(np.linalg.inv(np.asarray(upright_transform, dtype=np.float64)))
    b = back.to_json()
    return {**gripper.to_json(), "frame": "object",
            "upload": {key: b[key] for key in ("pose", "pre_grasp", "approach", "contacts",
                                                "normals")}}


# -- prepare the target --------------------------------------------------------------------------
def refined_faces_bound(mesh: Mesh, max_edge: float) -> int:
    """Upper-bound estimate of the faces :func:`refine_mesh` adds for ``max_edge`` (m).

    A face whose longest edge is ``L`` is bisected ``k = ceil(log2(L / max_edge))`` times and
    becomes at most about ``4^k`` faces; the estimate is the sum of ``4^k - 1`` (on the
    project's meshes it is 1 to 3 times the faces actually added).
    """
    tri = mesh.vertices[mesh.faces]
    longest = np.sqrt(np.max([np.einsum("ij,ij->i", tri[:, a] - tri[:, b], tri[:, a] - tri[:, b])
                              for a, b in ((0, 1), (1, 2), (2, 0))], axis=0))
    k = np.ceil(np.log2(np.maximum(longest / max_edge, 1.0)))
    return int(min(float(np.sum(4.0 ** np.minimum(k, 40) - 1.0)), 2.0**62))


def refine_mesh(mesh: Mesh, max_edge: float, *,
                max_added_faces: int = WORK.refine_added_faces) -> Mesh:
    """``mesh`` with faces split until no edge is longer than ``max_edge`` (m).

    The surface is unchanged (new vertices lie on the old faces) and the original vertices keep
    their indices: vertex ``i < mesh.n_vertices`` of the result is vertex ``i`` of ``mesh``.
    When that would add more than ``max_added_faces`` faces (by :func:`refined_faces_bound`;
    a surface of very many long triangles, e.g. thousands sharing one edge), ``max_edge`` is
    doubled until it fits, so the work is bounded by the mesh's size, not its geometry.
    """
    import trimesh

    from graspcore.mesh_io import mesh_from_arrays

    if not (np.isfinite(max_edge) and max_edge > 0):
        raise invalid_parameter("max_edge", "a number > 0", max_edge)
    while refined_faces_bound(mesh, max_edge) > max_added_faces:
        max_edge *= 2.0
    try:
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge,
                                                max_iter=12)
    except ValueError as exc:  # "max_iter exceeded!"
        raise MeshError(f"cannot refine the mesh to {max_edge:.3g} m edges: {exc}",
                        reason="too_complex") from None
    out = mesh_from_arrays(v, f, max_faces=mesh.n_faces + 2 * max_added_faces,
                           max_vertices=mesh.n_vertices + 2 * max_added_faces)
    n = mesh.n_vertices
    if out.n_vertices < n or not np.array_equal(out.vertices[:n], mesh.vertices):
        raise GraspError("refining the mesh reordered its vertices", reason="refine_failed")
    return out


@dataclass(frozen=True, eq=False)
class _Target:
    """The new mesh as the search sees it, and the way back to the caller's frame.

    ``mesh`` is upright and, for a coarse mesh, refined; its first ``given_vertices`` vertices
    are the caller's (in the upright frame); ``transform`` took the caller's mesh upright.
    """

    mesh: Mesh
    given_vertices: int
    transform: FloatArray
    features: MeshFeatures
    graph: SearchGraph
    alignment: Alignment | None = None
    warnings: tuple[str, ...] = ()
    units: UnitsResult | None = None
    unobserved: BoolArray | None = None
    """Per vertex of ``mesh`` (refined ones included): unobserved surface (point clouds)."""

    @property
    def moved(self) -> bool:
        return not np.allclose(self.transform, np.eye(4))

    def caller_vertices(self, vertices: np.ndarray) -> np.ndarray:
        """Vertex indices of the caller's mesh (-1 for a vertex the refinement added)."""
        return np.where(vertices < self.given_vertices, vertices, -1)

    def to_caller(self, g: AdaptedGrasp) -> AdaptedGrasp:
        """``g`` (found on the searched mesh) in the caller's mesh and frame."""
        if self.mesh.n_vertices > self.given_vertices:  # added vertices are not the caller's
            g = replace(g, vertices=readonly(self.caller_vertices(g.vertices)),
                        initial_vertices=readonly(self.caller_vertices(g.initial_vertices)))
        if self.moved:
            back = np.linalg.inv(self.transform)
            rot, t = back[:3, :3], back[:3, 3]
            normals = g.normals @ rot.T  # rot = (s R)^-1 with units: renormalise
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            g = replace(g, positions=readonly(g.positions @ rot.T + t),
                        normals=readonly(normals))
        return g


def _check_inputs(new_mesh: Mesh, candidates: Sequence[Candidate]) -> None:
    if not isinstance(new_mesh, Mesh):
        raise wrong_type("new_mesh", "a graspcore Mesh", new_mesh)
    if len(candidates) == 0:
        raise GraspError("no candidates to adapt from", reason="no_candidates")
    for cand in candidates:
        if len(cand.grasps) == 0:
            raise GraspSpecError(f"candidate {cand.demo_id!r} has no grasps")


def prepare_target(
    new_mesh: Mesh,
    params: AdaptParams,
    new_features: MeshFeatures | None,
    seconds: dict[str, float],
    report: Callable[[str, float], None],
    *,
    reference: Mesh | None = None,
    observed: Observed | None = None,
    references: Sequence[Mesh] = (),
) -> _Target:
    """Stand the new mesh up, refine it when coarse, compute its features and search graph.

    Adds the ``upright`` (with the refinement), ``new_features`` and ``search_graph`` times to
    ``seconds``. ``new_features`` is used only when the mesh was neither moved nor refined.
    ``reference`` is the upright mesh ``upright="auto"`` aligns to (the best candidate's);
    ``references`` the next candidates' meshes it consults when that alignment is ambiguous;
    ``observed`` restricts the search to observed surface (:func:`restrict_to_observed`).
    """
    t = time.perf_counter()
    alignment, warnings, units = None, [], None
    scale = np.eye(4)
    if params.units is not None:
        new_mesh, units = apply_units(new_mesh, params.units)
        scale = np.diag([units.factor] * 3 + [1.0])
        if units.warning:
            warnings.append(units.warning)
    if params.upright == "auto":
        if reference is None:
            raise invalid_parameter("reference", "an upright Mesh for upright='auto'", None)
        mesh, transform, alignment = consensus_upright(
            new_mesh, [reference, *references],
            params.alignment or AlignParams(seed=params.seed),
            consult_below=params.align_consult)
        if alignment.reference:
            warnings.append(
                f"upright=auto: the alignment to the first candidate was ambiguous; the up "
                f"axis is the one {alignment.consulted} candidates agreed on (candidate "
                f"{alignment.reference + 1}'s alignment)")
        doubt = alignment_warning(alignment)
        if doubt is not None:
            warnings.append(doubt)
    else:
        mesh, transform = stand_upright(new_mesh, params.upright)
    if units is not None and units.scaled:
        transform = readonly(np.asarray(transform) @ scale)  # file units -> metres -> upright
    if not np.allclose(transform, np.eye(4)):
        new_features = None
    n_given = mesh.n_vertices
    max_edge = 4 * params.spacing * mesh.rho
    if params.refine_coarse and float(mesh.edge_lengths.max()) > max_edge:
        mesh = refine_mesh(mesh, max_edge)
        new_features = None
    seconds["upright"] = time.perf_counter() - t
    report("features", 0.0)
    t = time.perf_counter()
    if new_features is None:
        new_features = compute_features(mesh, min(params.new_samples, mesh.n_vertices),
                                        seed=params.seed)
    seconds["new_features"] = time.perf_counter() - t
    t = time.perf_counter()
    graph = vertex_graph(mesh) if params.method == "thesis" else search_graph(mesh, params.spacing)
    unobserved = None
    if observed is not None:
        graph, unobserved = restrict_to_observed(graph, mesh, n_given, observed,
                                                 transform=transform)
    seconds["search_graph"] = time.perf_counter() - t
    return _Target(mesh=mesh, given_vertices=n_given, transform=transform,
                   features=new_features, graph=graph, alignment=alignment,
                   warnings=tuple(warnings), units=units, unobserved=unobserved)


def restrict_to_observed(graph: SearchGraph, mesh: Mesh, given_vertices: int,
                         observed: Observed, *, transform: np.ndarray | None = None
                         ) -> tuple[SearchGraph, BoolArray]:
    """The search graph without moves onto unobserved surface, and the unobserved mask.

    ``mesh`` is the searched mesh, whose first ``given_vertices`` vertices are the caller's
    (``observed.vertex_unobserved`` describes those); a vertex a refinement added is unobserved
    when it lies farther than ``observed.support`` from every observed point (``transform``:
    the caller's frame to the searched mesh's, so the points can be compared). Edges into a
    node on unobserved surface are dropped, so the hill climbing never moves a contact there;
    :func:`try_candidate` also places the initial contacts on observed vertices, and
    :func:`judge` fails a grasp that still touches unobserved surface.
    """
    mask = np.asarray(observed.vertex_unobserved, dtype=bool)
    if len(mask) != given_vertices:
        raise invalid_parameter("observed.vertex_unobserved",
                                f"one flag per vertex of the new mesh ({given_vertices})",
                                f"{len(mask)} flags")
    if mesh.n_vertices > given_vertices:  # refined-in vertices: measured, not inherited
        back = np.linalg.inv(np.eye(4) if transform is None else np.asarray(transform))
        added = mesh.vertices[given_vertices:] @ back[:3, :3].T + back[:3, 3]
        mask = np.concatenate([mask, observed.support_distance(added) > observed.support])
    ok_node = ~mask[graph.nodes]
    keep = ok_node[graph.indices]
    rows = np.repeat(np.arange(graph.n_nodes), np.diff(graph.indptr))
    counts = np.bincount(rows[keep], minlength=graph.n_nodes)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    restricted = replace(graph, indptr=readonly(indptr),
                         indices=readonly(np.asarray(graph.indices)[keep].astype(np.int64)))
    return restricted, readonly(mask)


def _observed_correspondence(corr: Correspondence, target: _Target) -> Correspondence:
    """``corr`` with each new-mesh vertex on unobserved surface moved to the nearest observed
    vertex (initial contacts are then placed on observed surface)."""
    if target.unobserved is None or not target.unobserved.any():
        return corr
    nv = np.asarray(corr.new_vertices, dtype=np.int64)
    bad = target.unobserved[nv]
    seen = np.flatnonzero(~target.unobserved)
    if not bad.any() or len(seen) == 0:
        return corr
    from scipy.spatial import cKDTree

    nearest = seen[cKDTree(target.mesh.vertices[seen]).query(target.mesh.vertices[nv[bad]])[1]]
    out = nv.copy()
    out[bad] = nearest
    return replace(corr, new_vertices=readonly(out))


# -- try a candidate -----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _Tried:
    """One candidate's correspondence, its attempts, and each adapted grasp with its verdict.

    ``adapted`` rows: (grasp in the caller's frame, accepted, the demo grasp with normals).
    ``firm``: per row, accepted and, with a gripper, its configuration robust enough
    (:func:`firm_gripper`); empty means every accepted row is firm.
    """

    candidate: Candidate
    correspondence: Correspondence
    attempts: tuple[Attempt, ...]
    adapted: tuple[tuple[AdaptedGrasp, bool, Grasp], ...]
    firm: tuple[bool, ...] = ()

    @property
    def succeeded(self) -> bool:
        return any(ok for _, ok, _ in self.adapted)

    def is_firm(self, i: int) -> bool:
        return self.adapted[i][1] and (not self.firm or self.firm[i])

    @property
    def firmly_succeeded(self) -> bool:
        return any(self.is_firm(i) for i in range(len(self.adapted)))

    @property
    def best_epsilon(self) -> float:
        return max(g.final_epsilon for g, _, _ in self.adapted)


def _demo_features(cand: Candidate, params: AdaptParams) -> MeshFeatures:
    """The candidate's cached features, or computed with its contact vertices among the samples."""
    if cand.features is not None:
        return cand.features
    contacts = np.concatenate([np.asarray(g.positions) for g in cand.grasps])
    include = np.unique(cand.mesh.nearest_vertices(contacts))
    return compute_features(
        cand.mesh, min(max(params.demo_samples, len(include)), cand.mesh.n_vertices),
        include_vertices=include, seed=params.seed)


def _adapt_one(cand: Candidate, demo_grasp: Grasp, corr: Correspondence, target: _Target,
               params: AdaptParams, demo_features: MeshFeatures,
               core_fraction: float | None = None
               ) -> tuple[AdaptedGrasp, Grasp, BoolArray | None]:
    """Transfer and hill-climb one demo grasp (:func:`graspcore.adaptation.adapt_grasp`),
    inside the images of its contacts' demonstrated regions (with ``params.regions``;
    ``core_fraction``: their erosion's cap, :func:`erode_regions`'s ``max_fraction``); also
    returns those regions, ``(contacts, vertices)`` of the searched mesh (None without
    ``regions``)."""
    full = demo_grasp.with_mesh_normals(cand.mesh)
    image = regions = None
    if params.regions:
        regions = demo_regions(demo_features, cand.mesh, full.positions,
                               radius=params.region_radius, vertex_parts=cand.vertex_parts,
                               part_names=cand.part_names)
        image = region_image(regions, corr.new_vertices, target.mesh)
    allowed = None if image is None else image.allowed
    if allowed is not None and params.region_margin > 0:
        spacing = np.sqrt(target.mesh.area / max(len(corr.demo_vertices), 1))
        allowed = erode_regions(allowed, target.mesh, params.region_margin * spacing,
                                max_fraction=core_fraction)
    if allowed is not None and params.part_check:
        demo_desc = profile_of(cand.mesh).descriptor(full.positions)
        match = part_mask(profile_of(target.mesh), target.mesh.vertices, demo_desc)
        both = allowed & match
        allowed = np.where(both.any(axis=1, keepdims=True), both, match)
    if target.unobserved is not None and target.unobserved.any():
        # point-cloud input: the snapping, like the climb (whose graph has no edge onto
        # unobserved surface), may not put a contact where no point was seen; without this a
        # contact placed on an observed vertex could snap onto the reconstruction's invented
        # surface within the snap radius and the grasp was then refused (unobserved_contact)
        seen = ~np.asarray(target.unobserved, dtype=bool)
        allowed = (np.broadcast_to(seen, (len(demo_grasp.positions), len(seen))).copy()
                   if allowed is None else allowed & seen[None, :])
    thesis = params.method == "thesis"
    adapted = adapt_grasp(
        cand.mesh, demo_grasp.positions, target.mesh, corr.demo_vertices, corr.new_vertices,
        demo_normals=full.normals, snap_radius=params.snap_radius,
        keep_shape=params.keep_shape, shape_weight=params.shape_weight,
        max_drift=params.drift_limit if params.keep_shape else None,
        epsilon=params.epsilon, friction=params.friction, cone_edges=params.cone_edges,
        graph=target.graph, max_rounds=params.max_rounds, moves=params.moves,
        label=demo_grasp.label, allowed=allowed,
        plain_quality=thesis, shape_tie_break=params.shape_tie_break,
        search=params.search, expansions=params.expansions,
        max_neighbours=THESIS_MAX_NEIGHBOURS if thesis else 4096,
    )
    if image is not None and regions is not None:
        owner = image.owner[adapted.vertices]
        assert allowed is not None
        adapted = replace(adapted, regions=regions.names,
                          in_region=tuple(bool(allowed[i, u])
                                          for i, u in enumerate(adapted.vertices)),
                          found_in=tuple(regions.sample_names[int(k)] for k in owner))
    return adapted, full, allowed


def erode_regions(allowed: np.ndarray, mesh: Mesh, margin: float, *,
                  max_fraction: float | None = None) -> np.ndarray:
    """(c, n) ``allowed`` without the vertices within ``margin`` (m, along the surface) of a
    vertex outside each row; a row the erosion would empty is kept whole.

    A region image is the union of the Voronoi cells of its samples' images, so its border is
    known only to within the samples' spacing; the eroded image keeps the vertices that are in
    the region whichever way the border falls (``AdaptParams.region_margin``).
    ``max_fraction``: erode each row by at most this fraction of its depth (the largest
    distance of one of its vertices from the outside), so a narrow region (a cup's lip, a
    goblet's foot) keeps its middle (``AdaptParams.core_margin``).
    """
    from scipy.sparse.csgraph import dijkstra

    out = np.array(allowed, dtype=bool, copy=True)
    graph = connected_graph(mesh)
    for i in range(len(out)):
        inside = out[i]
        if inside.all() or not inside.any():
            continue
        d = dijkstra(graph, directed=False, indices=np.flatnonzero(~inside), min_only=True,
                     limit=np.inf if max_fraction is not None else margin)
        m = margin
        if max_fraction is not None:
            depth = d[inside & np.isfinite(d)]
            if depth.size:
                m = min(margin, max_fraction * float(depth.max()))
        core = inside & ~(d <= m)
        if core.any():
            out[i] = core
    return out


def try_candidate(
    ci: int,
    cand: Candidate,
    n_tried: int,
    target: _Target,
    params: AdaptParams,
    corr_params: CorrespondenceParams,
    seconds: dict[str, float],
    report: Callable[[str, float], None],
    observed: Observed | None = None,
    correspondence: Correspondence | None = None,
) -> _Tried:
    """Correspond candidate ``ci`` to the target, then adapt and judge each of its demo grasps
    (``correspondence``: one already computed for this candidate and target, reused)."""
    report("correspond", ci / n_tried)
    t = time.perf_counter()
    demo_features = _demo_features(cand, params)
    t_feat = time.perf_counter() - t
    t = time.perf_counter()
    if correspondence is None:
        if corr_params.spectral and target.unobserved is not None:
            # functional maps assume two complete surfaces; a partial view's reconstruction is not
            corr_params = replace(corr_params, spectral=False)
        corr = correspond(demo_features, target.features, params=corr_params,
                          new_mesh=target.mesh, demo_mesh=cand.mesh)
        corr = _observed_correspondence(corr, target)
    else:
        corr = correspondence
    t_corr = time.perf_counter() - t
    seconds["demo_features"] += t_feat
    seconds["correspond"] += t_corr
    mean_conf = float(np.mean(corr.confidence))
    common: dict[str, Any] = dict(demo_id=cand.demo_id, distance=float(cand.distance),
                                  bp_iterations=int(corr.iterations),
                                  converged=bool(corr.converged), mean_confidence=mean_conf)
    first_seconds = {"demo_features": t_feat, "correspond": t_corr}
    pref = params.preference
    grasps = (list(cand.grasps) if pref is None else
              [g for lab in pref for g in cand.grasps if g.label == lab])
    if not grasps:
        none = Attempt(grasp_label=",".join(pref or ()), initial_epsilon=0.0, final_epsilon=0.0,
                       outcome="failed", reason="no_matching_grasp",
                       seconds={**first_seconds, "adapt": 0.0}, **common)
        return _Tried(cand, corr, (none,), ())
    attempts: list[Attempt] = []
    adapted_rows: list[tuple[AdaptedGrasp, bool, Grasp]] = []
    firm: list[bool] = []
    for gi, demo_grasp in enumerate(grasps):
        report("adapt", (ci + gi / len(grasps)) / n_tried)
        t = time.perf_counter()
        staged = params.regions and params.core_margin > params.region_margin
        first = replace(params, region_margin=params.core_margin) if staged else params
        adapted, full, allowed = _adapt_one(
            cand, demo_grasp, corr, target, first, demo_features,
            **({"core_fraction": CORE_FRACTION} if staged else {}))
        reason = judge(cand.mesh, full, target.mesh, adapted, mean_conf, params,
                       unobserved=target.unobserved)
        if staged and reason != "ok":
            # the regions' cores gave no accepted grasp: the whole regions (the work of both
            # passes is reported)
            core = adapted
            adapted, full, allowed = _adapt_one(cand, demo_grasp, corr, target, params,
                                                demo_features)
            adapted = replace(adapted, rounds=core.rounds + adapted.rounds,
                              evaluations=core.evaluations + adapted.evaluations)
            reason = judge(cand.mesh, full, target.mesh, adapted, mean_conf, params,
                           unobserved=target.unobserved)
        t_adapt = time.perf_counter() - t
        seconds["adapt"] += t_adapt
        gripper: GripperGrasp | None = None
        extra_seconds: dict[str, float] = {}
        if reason == "ok" and params.gripper is not None:
            t = time.perf_counter()
            gripper = judge_gripper(target.mesh, adapted, full.approach, params,
                                    demo=(cand.mesh, full) if params.gripper_demo_hint else None,
                                    allowed=allowed)
            t_gripper = time.perf_counter() - t
            seconds["gripper"] = seconds.get("gripper", 0.0) + t_gripper
            extra_seconds = {"gripper": t_gripper}
            if not gripper.valid:
                reason = str(gripper.failure)
        adapted = target.to_caller(adapted)
        observed_fields: dict[str, Any] = {}
        if observed is not None:
            d = observed.distance(adapted.positions)
            observed_fields = {"distance_to_observed": tuple(float(x) for x in d),
                               "confidence": observed.confidence(d)}
        ok = reason == "ok"
        adapted_rows.append((adapted, ok, full))
        firm.append(ok and (gripper is None or firm_gripper(gripper, params)))
        attempts.append(Attempt(
            grasp_label=demo_grasp.label, initial_epsilon=adapted.initial_epsilon,
            final_epsilon=adapted.final_epsilon, outcome="success" if ok else "failed",
            reason=reason,
            seconds={**(first_seconds if gi == 0 else
                        {"demo_features": 0.0, "correspond": 0.0}), "adapt": t_adapt,
                     **extra_seconds},
            rounds=adapted.rounds, evaluations=adapted.evaluations,
            max_drift=adapted.max_drift, grasp=adapted, gripper=gripper, **observed_fields,
            **common))
    return _Tried(cand, corr, tuple(attempts), tuple(adapted_rows), tuple(firm))


# -- judge ---------------------------------------------------------------------------------------
def _off_region(demo_sig: np.ndarray, new_sig: np.ndarray, height_limit: float) -> bool:
    """True when a contact moved too far in height or crossed to the other side of a wall."""
    if (np.abs(new_sig[:, 0] - demo_sig[:, 0]) > height_limit).any():
        return True
    return bool((demo_sig[:, 2] * new_sig[:, 2] < 0)[
        (np.abs(demo_sig[:, 2]) > 0.3) & (np.abs(new_sig[:, 2]) > 0.3)].any())


def judge(demo_mesh: Mesh, demo_grasp: Grasp, mesh: Mesh, adapted: AdaptedGrasp,
          mean_confidence: float, params: AdaptParams, *,
          unobserved: BoolArray | None = None) -> str:
    """Why an adapted grasp fails, or ``"ok"`` (the acceptance rule of the module docstring).

    Parameters
    ----------
    demo_mesh, demo_grasp : Mesh, Grasp
        The demo and its grasp, with normals.
    mesh, adapted : Mesh, AdaptedGrasp
        The searched mesh and the grasp found on it (in its frame).
    mean_confidence : float
        Of the correspondence.
    unobserved : (n,) bool, optional
        Per vertex of ``mesh``: surface no observed point supports (point-cloud input).

    Returns
    -------
    reason : str
        ``ok``, ``unobserved_contact``, ``epsilon_not_reached (<stop reason>)``,
        ``low_confidence``, ``drifted`` or ``off_region``, the first that applies in that order.
        ``method="thesis"`` checks epsilon alone (thesis 7.1), after the observation check of
        point-cloud input.
    """
    if unobserved is not None and bool(unobserved[np.asarray(adapted.vertices)].any()):
        return "unobserved_contact"
    if adapted.final_epsilon <= params.epsilon:
        return f"epsilon_not_reached ({adapted.stop_reason})"
    if params.method == "thesis":
        return "ok"
    if mean_confidence < params.min_confidence:
        return "low_confidence"
    if adapted.max_drift > params.drift_limit:
        return "drifted"
    if params.regions:
        if not all(adapted.in_region):
            return "off_region"
    elif params.height_limit is not None:
        demo_sig = contact_signature(demo_mesh, demo_grasp.positions, demo_grasp.normals)
        new_sig = contact_signature(mesh, adapted.positions, adapted.normals)
        if _off_region(demo_sig, new_sig, params.height_limit):
            return "off_region"
    return "ok"


GRIPPER_SOLVE = SolveParams(select="robust")
"""The gripper solver's parameters when ``AdaptParams.gripper_solve`` is None."""


def judge_gripper(mesh: Mesh, adapted: AdaptedGrasp, approach_hint: np.ndarray | None,
                  params: AdaptParams, *, demo: tuple[Mesh, Grasp] | None = None,
                  allowed: BoolArray | None = None) -> GripperGrasp:
    """The gripper configuration of ``params.gripper`` for an adapted grasp (never raises).

    With the solver's ``select="robust"`` (the default, :data:`GRIPPER_SOLVE`), when the
    climbed contacts get no firm configuration (selection score, the robustness discounted
    for a pre-grasp margin below twice the pose error, under ``robust_enough``), the climb's
    start (the transferred contacts, ``adapted.initial_vertices``) is solved too and its
    configuration taken when it is firm and the climbed one is not, or both are alike and it
    is more robust (``diagnostics["contacts_from"] = "transferred"``): hill climbing
    maximises the point contacts' epsilon, which can move a contact where no jaw fits.
    When neither is firm and a parallel jaw is asked for, the jaw is also tried on antipodal
    pairs inside the contacts' demonstrated regions (``allowed``, :func:`region_pairs`: at
    most :data:`REGION_PAIRS` of them, nearest the contacts first) and the first firm
    configuration is taken (``diagnostics["contacts_from"] = "region_pair"``): the climb
    maximises the point contacts' epsilon, not the jaw's margin, and a tumbler near the stroke
    limit is narrower higher up the same band.

    Parameters
    ----------
    mesh, adapted : Mesh, AdaptedGrasp
        The searched mesh and the grasp found on it (its frame: the result's object frame).
    approach_hint : (3,) float or None
        The demo grasp's approach (:attr:`graspcore.grasp.Grasp.approach`); the demo and the
        new mesh are both upright, so it is used as is.
    demo : (Mesh, Grasp), optional
        The demo mesh and grasp: without a stored approach, the approach of the demo grasp's
        own configuration on its demo (``select="first"``) is the hint, the demonstrated
        approach a gripper would take there (:func:`demo_configuration`, cached per process).
    allowed : (c, n) bool, optional
        Per contact, the vertices of ``mesh`` inside its demonstrated region (the climb's
        constraint); None: no region-pair search.

    Returns
    -------
    GripperGrasp
        ``valid``, or with ``failure`` the reason the grasp fails.
    """
    assert params.gripper is not None
    solve_params = replace(params.gripper_solve or GRIPPER_SOLVE, seed=params.seed)
    gripper = get_gripper(params.gripper)
    if approach_hint is None and demo is not None:
        on_demo = demo_configuration(gripper, demo[0], demo[1],
                                     replace(solve_params, select="first"))
        approach_hint = on_demo.approach.copy() if on_demo.valid else None
    found = solve_gripper(gripper, mesh, Grasp(adapted.positions, adapted.normals, adapted.label),
                          approach_hint, solve_params)
    if solve_params.select != "robust" or _robust_enough(found, solve_params):
        return found
    start = np.asarray(adapted.initial_vertices, dtype=np.int64)
    if len(start) and not (start < 0).any() and not np.array_equal(start, adapted.vertices):
        # the climb's start, the transferred contacts: taken when it is more robust (or the
        # climbed contacts have no configuration at all)
        alt = solve_gripper(gripper, mesh, Grasp(mesh.vertices[start],
                                                 contact_normals(mesh)[start], adapted.label),
                            approach_hint, solve_params)
        if alt.valid and (not found.valid or _preferred(alt, solve_params)
                          > _preferred(found, solve_params)):
            alt.diagnostics["contacts_from"] = "transferred"
            found = alt
    if _robust_enough(found, solve_params) or allowed is None \
            or not isinstance(gripper, ParallelJawGripper):
        return found
    tried = 0
    for pq, nn in region_pairs(mesh, allowed, adapted.positions, gripper, params.friction,
                               solve_params):
        tried += 1
        pair = solve_gripper(gripper, mesh, Grasp(pq, nn, adapted.label), approach_hint,
                             solve_params)
        if _robust_enough(pair, solve_params):
            pair.diagnostics.update(contacts_from="region_pair", region_pairs_tried=tried)
            return pair
    found.diagnostics["region_pairs_tried"] = tried
    return found


REGION_PAIRS = 6
"""Most antipodal pairs of the demonstrated regions :func:`judge_gripper` solves the jaw for."""

REGION_PAIR_VERTICES = 400
"""Region vertices, nearest the adapted contacts, from which :func:`region_pairs` casts."""


def region_pairs(mesh: Mesh, allowed: BoolArray, anchor: np.ndarray,
                 gripper: ParallelJawGripper, friction: float, params: SolveParams,
                 limit: int = REGION_PAIRS) -> list[tuple[FloatArray, FloatArray]]:
    """Antipodal contact pairs with a contact in the demonstrated regions, for the jaw.

    Dex-Net 1.0's sampling restricted to the regions: from each region vertex (the union of
    ``allowed``'s rows; the :data:`REGION_PAIR_VERTICES` nearest the adapted contacts
    ``anchor``) a ray along the inward normal finds the opposite surface; a pair is kept when
    both normals lie inside the friction cone (``friction``) of the line between them and its
    width leaves the pre-grasp margin a firm configuration needs
    (:func:`graspcore.grippers.solve.robust_score`: ``stroke_max - 2 * robust_translation``;
    at least ``stroke_min``). Ordered by the distance of the pair's midpoint to the anchor's
    centroid (then vertex index), pairs whose midpoints lie within ``robust_translation`` of
    an earlier one skipped, at most ``limit``. Deterministic; ``(positions (2, 3), outward
    normals (2, 3))`` each.
    """
    verts = np.flatnonzero(np.asarray(allowed, dtype=bool).any(axis=0))
    if len(verts) == 0 or limit <= 0:
        return []
    anchor = np.asarray(anchor, dtype=np.float64).reshape(-1, 3)
    centre = anchor.mean(axis=0)
    d_anchor = np.linalg.norm(mesh.vertices[verts][:, None, :] - anchor[None], axis=2).min(1)
    verts = verts[np.lexsort((verts, d_anchor))][:REGION_PAIR_VERTICES]
    normals = contact_normals(mesh)
    p, n = mesh.vertices[verts], normals[verts]
    cos_cone = float(np.cos(np.arctan(friction)))
    widest = gripper.stroke_max - 2.0 * params.robust_translation
    found: list[tuple[float, int, FloatArray, FloatArray]] = []
    for i, q, nq in zip(*mesh.opposite_points(p, n), strict=True):
        w = float(np.linalg.norm(q - p[i]))
        if not gripper.stroke_min <= w <= widest:
            continue
        u = (q - p[i]) / w
        if -n[i] @ u < cos_cone or nq @ u < cos_cone:
            continue
        mid = (p[i] + q) / 2.0
        found.append((float(np.linalg.norm(mid - centre)), int(verts[i]),
                      np.array([p[i], q]), np.array([n[i], nq])))
    found.sort(key=lambda t: (t[0], t[1]))
    out: list[tuple[FloatArray, FloatArray]] = []
    mids: list[FloatArray] = []
    for _, _, pq, nn in found:
        mid = pq.mean(axis=0)
        if any(np.linalg.norm(mid - m) < params.robust_translation for m in mids):
            continue
        mids.append(mid)
        out.append((pq, nn))
        if len(out) >= limit:
            break
    return out


def _preferred(g: GripperGrasp, p: SolveParams) -> tuple[bool, float]:
    """How :func:`judge_gripper` compares two valid configurations: a firm one (selection score
    robust enough) first, then the higher robustness score."""
    return _robust_enough(g, p), float(g.diagnostics.get("robustness", 1.0))


DEMO_SOLVE_CACHE = 512
"""Demo-side configurations :func:`demo_configuration` keeps per process (least recently used
dropped first)."""

_demo_solves: OrderedDict[tuple[str, str, str, str], GripperGrasp] = OrderedDict()
_demo_solves_lock = threading.Lock()
_mesh_digests: weakref.WeakKeyDictionary[Mesh, str] = weakref.WeakKeyDictionary()


def _digest(*arrays: np.ndarray | None) -> str:
    """sha256 of the arrays' exact float64 / int64 bytes and shapes (None hashes as absent)."""
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"none;")
            continue
        x = np.asarray(a)
        x = np.ascontiguousarray(x, dtype="<i8" if x.dtype.kind in "iu" else "<f8")
        h.update(repr(x.shape).encode() + x.dtype.str.encode() + b";")
        h.update(x.tobytes())
    return h.hexdigest()


def _mesh_digest(mesh: Mesh) -> str:
    found = _mesh_digests.get(mesh)
    if found is None:
        found = _digest(mesh.vertices, mesh.faces)
        _mesh_digests[mesh] = found
    return found


def demo_configuration(gripper: Any, mesh: Mesh, grasp: Grasp, params: SolveParams
                       ) -> GripperGrasp:
    """The configuration of a demo grasp on its own demo mesh (no hint), cached in process.

    The judge step solves it for every adapted grasp of a demo without a stored approach (its
    approach is the hint on the new object), and a stored demo serves many queries, so the
    solve is kept, keyed by content: the gripper's and the solver's parameters (their reprs,
    frozen dataclasses), the mesh's exact vertices and faces and the grasp's exact positions
    and normals. Up to :data:`DEMO_SOLVE_CACHE` entries; the returned object is shared (do
    not modify it).
    """
    key = (repr(gripper), repr(params), _mesh_digest(mesh),
           _digest(grasp.positions, grasp.normals))
    with _demo_solves_lock:
        found = _demo_solves.get(key)
        if found is not None:
            _demo_solves.move_to_end(key)
            return found
    found = solve_gripper(gripper, mesh, grasp, None, params)
    with _demo_solves_lock:
        _demo_solves[key] = found
        while len(_demo_solves) > DEMO_SOLVE_CACHE:
            _demo_solves.popitem(last=False)
    return found


def clear_demo_configurations() -> None:
    """Empty :func:`demo_configuration`'s cache (tests, benchmarks timing the cold path)."""
    with _demo_solves_lock:
        _demo_solves.clear()


def _robustness(g: GripperGrasp) -> float:
    """The solver's selection score of a valid configuration: its robustness discounted for a
    pre-grasp margin below twice the pose error (:func:`graspcore.grippers.solve.robust_score`;
    1 where it scores none: a hand), -1 for an invalid one. ``robust_enough`` compares to it."""
    if not g.valid:
        return -1.0
    d = g.diagnostics
    return float(d.get("score", d.get("robustness", 1.0)))


def _robust_enough(g: GripperGrasp, p: SolveParams) -> bool:
    return g.valid and _robustness(g) >= p.robust_enough


def firm_gripper(g: GripperGrasp, params: AdaptParams) -> bool:
    """A valid configuration the pipeline takes without looking further: with the solver's
    ``select="robust"``, its selection score (robustness discounted for a pre-grasp margin
    below twice the pose error) reaches ``robust_enough``; with ``select="first"`` any valid
    one. A valid configuration that is not firm still passes (the grasp is accepted), but the
    pipeline goes on down the candidates for a firm one and reports the first accepted grasp
    only when none is (:func:`choose`)."""
    sp = params.gripper_solve or GRIPPER_SOLVE
    if not g.valid:
        return False
    return sp.select != "robust" or _robust_enough(g, sp)


# -- choose --------------------------------------------------------------------------------------
def choose(tried: Sequence[_Tried]) -> tuple[_Tried | None, bool]:
    """The candidate whose grasps the result reports, and whether it succeeded.

    The first candidate with a firmly accepted grasp (:func:`firm_gripper`: with a gripper,
    its configuration robust enough), else the first with an accepted grasp; else the one whose
    best grasp has the highest quality (the first of equals), marked unsuccessful; None when no
    grasp was adapted at all.
    """
    adapted = [r for r in tried if r.adapted]
    for r in adapted:
        if r.firmly_succeeded:
            return r, True
    for r in adapted:
        if r.succeeded:
            return r, True
    if not adapted:
        return None, False
    return max(adapted, key=lambda r: r.best_epsilon), False


def _ranked(r: _Tried, pick: int | None = None) -> list[tuple[AdaptedGrasp, bool, Grasp]]:
    """Preference order (the demo's, or ``labels``); the chosen row first: ``pick`` when
    given, else the first firm success (:func:`firm_gripper`), else the first success, else the
    highest quality (the first of equals)."""
    rows = list(r.adapted)
    if not rows:
        return rows
    ok = [i for i, row in enumerate(rows) if row[1]]
    firm = [i for i in ok if r.is_firm(i)]
    if pick is None:
        pick = firm[0] if firm else ok[0] if ok else \
            max(range(len(rows)), key=lambda i: rows[i][0].final_epsilon)
    return [rows[pick]] + rows[:pick] + rows[pick + 1:]


def _chosen_correspondence(r: _Tried, demo_grasp: Grasp, target: _Target
                           ) -> ChosenCorrespondence:
    corr = r.correspondence
    back = np.linalg.inv(target.transform)
    dv = np.asarray(corr.demo_vertices, dtype=np.int64)
    nv = np.asarray(corr.new_vertices, dtype=np.int64)
    # positions on the searched mesh (upright, maybe refined), back in the original frame
    new_points = target.mesh.vertices[nv] @ back[:3, :3].T + back[:3, 3]
    return ChosenCorrespondence(
        demo_vertices=readonly(dv),
        new_vertices=readonly(target.caller_vertices(nv)),  # -1: a refined-in vertex
        demo_points=readonly(np.array(r.candidate.mesh.vertices[dv])),
        new_points=readonly(np.asarray(new_points, dtype=np.float64)),
        confidence=readonly(np.asarray(corr.confidence, dtype=np.float64)),
        demo_label=demo_grasp.label,
        demo_positions=readonly(np.asarray(demo_grasp.positions, dtype=np.float64)),
        demo_normals=readonly(np.asarray(demo_grasp.normals, dtype=np.float64)),
    )


# -- ranking by simulated success ----------------------------------------------------------------
class _SimRanking:
    """``AdaptParams.simulate_rank``: the accepted grasps' simulated success, best kept."""

    def __init__(self, params: AdaptParams, mesh: Mesh,
                 model: Callable[[Mesh], Any] | None,
                 report: Callable[[str, float], None], *,
                 given: tuple[Mesh, np.ndarray, Callable[[], Any]] | None = None) -> None:
        self.params, self.mesh, self._build, self.report = params, mesh, model, report
        self._given = given  # (the mesh as given, given -> searched frame, its decomposition)
        self._model: Any = None
        self.rows: list[dict[str, Any]] = []
        self.best: tuple[float, int, int, int] | None = None  # rate, candidate, row, ranking row

    @property
    def reached(self) -> bool:
        return self.best is not None and self.best[0] >= self.params.simulate_threshold

    def model(self) -> Any:
        if self._model is None:
            from graspcore.simulation import object_model

            if self._build is not None:
                self._model = self._build(self.mesh)
            elif self._given is not None:
                from graspcore.simulation import moved_decomposition

                given_mesh, transform, decomposition = self._given
                d = decomposition()
                if d.mesh_hash != given_mesh.content_hash:
                    raise GraspError("simulation_decomposition belongs to another mesh (content "
                                     "hash differs)", reason="decomposition_mismatch")
                self._model = object_model(self.mesh, decomposition=moved_decomposition(
                    d, transform, self.mesh))
            else:
                self._model = object_model(self.mesh, method=self.params.simulate_geometry)
        return self._model

    def add(self, ci: int, tried: _Tried, seconds: dict[str, float]) -> None:
        """Simulate candidate ``ci``'s accepted grasps (their gripper configurations)."""
        from graspcore.simulation import simulate_grasp

        for ri, ((_, ok, _), att) in enumerate(zip(tried.adapted, tried.attempts, strict=True)):
            if not ok or att.gripper is None or not att.gripper.valid:
                continue
            self.report("simulate", len(self.rows) / max(1, len(self.rows) + 1))
            t = time.perf_counter()
            r = simulate_grasp(self.model(), att.gripper, trials=self.params.simulate_rank,
                               seed=self.params.seed)
            seconds["simulate"] = seconds.get("simulate", 0.0) + time.perf_counter() - t
            summary = r.summary()
            self.rows.append({"demo_id": tried.candidate.demo_id, "label": att.grasp_label,
                              "successes": r.successes, "n_trials": r.n_trials,
                              "rate": r.rate, "interval": list(r.interval),
                              "failures": summary["failures"]})
            if self.best is None or r.rate > self.best[0]:
                self.best = (r.rate, ci, ri, len(self.rows) - 1)

    def to_json(self, chosen: int | None) -> dict[str, Any]:
        from graspcore.simulation import SIM_VERSION

        m = self._model
        return {"trials": self.params.simulate_rank, "threshold": self.params.simulate_threshold,
                "geometry": (self.params.simulate_geometry if m is None
                             else m.decomposition.method),
                "sim_version": SIM_VERSION, "reached_threshold": self.reached,
                "chosen": chosen, "chosen_grasp": None if chosen is None else self.rows[chosen],
                "grasps": self.rows}


# -- the pipeline --------------------------------------------------------------------------------
def adapt(
    new_mesh: Mesh,
    candidates: Sequence[Candidate],
    params: AdaptParams = AdaptParams(),
    *,
    new_features: MeshFeatures | None = None,
    progress: Callable[[str, float], None] | None = None,
    observed: Observed | None = None,
    simulation_model: Callable[[Mesh], Any] | None = None,
    simulation_decomposition: Callable[[], Any] | None = None,
) -> AdaptationResult:
    """Adapt the candidates' demo grasps to ``new_mesh``, falling back down the ranking.

    The steps: :func:`prepare_target`, then :func:`try_candidate` (correspond, adapt each demo
    grasp with :func:`graspcore.adaptation.adapt_grasp`, :func:`judge` it) down the ranking until
    one succeeds, then :func:`choose`.

    Parameters
    ----------
    new_mesh : Mesh
    candidates : sequence of Candidate
        Ranked, best first.
    params : AdaptParams
    new_features : MeshFeatures, optional
        Precomputed features of ``new_mesh`` (``params.new_samples`` samples); ignored when
        ``upright="pca"`` or ``"auto"`` rotates the mesh.
    progress : callable(stage, fraction), optional
        Called as work proceeds (``features``, ``correspond``, ``adapt``, ``done``).
    observed : Observed, optional
        What a sensor saw of ``new_mesh`` (a reconstruction from a point cloud): contacts only
        on observed surface, each attempt with its contacts' ``distance_to_observed`` and a
        ``confidence``, and the result's ``observed``.
    simulation_model : callable(Mesh) -> ObjectModel, optional
        With ``params.simulate_rank``: builds the simulated object of the searched mesh (e.g.
        :func:`graspcore.simulation.object_model` through a decomposition cache); default
        ``object_model(mesh, method=params.simulate_geometry)``.
    simulation_decomposition : callable() -> Decomposition, optional
        With ``params.simulate_rank`` and no ``simulation_model``: the decomposition of
        ``new_mesh`` as given (its content hash; e.g. read from a store, or computed once and
        stored by the caller), called when the first grasp is simulated; the pipeline carries
        it into the searched frame (:func:`graspcore.simulation.moved_decomposition` by the
        upright transform) instead of decomposing the searched mesh.

    Returns
    -------
    AdaptationResult

    Raises
    ------
    GraspError
        Only for unusable input (no candidates, a candidate without grasps, bad parameters,
        an implausible size with ``units``: ``MeshError("implausible_size")``).
    """
    t_start = time.perf_counter()
    _check_inputs(new_mesh, candidates)
    params = method_params(params)
    report = progress or (lambda stage, fraction: None)
    corr_params = params.correspondence or CorrespondenceParams()
    seconds = dict.fromkeys(("upright", "new_features", "search_graph", "demo_features",
                             "correspond", "adapt"), 0.0)
    target = prepare_target(new_mesh, params, new_features, seconds, report,
                            reference=candidates[0].mesh, observed=observed,
                            references=[c.mesh for c in candidates[1: params.k]])

    pool = list(candidates[: params.k] if params.fallback else candidates[:1])
    tried: list[_Tried] = []
    sims = (_SimRanking(params, target.mesh, simulation_model, report,
                        given=None if simulation_decomposition is None else
                        (new_mesh, np.asarray(target.transform), simulation_decomposition))
            if params.simulate_rank else None)
    # with search="best_first", every candidate is first tried with the greedy climb; only when
    # none is accepted are they searched best-first (in order, reusing the correspondences), so
    # a demonstration that transfers directly is preferred to a searched grasp
    staged = params.search == "best_first" and sims is None
    first = replace(params, search="greedy") if staged else params
    for ci, cand in enumerate(pool):
        tried.append(try_candidate(ci, cand, len(pool), target, first, corr_params, seconds,
                                   report, observed))
        if sims is not None:
            sims.add(ci, tried[-1], seconds)
            if sims.reached:
                break
        elif tried[-1].firmly_succeeded:
            break
    greedy_attempts: tuple[Attempt, ...] = ()
    if staged and not any(r.succeeded for r in tried):
        greedy_attempts = tuple(a for r in tried for a in r.attempts)
        searched: list[_Tried] = []
        for ci, prev in enumerate(tried):
            searched.append(try_candidate(ci, prev.candidate, len(tried), target, params,
                                          corr_params, seconds, report, observed,
                                          correspondence=prev.correspondence))
            if searched[-1].succeeded:
                break
        tried = searched + tried[len(searched):]

    warnings = tuple(target.warnings)
    ranking = None
    if sims is not None and sims.best is not None:
        rate, ci, ri, row = sims.best
        chosen, success = tried[ci], True
        ranked = _ranked(chosen, ri)
        ranking = sims.to_json(row)
        if not sims.reached:
            warnings += (f"simulated success of the best accepted grasp, {100 * rate:.0f} %, "
                         f"is below the threshold {100 * params.simulate_threshold:.0f} %",)
    else:
        chosen, success = choose(tried)
        ranked = _ranked(chosen) if chosen is not None else []
        if sims is not None:
            ranking = sims.to_json(None)
    gripper = None
    if ranked:
        gripper = next((a.gripper for a in chosen.attempts if a.grasp is ranked[0][0]), None) \
            if chosen is not None else None
    if success and ranking is None and gripper is not None and not firm_gripper(gripper, params):
        d = gripper.diagnostics
        warnings += (f"the chosen grasp's gripper configuration scores "
                     f"{float(d.get('score', 0.0)):.2f} (robustness "
                     f"{float(d.get('robustness', 0.0)):.2f}, pre-grasp margin "
                     f"{1e3 * float(d.get('margin', 0.0)):.1f} mm) below robust_enough; "
                     f"no candidate tried gave a grasp whose configuration reaches it",)
    seconds["total"] = time.perf_counter() - t_start
    report("done", 1.0)
    return AdaptationResult(
        success=success,
        demo_id=chosen.candidate.demo_id if chosen is not None else None,
        grasp=ranked[0][0] if ranked else None,
        grasps=tuple(g for g, _, _ in ranked),
        attempts=greedy_attempts + tuple(a for r in tried for a in r.attempts),
        seconds=seconds,
        upright_transform=readonly(np.array(target.transform, dtype=np.float64)),
        correspondence=(_chosen_correspondence(chosen, ranked[0][2], target)
                        if chosen is not None and ranked else None),
        refined_vertices=target.mesh.n_vertices,
        method=params.method,
        alignment=target.alignment,
        warnings=warnings,
        units=target.units,
        observed=_observed_summary(observed, chosen, ranked),
        gripper=gripper,
        simulation_ranking=ranking,
    )


def _observed_summary(observed: Observed | None, chosen: _Tried | None,
                      ranked: list[tuple[AdaptedGrasp, bool, Grasp]]) -> dict[str, Any] | None:
    """The result's ``observed`` member (point-cloud input only)."""
    if observed is None:
        return None
    out: dict[str, Any] = {"observed_share": observed.observed_share,
                           "support": observed.support,
                           "unobserved_vertices": int(observed.vertex_unobserved.sum()),
                           "distance_to_observed": None, "confidence": 0.0}
    if chosen is not None and ranked:
        d = observed.distance(ranked[0][0].positions)
        out["distance_to_observed"] = [float(x) for x in d]
        out["confidence"] = observed.confidence(d)
    return out
