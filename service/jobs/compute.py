"""The CPU work the service hands to its worker processes (top-level functions, keyword-only).

Everything here takes and returns plain data (bytes, frozen records, numpy arrays) so that it
crosses the process boundary cheaply, and never touches the database. Mesh intake limits are
graspcore's typed :class:`~graspcore.constants.MeshLimits`.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import trimesh

from graspcore.constants import LIMITS, MeshLimits
from graspcore.errors import GraspSpecError
from graspcore.grasp import parse_grasp, parse_grasps
from graspcore.grippers.demo import grasp_from_gripper, parse_gripper_spec
from graspcore.mesh import Mesh
from graspcore.mesh_io import load_mesh
from graspcore.pipeline import Candidate
from graspcore.pipeline import adapt as run_pipeline
from graspcore.quality import evaluate_grasp
from graspcore.typed import readonly
from service.catalog.features import (
    demo_features,
    descriptor_bytes,
    descriptor_version,
    feature_version,
    features_from_bytes,
)
from service.catalog.records import StoredCandidate
from service.jobs.progress import report
from service.jobs.requests import AdaptRequest


def load_limited(data: bytes, fmt: str, limits: MeshLimits = LIMITS) -> Mesh:
    """:func:`graspcore.mesh_io.load_mesh` within ``limits``."""
    return load_mesh(data, fmt, max_faces=limits.max_faces, max_vertices=limits.max_vertices,
                     max_bytes=limits.max_bytes)


def grasp_record(mesh: Mesh, grasp_json: Any, *, where: str, linf_max_contacts: int = 6
                 ) -> dict[str, Any]:
    """Validate one grasp on ``mesh`` and compute its qualities (the stored grasp row).

    A grasp given as a ``gripper`` object (:mod:`graspcore.grippers.demo`) gets the contacts
    the gripper makes when it closes at its pose on ``mesh``; the row keeps the gripper too.
    """
    gripper: dict[str, Any] | None = None
    if isinstance(grasp_json, dict) and grasp_json.get("gripper") is not None:
        if grasp_json.get("contacts") is not None:
            raise GraspSpecError(f"{where}: give contacts or gripper, not both (the contacts "
                                 "of a gripper grasp are where it closes on the mesh)")
        label = grasp_json.get("label", "") or ""
        parse_grasp({"label": label, "contacts": [{"position": [0, 0, 0]}] * 2}, where=where)
        spec = parse_gripper_spec(grasp_json["gripper"], where=f"{where}.gripper")
        g, closed = grasp_from_gripper(mesh, spec, label)
        gripper = {**spec.to_json(), "approach": spec.approach.tolist(),
                   "closed_width": closed.width, "epsilon": float(closed.epsilon),
                   "contact_model": closed.contact_model}
    else:
        g = parse_grasp(grasp_json, where=where)
        g.check_on_surface(mesh)
    g = g.with_mesh_normals(mesh)
    q = evaluate_grasp(mesh, g.positions, g.normals, linf=g.n_contacts <= linf_max_contacts)
    return {
        "label": g.label,
        "contacts": g.to_json()["contacts"],
        "epsilon_l1": float(q.epsilon_l1),
        "epsilon_linf": None if q.epsilon_linf is None else float(q.epsilon_linf),
        "force_closure": bool(q.force_closure),
        "gripper": gripper,
    }


def prepare_demo(
    *, data: bytes, fmt: str, grasps: Sequence[Any], limits: MeshLimits, demo_samples: int,
    existing_contacts: Sequence[Sequence[Sequence[float]]] = (), with_descriptor: bool = True,
    linf_max_contacts: int = 6,
) -> dict[str, Any]:
    """Everything a demo row needs: mesh facts, grasp qualities, descriptor and features.

    ``existing_contacts`` are the contact positions of grasps already stored (when a grasp is
    added), so that the features' samples include every contact's vertex.
    """
    t0 = time.perf_counter()
    mesh = load_limited(data, fmt, limits)
    records = [grasp_record(mesh, g, where=f"grasps[{i}]", linf_max_contacts=linf_max_contacts)
               for i, g in enumerate(grasps)]
    positions = [c["position"] for r in records for c in r["contacts"]]
    for contacts in existing_contacts:
        positions.extend(contacts)
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return {
        "content_hash": mesh.content_hash,
        "n_vertices": mesh.n_vertices,
        "n_faces": mesh.n_faces,
        "watertight": bool(mesh.watertight),
        "grasps": records,
        "descriptor": descriptor_bytes(mesh) if with_descriptor else None,
        "descriptor_version": descriptor_version() if with_descriptor else None,
        "features": demo_features(mesh, pos, demo_samples),
        "feature_version": feature_version(demo_samples),
        "seconds": time.perf_counter() - t0,
    }


def refresh_features(*, data: bytes, fmt: str, contacts: Sequence[Sequence[float]],
                     limits: MeshLimits, demo_samples: int) -> dict[str, Any]:
    """Recompute a stored demo's descriptor and features (after a version change)."""
    mesh = load_limited(data, fmt, limits)
    pos = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
    return {
        "descriptor": descriptor_bytes(mesh), "descriptor_version": descriptor_version(),
        "features": demo_features(mesh, pos, demo_samples),
        "feature_version": feature_version(demo_samples),
    }


