"""The CPU work the service hands to its worker processes (top-level functions, picklable input).

Everything here takes and returns plain data (bytes, dicts, numpy arrays) so that it crosses the
process boundary cheaply, and never touches the database.
"""

from __future__ import annotations

import hashlib
import io
import time
from collections import OrderedDict
from typing import Any

import numpy as np
import trimesh

from graspcore.grasp import parse_grasp, parse_grasps
from graspcore.mesh import Mesh
from graspcore.mesh_io import load_mesh
from graspcore.quality import evaluate_grasp


def _descriptor_module() -> Any:
    try:
        from graspcore import descriptor
    except ImportError:
        return None
    return descriptor


def _features_module() -> Any:
    try:
        from graspcore import features
    except ImportError:
        return None
    return features


def descriptor_version() -> str:
    """The descriptor version of the installed graspcore ("" when it has no descriptor)."""
    mod = _descriptor_module()
    return str(mod.DESCRIPTOR_VERSION) if mod is not None else ""


def feature_version(demo_samples: int) -> str:
    """The feature-cache key: graspcore's FEATURE_VERSION plus the sampling the service uses."""
    mod = _features_module()
    if mod is None:
        return ""
    key = hashlib.sha256(f"{mod.FeatureParams().key()};samples={demo_samples}".encode())
    return f"{mod.FEATURE_VERSION}:{key.hexdigest()[:16]}"


def features_to_bytes(features: Any) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **features.to_arrays())
    return buf.getvalue()


def features_from_bytes(data: bytes) -> Any:
    mod = _features_module()
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return mod.MeshFeatures.from_arrays({k: z[k] for k in z.files})


def descriptor_bytes(mesh: Mesh) -> bytes | None:
    mod = _descriptor_module()
    if mod is None:
        return None
    return np.ascontiguousarray(mod.compute_descriptor(mesh).vector, dtype="<f4").tobytes()


def _demo_features(mesh: Mesh, positions: np.ndarray, demo_samples: int) -> bytes | None:
    mod = _features_module()
    if mod is None:
        return None
    include = np.unique(mesh.nearest_vertices(positions)) if len(positions) else None
    n = min(demo_samples, mesh.n_vertices)  # a coarse mesh has fewer vertices than samples
    if include is not None and len(include) > n:
        include = include[:n]
    feats = mod.compute_features(mesh, n, include_vertices=include, seed=0)
    return features_to_bytes(feats)


def grasp_record(mesh: Mesh, grasp_json: Any, *, where: str, linf_max_contacts: int = 6
                 ) -> dict[str, Any]:
    """Validate one grasp on ``mesh`` and compute its qualities (the stored grasp row)."""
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
    }


def prepare_demo(
    data: bytes, fmt: str, grasps: list[Any], limits: dict[str, int], demo_samples: int,
    existing_contacts: list[list[list[float]]] | None = None, with_descriptor: bool = True,
    linf_max_contacts: int = 6,
) -> dict[str, Any]:
    """Everything a demo row needs: mesh facts, grasp qualities, descriptor and features.

    ``existing_contacts`` are the contact positions of grasps already stored (when a grasp is
    added), so that the features' samples include every contact's vertex.
    """
    t0 = time.perf_counter()
    mesh = load_mesh(data, fmt, **limits)
    records = [grasp_record(mesh, g, where=f"grasps[{i}]", linf_max_contacts=linf_max_contacts)
               for i, g in enumerate(grasps)]
    positions = [c["position"] for r in records for c in r["contacts"]]
    for contacts in existing_contacts or []:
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
        "features": _demo_features(mesh, pos, demo_samples),
        "feature_version": feature_version(demo_samples),
        "seconds": time.perf_counter() - t0,
    }


def refresh_features(data: bytes, fmt: str, contacts: list[list[float]], limits: dict[str, int],
                     demo_samples: int) -> dict[str, Any]:
    """Recompute a stored demo's descriptor and features (after a version change)."""
    mesh = load_mesh(data, fmt, **limits)
    pos = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
    return {
        "descriptor": descriptor_bytes(mesh), "descriptor_version": descriptor_version(),
        "features": _demo_features(mesh, pos, demo_samples),
        "feature_version": feature_version(demo_samples),
    }


