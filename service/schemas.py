"""API schemas (pydantic), separate from the ORM models."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, model_validator

from service.jobs.status import JobStatus

# three numbers, declared as a plain array of numbers with three items: schemathesis 4.32
# turns a response schema's prefixItems (what pydantic writes for a tuple) into a list-valued
# `items` and then refuses it as an invalid schema (seen once in a CI run on POST /surface)
Vector3 = Annotated[tuple[float, float, float], WithJsonSchema(
    {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3})]
Triangle = Annotated[tuple[int, int, int], WithJsonSchema(
    {"type": "array", "items": {"type": "integer"}, "minItems": 3, "maxItems": 3})]
Range = Annotated[tuple[float, float], WithJsonSchema(
    {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2})]
UTCDatetime = datetime
"""A timezone-aware UTC timestamp (service.storage.models.UTCDateTime makes them aware on
SQLite too)."""

GRASP_EXAMPLE: dict[str, Any] = {
    "label": "rim",
    "contacts": [
        {"position": [0.05, 0.0, 0.0], "normal": [1.0, 0.0, 0.0]},
        {"position": [-0.025, 0.0433, 0.0]},
        {"position": [-0.025, -0.0433, 0.0]},
    ],
}


class ContactIn(BaseModel):
    """A point contact: position in mesh coordinates (m) and optional outward unit normal."""

    position: Vector3
    normal: Vector3 | None = None


class GripperIn(BaseModel):
    """A grasp given as a gripper grasp: the contacts are where it closes on the mesh."""

    model: Literal["parallel_jaw", "robotiq_2f85", "franka_hand", "three_finger"]
    pose: list[list[float]] = Field(min_length=4, max_length=4, description=(
        "(4, 4) grasp frame -> mesh frame: x closing axis, z approach (palm into the object), "
        "y = z x x, origin between the pads (parallel jaw) or at the palm centre (hand); m."))
    width: float | None = Field(None, ge=0, description="Opening (parallel jaw), m.")
    joints: list[float] | None = Field(None, min_length=7, max_length=7,
                                       description="Joint angles (hand), rad.")


GRIPPER_GRASP_EXAMPLE: dict[str, Any] = {
    "label": "top", "gripper": {"model": "robotiq_2f85", "width": 0.04, "pose": [
        [1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.035], [0, 0, 0, 1]]},
}


class GraspCreate(BaseModel):
    """A grasp in the grasp JSON format: ``contacts``, or a ``gripper`` grasp."""

    model_config = ConfigDict(json_schema_extra={"examples": [GRASP_EXAMPLE,
                                                              GRIPPER_GRASP_EXAMPLE]})

    label: str = Field("", max_length=100)
    contacts: list[ContactIn] | None = Field(None, min_length=2, max_length=16)
    gripper: GripperIn | None = None

    @model_validator(mode="after")
    def _one_of(self) -> GraspCreate:
        if (self.contacts is None) == (self.gripper is None):
            raise ValueError("give either contacts or gripper")
        return self


class ContactPublic(BaseModel):
    position: Vector3
    normal: Vector3 | None = None


class GraspPublic(BaseModel):
    """A stored grasp with its Ferrari-Canny qualities (normals as used for them)."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    demo_id: int
    label: str
    contacts: list[ContactPublic]
    epsilon_l1: float = Field(description="Ferrari-Canny L1 quality (0 without force closure).")
    epsilon_linf: float | None
    force_closure: bool
    gripper: dict[str, Any] | None = Field(None, description=(
        "For a grasp given as a gripper grasp: model, pose, width or joints, approach, "
        "closed_width, epsilon (soft contacts); its contacts are where it closes."))
    created_at: UTCDatetime


DEMO_EXAMPLE: dict[str, Any] = {
    "id": 1, "name": "mug-a", "category": "mug", "mesh_format": "ply",
    "content_hash": "9f2c...", "n_vertices": 2562, "n_faces": 5120, "n_grasps": 1,
    "watertight": True, "created_at": "2026-01-01T00:00:00Z", "descriptor_cached": True,
    "features_cached": True,
}


