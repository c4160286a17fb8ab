"""API schemas (pydantic), separate from the ORM models."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.jobs.status import JobStatus

Vector3 = tuple[float, float, float]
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


class GraspCreate(BaseModel):
    """A grasp in the grasp JSON format."""

    model_config = ConfigDict(json_schema_extra={"examples": [GRASP_EXAMPLE]})

    label: str = Field("", max_length=100)
    contacts: list[ContactIn] = Field(min_length=2, max_length=16)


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


class CandidatePublic(BaseModel):
    demo_id: int
    name: str
    category: str
    distance: float = Field(description="L2 distance between shape descriptors.")


class RetrievePublic(BaseModel):
    """Stored demos ranked by descriptor distance to the uploaded mesh."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "candidates": [{"demo_id": 3, "name": "mug-a", "category": "mug", "distance": 0.12}],
        "count": 1, "seconds": 0.35,
    }]})

    candidates: list[CandidatePublic]
    count: int = Field(description="Demos in the index.")
    seconds: float




class ResultModel(BaseModel):
    """Base of the result schemas: they describe graspcore's ``to_json()`` and keep any member
    it adds (so the JSON served is exactly the JSON stored)."""

    model_config = ConfigDict(extra="allow")


class AdaptedContactResult(ResultModel):
    vertex: int = Field(description="New-mesh vertex the contact sits on (-1: an added vertex).")
    position: Vector3
    normal: Vector3 = Field(description="Outward unit normal.")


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
    reason: str
    rounds: int
    evaluations: int
    max_drift: float
    seconds: dict[str, float]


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


class AdaptationResult(ResultModel):
    """The pipeline's result (graspcore ``AdaptationResult.to_json()``)."""

    success: bool
    demo_id: int | str | None = Field(description="The chosen demo (the best attempt's "
                                      "when unsuccessful).")
    epsilon_l1: float | None
    grasp: AdaptedGraspResult | None = Field(description="The chosen grasp, in the frame of "
                                             "the uploaded mesh.")
    grasps: list[AdaptedGraspResult] = Field(description="Every adapted grasp of the chosen "
                                             "demo, ranked.")
    attempts: list[AttemptResult]
    seconds: dict[str, float] = Field(description="Seconds per stage.")
    upright_transform: list[list[float]] = Field(description="(4, 4) transform applied to the "
                                                 "new mesh before adapting.")
    correspondence: CorrespondenceResult | None
    refined_vertices: int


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


class Health(BaseModel):
    status: Literal["ok", "not-ready"]
    detail: str = ""
    demos: int | None = None
    revision: str | None = None