def query_descriptor(data: bytes, fmt: str, limits: dict[str, int]) -> dict[str, Any]:
    """The descriptor of an uploaded mesh (float32 bytes) for a retrieval query.

    Also returns the cleaned ``vertices`` (n, 3) and ``faces`` (m, 3), so that a following
    adaptation task need not parse and clean the upload a second time.
    """
    t0 = time.perf_counter()
    mesh = load_mesh(data, fmt, **limits)
    vector = descriptor_bytes(mesh)
    return {"descriptor": vector, "content_hash": mesh.content_hash,
            "vertices": np.asarray(mesh.vertices), "faces": np.asarray(mesh.faces),
            "seconds": time.perf_counter() - t0}


_MESHES: OrderedDict[str, Mesh] = OrderedDict()
MESH_CACHE_SIZE = 64
"""Demo meshes a worker keeps parsed (by content hash): candidates recur across requests."""


def _demo_mesh(content_hash: str, data: bytes, fmt: str, limits: dict[str, int]) -> Mesh:
    mesh = _MESHES.get(content_hash)
    if mesh is None:
        mesh = load_mesh(data, fmt, **limits)
        _MESHES[content_hash] = mesh
        while len(_MESHES) > MESH_CACHE_SIZE:
            _MESHES.popitem(last=False)
    else:
        _MESHES.move_to_end(content_hash)
    return mesh


def mesh_facts(data: bytes, fmt: str, limits: dict[str, int]) -> dict[str, Any]:
    """Validate a mesh and return its content hash and counts."""
    mesh = load_mesh(data, fmt, **limits)
    return {"content_hash": mesh.content_hash, "n_vertices": mesh.n_vertices,
            "n_faces": mesh.n_faces, "watertight": bool(mesh.watertight)}


def quality(
    data: bytes, fmt: str, grasp_json: Any, limits: dict[str, int], friction: float,
    cone_edges: int, linf: bool | None, linf_max_contacts: int = 6,
) -> dict[str, Any]:
    """Ferrari-Canny quality of one grasp on an uploaded mesh."""
    mesh = load_mesh(data, fmt, **limits)
    g = parse_grasps(grasp_json, where="grasp")[0]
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


def adapt(
    data: bytes, fmt: str, candidates: list[dict[str, Any]], params: dict[str, Any],
    limits: dict[str, int], demo_samples: int, cleaned: tuple[Any, Any] | None = None,
) -> dict[str, Any]:
    """Run graspcore's pipeline on an uploaded mesh against candidate demos (plain data in/out).

    ``candidates`` rows: demo_id, name, distance, content_hash, mesh (bytes), mesh_format,
    grasps (grasp JSON list), features (npz bytes or None when the cache is stale).
    ``cleaned``: the upload's (vertices, faces) as :func:`query_descriptor` returned them.
    """
    from graspcore.pipeline import AdaptParams, Candidate
    from graspcore.pipeline import adapt as run_pipeline
    from service.workers import report

    t0 = time.perf_counter()
    report("load", 0.0)
    if cleaned is not None:  # already validated and cleaned by load_mesh in query_descriptor
        new_mesh = Mesh(trimesh.Trimesh(vertices=cleaned[0], faces=cleaned[1], process=False))
    else:
        new_mesh = load_mesh(data, fmt, **limits)
    built = []
    for c in candidates:
        mesh = _demo_mesh(c["content_hash"], c["mesh"], c["mesh_format"], limits)
        grasps = [parse_grasp(g, where=f"demo {c['demo_id']} grasp") for g in c["grasps"]]
        feats = features_from_bytes(c["features"]) if c.get("features") else None
        built.append(Candidate(demo_id=c["demo_id"], mesh=mesh, grasps=grasps,
                               distance=float(c["distance"]), features=feats, name=c["name"]))
    fields = set(AdaptParams.__dataclass_fields__)
    chosen = {k: v for k, v in params.items() if k in fields and v is not None}
    chosen.setdefault("demo_samples", demo_samples)
    loaded = time.perf_counter()
    result = run_pipeline(new_mesh, built, AdaptParams(**chosen), progress=report)
    done = time.perf_counter()
    return {"result": result.to_json(), "success": bool(result.success),
            "demo_id": result.demo_id, "load_seconds": loaded - t0,
            "pipeline_seconds": done - loaded}