class DemoSummary(BaseModel):
    """A stored demonstration object, as listed (GET /demos/{id} adds its grasps)."""

    model_config = ConfigDict(
        from_attributes=True,
        json_schema_extra={"examples": [DEMO_EXAMPLE]},
    )

    id: int
    name: str
    category: str
    mesh_format: str
    content_hash: str
    n_vertices: int
    n_faces: int
    n_grasps: int
    watertight: bool
    created_at: UTCDatetime
    descriptor_cached: bool = False
    features_cached: bool = False


class DemoPublic(DemoSummary):
    """A stored demonstration object with its grasps."""

    model_config = ConfigDict(
        from_attributes=True,
        json_schema_extra={"examples": [{
            **DEMO_EXAMPLE,
            "grasps": [{"id": 1, "demo_id": 1, **GRASP_EXAMPLE, "epsilon_l1": 0.21,
                        "epsilon_linf": 0.6, "force_closure": True,
                        "created_at": "2026-01-01T00:00:00Z"}],
        }]},
    )

    grasps: list[GraspPublic] = []


class DemosPublic(BaseModel):
    """One page of demos and the total count matching the filter."""

    data: list[DemoSummary]
    count: int


class QualityPublic(BaseModel):
    """Ferrari-Canny quality of one grasp on the uploaded mesh."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "epsilon_l1": 0.3401, "epsilon_linf": 0.8381, "force_closure": True, "good": True,
        "reason": "ok", "center_of_mass": [0, 0, 0], "torque_scale": 1.0, "friction": 0.8,
        "cone_edges": 8, "contacts": [{"position": [1, 0, 0], "normal": [1, 0, 0]}],
        "seconds": 0.002,
    }]})

    epsilon_l1: float
    epsilon_linf: float | None
    force_closure: bool
    good: bool = Field(description="epsilon_l1 > 0.01 (thesis ch. 7).")
    reason: str
    center_of_mass: Vector3
    torque_scale: float
    friction: float
    cone_edges: int
    contacts: list[ContactPublic]
    seconds: float


RetrievalMode = Literal["combined", "sh"]
"""``combined``: the two-stage ranking of docs/retrieval.md; ``sh``: SH descriptor distance."""


class SurfacePublic(BaseModel):
    """A mesh to pick contacts on, in the upload's frame: every vertex lies on its surface."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
        "faces": [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        "normals": [[-0.577, -0.577, -0.577], [0.408, -0.408, 0.816], [-0.408, 0.408, 0.816],
                    [-0.408, -0.408, 0.816]],
        "center_of_mass": [0.25, 0.25, 0.25], "rho": 0.829, "spacing": 1.414,
        "n_vertices": 4, "n_faces": 4,
    }]})

    vertices: list[Vector3] = Field(description="Positions (m), each on the uploaded surface.")
    faces: list[Triangle] = Field(description="Triangles (vertex indices).")
    normals: list[Vector3] = Field(description="Outward unit normal at each vertex.")
    center_of_mass: Vector3 = Field(description="The c of the grasp wrenches.")
    rho: float = Field(description="Largest distance from c to a vertex (m).")
    spacing: float = Field(description="Longest served edge (m): the picking resolution.")
    n_vertices: int = Field(description="Vertices of the uploaded mesh.")
    n_faces: int = Field(description="Faces of the uploaded mesh.")


class GripperModelPublic(BaseModel):
    """A built-in gripper model (``GET /grippers``)."""

    name: Literal["parallel_jaw", "robotiq_2f85", "franka_hand", "three_finger"]
    kind: Literal["parallel_jaw", "three_finger"]
    stroke: Range | None = Field(
        description="Smallest and largest opening between the pads (m); null for a hand.")
    pad_contacts: int = Field(description="Contacts to pick for it: 2 pads, or 3 fingertips.")


class GrippersPublic(BaseModel):
    """The gripper models ``POST /grasps/solve``, ``POST /adapt`` and demo grasps accept."""

    data: list[GripperModelPublic]