@dataclass(frozen=True)
class DescriptorQuery:
    """An uploaded mesh's descriptor (float32 bytes) and the mesh as it was cleaned.

    ``vertices`` (n, 3) and ``faces`` (m, 3) let a following adaptation skip parsing and
    cleaning the upload a second time.
    """

    descriptor: bytes
    content_hash: str
    vertices: np.ndarray
    faces: np.ndarray
    seconds: float


def query_descriptor(*, data: bytes, fmt: str, limits: MeshLimits) -> DescriptorQuery:
    """The descriptor of an uploaded mesh for a retrieval query."""
    t0 = time.perf_counter()
    mesh = load_limited(data, fmt, limits)
    vector = descriptor_bytes(mesh)
    return DescriptorQuery(descriptor=vector, content_hash=mesh.content_hash,
                           vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
                           seconds=time.perf_counter() - t0)


_MESHES: OrderedDict[str, Mesh] = OrderedDict()
MESH_CACHE_SIZE = 64
"""Demo meshes a worker keeps parsed (by content hash): candidates recur across requests."""


def _demo_mesh(content_hash: str, data: bytes, fmt: str, limits: MeshLimits) -> Mesh:
    mesh = _MESHES.get(content_hash)
    if mesh is None:
        mesh = load_limited(data, fmt, limits)
        _MESHES[content_hash] = mesh
        while len(_MESHES) > MESH_CACHE_SIZE:
            _MESHES.popitem(last=False)
    else:
        _MESHES.move_to_end(content_hash)
    return mesh


def pipeline_candidates(candidates: Sequence[StoredCandidate], limits: MeshLimits = LIMITS
                        ) -> list[Candidate]:
    """graspcore's candidates for stored ones: meshes parsed (cached), features unpacked."""
    built = []
    for c in candidates:
        d = c.demo
        mesh = _demo_mesh(d.content_hash, d.mesh, d.mesh_format, limits)
        grasps = [parse_grasp(g.to_json(), where=f"demo {d.demo_id} grasp") for g in d.grasps]
        grasps = [replace(p, approach=readonly(np.array(g.gripper["approach"], dtype=float)))
                  if g.gripper else p for p, g in zip(grasps, d.grasps, strict=True)]
        feats = features_from_bytes(d.features) if d.features else None
        built.append(Candidate(demo_id=d.demo_id, mesh=mesh, grasps=grasps,
                               distance=float(c.distance), features=feats, name=d.name))
    return built


def mesh_facts(*, data: bytes, fmt: str, limits: MeshLimits) -> dict[str, Any]:
    """Validate a mesh and return its content hash and counts."""
    mesh = load_limited(data, fmt, limits)
    return {"content_hash": mesh.content_hash, "n_vertices": mesh.n_vertices,
            "n_faces": mesh.n_faces, "watertight": bool(mesh.watertight)}


def quality(
    *, data: bytes, fmt: str, grasp: Any, limits: MeshLimits, friction: float, cone_edges: int,
    linf: bool | None, linf_max_contacts: int = 6,
) -> dict[str, Any]:
    """Ferrari-Canny quality of one grasp (grasp JSON) on an uploaded mesh."""
    mesh = load_limited(data, fmt, limits)
    g = parse_grasps(grasp, where="grasp")[0]
    g.check_on_surface(mesh)
    if linf is None:
        linf = g.n_contacts <= linf_max_contacts
    q = evaluate_grasp(mesh, g.positions, g.normals, friction=friction, cone_edges=cone_edges,
                       linf=linf)
    return {
        "epsilon_l1": float(q.epsilon_l1),
        "epsilon_linf": None if q.epsilon_linf is None else float(q.epsilon_linf),
        "force_closure": bool(q.force_closure),
        "good": bool(q.good),
        "reason": q.reason,
        "center_of_mass": q.center_of_mass.tolist(),
        "torque_scale": float(q.torque_scale),
        "friction": float(q.friction),
        "cone_edges": int(q.cone_edges),
        "contacts": [{"position": p.tolist(), "normal": n.tolist()}
                     for p, n in zip(q.positions, q.normals, strict=True)],
        "seconds": float(q.seconds),
    }


@dataclass(frozen=True)
class AdaptOutput:
    """What one adaptation computed: ``AdaptationResult.to_json()`` and its headline facts."""

    result: dict[str, Any]
    success: bool
    demo_id: Any
    load_seconds: float
    pipeline_seconds: float


def adapt(
    *, data: bytes, fmt: str, candidates: Sequence[StoredCandidate], request: AdaptRequest,
    limits: MeshLimits, demo_samples: int, cleaned: tuple[np.ndarray, np.ndarray] | None = None,
) -> AdaptOutput:
    """Run graspcore's pipeline on an uploaded mesh against stored candidate demos.

    ``cleaned``: the upload's (vertices, faces) as :func:`query_descriptor` returned them.
    """
    t0 = time.perf_counter()
    report("load", 0.0)
    if cleaned is not None:  # already validated and cleaned by load_mesh in query_descriptor
        new_mesh = Mesh(trimesh.Trimesh(vertices=cleaned[0], faces=cleaned[1], process=False))
    else:
        new_mesh = load_limited(data, fmt, limits)
    built = pipeline_candidates(candidates, limits)
    loaded = time.perf_counter()
    result = run_pipeline(new_mesh, built, request.params(demo_samples=demo_samples),
                          progress=report)
    done = time.perf_counter()
    return AdaptOutput(result=result.to_json(), success=bool(result.success),
                       demo_id=result.demo_id, load_seconds=loaded - t0,
                       pipeline_seconds=done - loaded)