class GripperBoxPublic(BaseModel):
    """One collision box of the gripper, as its 8 corners in the upload's frame."""

    name: str = Field(description="palm, finger_left, finger_right, f1_proximal ...")
    state: Literal["closed", "pre_grasp"] = Field(
        description="closed: at the pose with the grasp's opening; pre_grasp: backed off along "
        "-z, opened.")
    corners: list[Vector3] = Field(min_length=8, max_length=8, description=(
        "Corners in the order of a (-1, 1)^3 grid, x slowest: center + R @ (s * half_extents)."))


class CandidatePublic(BaseModel):
    """A ranked stored demo with its scores (smaller is more similar)."""

    demo_id: int
    name: str
    category: str
    distance: float = Field(description="L2 distance between shape descriptors.")
    score: float | None = Field(default=None, description="The score the ranking sorted by: the "
                                "combined score (stage 2 for the shortlist, else stage 1), or "
                                "the descriptor distance with GRASPDB_RETRIEVAL=sh.")
    stage1_score: float | None = Field(default=None,
                                       description="Stage-1 score (the SH term and any "
                                       "stage-1 term; SH alone with the default rule).")
    stage2_score: float | None = Field(default=None, description="Stage-2 score (stage 1 plus the "
                                       "stage-2 terms: size and silhouette with the default "
                                       "rule); null outside the stage-2 shortlist.")
    terms: dict[str, float] | None = Field(default=None, description="Each signal's raw distance: "
                                           "sh, and in the shortlist size and silhouette.")


class NoveltyCalibrationPublic(BaseModel):
    """How the novelty threshold was chosen for the library the query was ranked against."""

    threshold: float = Field(description="The threshold used.")
    method: Literal["conformal", "fixed"] = Field(
        description="conformal: the library's own threshold, the ceil((n + 1)(1 - alpha))-th "
        "smallest of n leave-one-out novelty scores of stored demos that have a category "
        "fellow (a familiar query is flagged with probability <= alpha); fixed: fewer than "
        "min_n such scores, so the threshold cross-validated on the real meshes (1.517; 0.943 "
        "for the global rule of a one-demo library).")
    alpha: float = Field(description="Promised false-novel rate (GRASPDB_NOVELTY_ALPHA).")
    n: int = Field(description="Leave-one-out scores calibrated on.")
    eligible: int = Field(description="Stored demos whose category has another member (n is "
                          "at most 200 of them, a seeded sample).")
    demos: int = Field(description="Stored demos in the library.")
    min_n: int = Field(description="Fewest scores for the conformal threshold: "
                       "ceil((n + 1)(1 - alpha)) <= n - 1, so that at least one score is above "
                       "it (39 at alpha 0.05).")


class NoveltyPublic(BaseModel):
    """Whether any stored demo is similar to the uploaded mesh (docs/retrieval.md)."""

    score: float = Field(description="Novelty score of the best candidate of the combined "
                         "ranking (local rule: its score minus half of its own "
                         "nearest-neighbour score, terms.score - 0.5 terms.radius).")
    threshold: float = Field(description="The library's calibrated threshold (calibration).")
    novel: bool = Field(description="score > threshold: no stored demo is similar.")
    rule: Literal["local", "global"] = Field(
        "local", description="local: relative to the best demo's nearest other demo; global: "
        "the fallback when the library holds a single demo.")
    demo_id: int | None = Field(None, description="The demo the score was measured against.")
    terms: dict[str, float] = Field(default_factory=dict,
                                    description="What the score was computed from.")
    calibration: NoveltyCalibrationPublic | None = Field(
        None, description="How the threshold was chosen (docs/retrieval.md).")


class RetrievePublic(BaseModel):
    """Stored demos ranked for the uploaded mesh, with the novelty of the best."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "candidates": [{"demo_id": 3, "name": "mug-a", "category": "mug", "distance": 0.12,
                        "score": 0.61, "stage1_score": 0.35, "stage2_score": 0.61,
                        "terms": {"sh": 0.12, "size": 0.08, "silhouette": 2.6}}],
        "count": 1, "seconds": 0.35, "retrieval": "combined",
        "novelty": {"score": 0.365, "threshold": 0.742, "novel": False, "rule": "local",
                    "demo_id": 3, "terms": {"score": 0.61, "radius": 0.49},
                    "calibration": {"threshold": 0.742, "method": "conformal", "alpha": 0.05,
                                    "n": 69, "eligible": 69, "demos": 70, "min_n": 39}},
    }]})

    candidates: list[CandidatePublic]
    count: int = Field(description="Demos in the index.")
    seconds: float
    retrieval: RetrievalMode = Field("sh", description="The ranking used (GRASPDB_RETRIEVAL).")
    novelty: NoveltyPublic | None = Field(None, description="Null when nothing was ranked.")
    units: dict[str, Any] | None = Field(
        None, description="How the query's coordinates were read (unit, factor to metres, "
        "diagonal_input, diagonal_m, warning).")
    warnings: list[str] = Field(default_factory=list,
                                description="A guessed unit, when auto guessed one.")




class ResultModel(BaseModel):
    """Base of the result schemas: they describe graspcore's ``to_json()`` and keep any member
    it adds (so the JSON served is exactly the JSON stored)."""

    model_config = ConfigDict(extra="allow")


class AdaptedContactResult(ResultModel):
    vertex: int = Field(description="New-mesh vertex the contact sits on (-1: an added vertex).")
    position: Vector3
    normal: Vector3 = Field(description="Outward unit normal.")
    # absent (not null) for a mesh: the served JSON is exactly the stored JSON
    distance_to_observed: float | None = Field(
        None, exclude_if=lambda v: v is None,
        description="Point-cloud input only: distance (upload units) to the nearest observed "
        "point (never a point a completion inferred); absent for a mesh.")
    observed: bool | None = Field(
        None, exclude_if=lambda v: v is None,
        description="Point-cloud input only: the contact is within 5 mm of an observed "
        "point (on observed surface); false: on surface the reconstruction or the completion "
        "inferred; absent for a mesh.")


class CompletionResult(ResultModel):
    """Point-cloud input: how the cloud was completed and how many contacts rest on inferred
    surface (``POST /adapt`` complete)."""

    method: Literal["none", "revolution"]
    observed_tolerance: float = Field(description="Metres: a contact farther than this from "
                                      "every observed point is on inferred surface (5 mm).")
    axis: Vector3 | None = Field(description="revolution: the fitted axis's unit direction.")
    center: Vector3 | None = Field(description="revolution: a point on the fitted axis.")
    residual: float | None = Field(description="revolution: median distance of the inliers' "
                                   "normal lines to the axis (null without inliers).")
    inlier_share: float | None = Field(description="revolution: share of the points whose "
                                       "normal line passes near the axis.")
    revolved_share: float | None = Field(description="revolution: share of the observed "
                                         "points on profile cells revolved (seen over at "
                                         "least 60 degrees of azimuth).")
    added_points: int = Field(description="Points the completion added.")
    axis_tilt_deg: float | None = Field(
        None, description="revolution: angle between world +z (the axis assumed) and the axis "
        "direction fitted freely from the cloud's normals.")
    axis_fitted: bool = Field(
        False, description="revolution: true when the object does not stand along +z (tilt "
        "over 10 degrees and the fitted axis explains the cloud clearly better): it was "
        "revolved about the fitted axis, and a warning says so.")
    contacts: int = Field(description="Contacts of the chosen grasp (0: none chosen).")
    contacts_inferred: int = Field(description="Of them, on inferred surface (observed "
                                   "false).")


class ContactRegionResult(ResultModel):
    region: str = Field(description="The demo part the contact was demonstrated on, or patch.")
    inside: bool
    found_in: str = Field(description="The demo region whose image the contact lies in.")


class AdaptedGraspResult(ResultModel):
    """One adapted grasp on the new mesh (graspcore ``AdaptedGrasp.to_json()``)."""

    label: str
    contacts: list[AdaptedContactResult]
    initial_epsilon: float = Field(description="epsilon_L1 where the correspondence put it.")
    final_epsilon: float = Field(description="epsilon_L1 after hill climbing.")
    rounds: int
    evaluations: int
    stop_reason: str
    initial_vertices: list[int]
    drift: list[float] = Field(description="Each contact's move, as a fraction of rho.")
    shape_penalty: float | None
    seconds: float
    regions: list[ContactRegionResult] = Field(
        default_factory=list, description="Per contact: its demonstrated region, whether it is "
        "inside that region's correspondence image, and the region it is found in (empty for "
        "method=thesis and for results stored before regions).")


ATTEMPT_REASONS: dict[str, str] = {
    "ok": "the adapted grasp passed every check",
    "epsilon_not_reached (<stop>)": "its epsilon_L1 stayed at or below the target (`epsilon`); "
    "<stop> is why the hill climbing stopped: epsilon_reached, local_maximum or max_rounds",
    "low_confidence": "the correspondence was too unsure of where the demo's contacts go",
    "drifted": "hill climbing moved a contact farther than the drift limit from where the "
    "correspondence put it (keep_shape)",
    "off_region": "a contact left the part of the object it was demonstrated on (the demo's "
    "regions, or the height band of the contact on the demo)",
    "unobserved_contact": "point-cloud input: a contact lies on surface no observed point "
    "supports",
    "no_matching_grasp": "the demo has no grasp with the requested label(s)",
    "<gripper failure>": "with a gripper: the gripper cannot execute the grasp; one of "
    "too_few_contacts, no_opposing_contacts, width_out_of_stroke, pad_missed, "
    "no_collision_free_approach, low_quality, ik_residual, ik_collision",
}
"""What an attempt's ``reason`` means (the OpenAPI description of the field says it too)."""


class AttemptResult(ResultModel):
    """One (candidate demo, demo grasp) attempt and its outcome."""

    demo_id: int | str | None
    grasp_label: str | None
    distance: float = Field(description="Descriptor distance of the candidate demo.")
    bp_iterations: int
    converged: bool
    mean_confidence: float
    initial_epsilon: float
    final_epsilon: float
    outcome: str = Field(description="success, or failed (see reason).")
    reason: str = Field(description="Why the attempt succeeded or failed: " + "; ".join(
        f"`{k}`: {v}" for k, v in ATTEMPT_REASONS.items()) + ".")
    rounds: int
    evaluations: int
    max_drift: float
    seconds: dict[str, float]
    score: float | None = Field(None, description="The candidate's ranking score (see "
                                "CandidatePublic); added by the service.")
    stage1_score: float | None = None
    stage2_score: float | None = None
    terms: dict[str, float] | None = None


class DemoGraspResult(ResultModel):
    label: str
    contacts: list[ContactPublic]


class CorrespondenceResult(ResultModel):
    """The chosen attempt's correspondence (row i of each list belongs together)."""

    demo_vertices: list[int]
    new_vertices: list[int]
    demo_points: list[Vector3]
    new_points: list[Vector3]
    confidence: list[float]
    demo_grasp: DemoGraspResult


Matrix4 = list[list[float]]


class GripperFrameResult(ResultModel):
    """A gripper configuration's poses and contacts in the uploaded mesh's own frame."""

    pose: Matrix4
    pre_grasp: Matrix4
    approach: Vector3
    contacts: list[Vector3]
    normals: list[Vector3]


class GripperGraspResult(ResultModel):
    """A gripper configuration (graspcore ``pipeline.gripper_json``): the top-level poses are in
    the object frame (the upload after ``upright_transform``), ``upload`` in the upload's."""

    model: str = Field(description="Registry name of the gripper (POST /adapt gripper).")
    kind: Literal["parallel_jaw", "three_finger"]
    valid: bool = Field(description="A collision-free configuration within the limits.")
    failure: str | None = Field(description="Why not valid (width_out_of_stroke, "
                                "no_collision_free_approach, ik_residual ...).")
    detail: str
    frame: Literal["object"]
    pose: Matrix4 = Field(description="(4, 4) grasp frame -> object frame: x closing axis, "
                          "z approach (palm into the object), y = z x x; metres.")
    width: float | None = Field(description="Opening between the pads (parallel jaw).")
    joints: list[float] | None = Field(description="Joint angles, rad (hand).")
    pre_grasp: Matrix4 = Field(description="The pose backed off along -z.")
    pre_grasp_width: float | None
    approach: Vector3
    contacts: list[Vector3] = Field(description="Where the gripper touches when it closes.")
    normals: list[Vector3]
    epsilon: float = Field(description="epsilon_L1 of the contacts under contact_model.")
    contact_model: Literal["soft", "hard"]
    residual: float
    upload: GripperFrameResult


class DemoVersion(BaseModel):
    """The demo an adaptation used, as it was then."""

    id: int = Field(description="Its id (never reused, even after a delete).")
    content_hash: str = Field(description="SHA-256 of its mesh geometry: the version used.")
    name: str
    category: str


class AdaptationResult(ResultModel):
    """The pipeline's result (graspcore ``AdaptationResult.to_json()``)."""

    success: bool
    demo_id: int | str | None = Field(description="The chosen demo (the best attempt's "
                                      "when unsuccessful).")
    epsilon_l1: float | None
    grasp: AdaptedGraspResult | None = Field(description="The chosen grasp, in the frame of "
                                             "the uploaded mesh.")
    grasps: list[AdaptedGraspResult] = Field(description="Every adapted grasp of the chosen "
                                             "demo: the chosen one first (the first success "
                                             "in preference order), then the others in "
                                             "preference order.")
    attempts: list[AttemptResult]
    seconds: dict[str, float] = Field(description="Seconds per stage.")
    upright_transform: list[list[float]] = Field(description="(4, 4) transform applied to the "
                                                 "new mesh before adapting.")
    correspondence: CorrespondenceResult | None
    refined_vertices: int
    outcome: Literal["success", "failed", "no_similar_demo"] | None = Field(
        None, description="no_similar_demo: require_similar was set and the upload is novel "
        "(nothing was adapted).")
    retrieval: RetrievalMode | None = Field(None, description="The ranking used.")
    candidates: list[CandidatePublic] | None = Field(None, description="The ranked candidates "
                                                     "(null when a demo was asked for).")
    novelty: NoveltyPublic | None = Field(None, description="Null when nothing was ranked.")
    method: str = Field(default="default", description="default or thesis.")
    alignment: dict[str, Any] | None = Field(
        None, description="upright=auto only: the rotation that turned the upload into the "
        "demo's frame (rotation, up, tilt_deg, transform, confidence in [0, 1], symmetric, "
        "...).")
    units: dict[str, Any] | None = Field(
        None, description="How the upload's coordinates were read (unit, factor to metres, "
        "requested, diagonal_input, diagonal_m, warning). Results are in the upload's own "
        "units.")
    warnings: list[str] = Field(
        default_factory=list, description="What to know about the result (a guessed unit, a "
        "low-confidence alignment, contacts on inferred surface ...).")
    completion: CompletionResult | None = Field(
        None, exclude_if=lambda v: v is None,
        description="Point-cloud input only (absent for a mesh): the completion used "
        "(complete) and how many of the chosen grasp's contacts lie on inferred surface.")
    demo: DemoVersion | None = Field(None, description="The chosen demo (demo_id) as it was "
                                     "when used; kept when it is deleted later.")
    gripper: GripperGraspResult | None = Field(None, description="The chosen grasp's gripper "
                                               "configuration (POST /adapt gripper).")
    simulation: SimulationResult | SimulationSkipped | None = Field(
        None, description="MuJoCo trials of the gripper configuration (POST /adapt simulate=N), "
        "or why they did not run.")
    simulation_ranking: SimulationRanking | None = Field(
        None, exclude_if=lambda v: v is None,
        description="POST /adapt simulate_rank=N: every accepted grasp's simulated "
        "success, and which one is reported (absent without the option).")


class AdaptationPublic(BaseModel):
    """A stored adaptation: options, status and (once finished) the full pipeline result."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    status: JobStatus = Field(
        description="succeeded: a good grasp; failed: every candidate failed.")
    success: bool | None
    demo_id: int | None = Field(description="The chosen demo; null when it failed or that demo "
                                "was deleted since (demo_hash and demo_name still name it).")
    demo_hash: str | None = Field(None, description="Content hash of the chosen demo's mesh: "
                                  "the demo version the result used.")
    demo_name: str | None = Field(None, description="The chosen demo's name when it was used.")
    options: dict[str, Any]
    result: AdaptationResult | None = Field(None, description="The pipeline's result, once "
                                            "the job finished.")
    error: dict[str, Any] | None = Field(None, description="The problem, when status is error.")
    seconds: float | None
    created_at: UTCDatetime
    finished_at: UTCDatetime | None


class GraspnetRow(BaseModel):
    """A graspnetAPI-style row (its gripper frame: x approach, y closing; rotation = our
    pose's columns [z, x, y]); ``array`` is [score, width, height, depth, rotation (9, row
    major), translation (3)]."""

    score: float
    width: float
    height: float
    depth: float
    rotation: list[list[float]]
    translation: Vector3
    array: list[float]


class GripperGraspExport(BaseModel):
    """GET /adaptations/{id}/grasp.json: the gripper configuration in the upload's frame."""

    model: str
    kind: Literal["parallel_jaw", "three_finger"]
    frame: Literal["upload"]
    frame_convention: str
    pose: Matrix4 = Field(description="(4, 4) grasp frame -> the uploaded mesh's frame.")
    pre_grasp: Matrix4
    approach: Vector3
    width: float | None
    pre_grasp_width: float | None
    joints: list[float] | None
    epsilon: float
    contact_model: Literal["soft", "hard"]
    contacts: list[Vector3]
    normals: list[Vector3]
    object_frame: dict[str, Any] = Field(description="pose, pre_grasp, approach in the frame "
                                         "the pipeline adapted in, and the upright_transform.")
    graspnet: GraspnetRow | None = Field(description="Parallel jaw only.")


class JobPublic(BaseModel):
    """The state of an adaptation job."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "id": "3f2a...", "status": "running", "stage": "correspond", "progress": 0.4,
        "adaptation": "/adaptations/3f2a...", "created_at": "2026-01-01T00:00:00Z",
        "finished_at": None,
    }]})

    id: str
    status: JobStatus
    stage: str
    progress: float = Field(ge=0, le=1)
    adaptation: str = Field(description="Where the stored adaptation is.")
    created_at: UTCDatetime
    finished_at: UTCDatetime | None
    kind: Literal["adapt", "simulate"] = Field(
        "adapt", description="adapt (POST /adapt) or simulate (POST /simulate).")
    result: str | None = Field(None, description="Where the job's result is: /adaptations/{id} "
                               "or /simulations/{id}.")


class Health(BaseModel):
    status: Literal["ok", "not-ready"]
    detail: str = ""
    demos: int | None = None
    revision: str | None = None


class SimulationTrial(BaseModel):
    """One perturbed trial of a simulation."""

    success: bool
    failure: str = Field(description="ok, no_contact, dropped, slipped or unstable.")
    phase: str = Field(description="Phase at whose end the criteria first failed (\"\" if none).")
    held: bool
    height: float = Field(description="Rise of the centre of mass (m).")
    displacement: float = Field(description="Motion relative to the palm (m).")
    friction: float
    mass: float = Field(description="kg.")


class SimulationResult(BaseModel):
    """The stored result of a simulation job (graspcore.simulation.run.Simulation.to_json)."""

    model_config = ConfigDict(extra="allow")

    sim_version: str = Field(description="The trial protocol's version (SIM_VERSION).")
    successes: int
    n_trials: int
    rate: float = Field(ge=0, le=1, description="Success rate.")
    wilson_interval: list[float] = Field(description="Wilson 95 % interval of the rate.")
    robust_quality: dict[str, float] | None = Field(
        None, description="Dex-Net's analytic robust quality under the same perturbations: "
        "p_force_closure, robust_epsilon, contacts_found.")
    trials: list[SimulationTrial]
    failures: dict[str, int]
    seed: int
    gripper: str
    solved: bool = Field(description="The gripper configuration was solved from contacts.")
    grasp: dict[str, Any] = Field(description="The gripper grasp simulated.")
    decomposition: dict[str, Any] = Field(description="Collision geometry used (method, parts, "
                                          "from_cache ...).")
    notes: list[str] = Field(description="Caveats (single hull, rendering unavailable ...).")
    filmstrip: bool = Field(description="A filmstrip PNG was rendered.")


class SimulationPublic(BaseModel):
    """A stored simulation job: options, status and (once finished) its result."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    status: JobStatus = Field(description="succeeded: the trials ran; error / timeout: see "
                              "error.")
    success: bool | None = Field(description="The grasp held in at least half of the trials.")
    options: dict[str, Any]
    result: SimulationResult | None = None
    error: dict[str, Any] | None = Field(None, description="The problem, when status is error.")
    seconds: float | None
    created_at: UTCDatetime
    finished_at: UTCDatetime | None
    filmstrip: str | None = Field(None, description="URL of the filmstrip PNG, when rendered.")


class SimulationSkipped(BaseModel):
    """POST /adapt simulate=N when the trials could not run (no valid gripper grasp, an error)."""

    skipped: str = Field(description="Why no trial ran.")
    error: dict[str, Any] | None = Field(None, description="The problem, when one stopped it.")


class SimulationRankRow(ResultModel):
    """One accepted grasp simulated for ``simulate_rank``."""

    demo_id: int | str = Field(description="The demo it was adapted from.")
    label: str | None = Field(description="The demo grasp's label.")
    successes: int
    n_trials: int
    rate: float = Field(ge=0, le=1, description="Simulated success rate.")
    interval: list[float] = Field(description="Wilson 95 % interval of the rate.")
    failures: dict[str, int] = Field(description="Failed trials by outcome.")


class SimulationRanking(ResultModel):
    """POST /adapt simulate_rank=N (graspcore ``AdaptationResult.simulation_ranking``)."""

    trials: int = Field(description="Trials per grasp (simulate_rank).")
    threshold: float = Field(description="The rate that ends the fall back down the ranking.")
    geometry: str = Field(description="Collision geometry simulated (coacd, or convex_hull "
                          "also when CoACD ran out of time).")
    sim_version: str = Field(description="The trial protocol's version (SIM_VERSION).")
    reached_threshold: bool = Field(description="A grasp reached the threshold; false: the "
                                    "best simulated grasp is reported anyway, with a warning.")
    chosen: int | None = Field(description="Index in grasps of the reported grasp (null: no "
                               "grasp was accepted).")
    chosen_grasp: SimulationRankRow | None = Field(description="That row.")
    grasps: list[SimulationRankRow] = Field(description="Every simulated grasp, in the order "
                                            "simulated.")


AdaptationResult.model_rebuild()


class MjcfGripperPublic(BaseModel):
    """The parallel-jaw model derived from an uploaded MJCF gripper (graspcore.grippers.mjcf)."""

    name: str = Field(description="mjcf:<the MJCF model attribute>.")
    stroke: Range = Field(description="Smallest and largest pad distance (m) over "
                                        "the actuated joint's range.")
    finger_length: float
    finger_thickness: float
    pad_width: float
    pad_height: float
    palm_size: Vector3
    max_force: float = Field(description="N: the actuator's forcerange (100 when unlimited).")
    pad_friction: float
    joint: str = Field(description="The actuated joint.")
    actuator: str
    notes: list[str] = Field(description="What the reduction to boxes left out.")


class GripperSolvePublic(BaseModel):
    """POST /grasps/solve: one contact grasp turned into a gripper configuration. A grasp no
    configuration realises is still a 200 result: ``gripper.valid`` false, ``gripper.failure``
    says why (width_out_of_stroke, no_collision_free_approach, ik_residual ...)."""

    gripper: GripperGraspResult = Field(description="The configuration; the mesh is taken as "
                                        "uploaded, so its object and upload frames coincide.")
    model: MjcfGripperPublic | None = Field(description="The model derived from gripper_mjcf "
                                            "(null for a built-in gripper).")
    boxes: list[GripperBoxPublic] = Field([], description="The gripper's collision boxes to "
                                          "draw, closed at the pose and opened at the "
                                          "pre-grasp (none without a pose).")
    seconds: float = Field(description="The solve's seconds (after the mesh was loaded).")
