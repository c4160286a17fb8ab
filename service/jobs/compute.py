"""The CPU work the service hands to its worker processes (top-level functions, keyword-only).

Everything here takes and returns plain data (bytes, frozen records, numpy arrays) so that it
crosses the process boundary cheaply, and never touches the database. Mesh intake limits are
graspcore's typed :class:`~graspcore.constants.MeshLimits`.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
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
from graspcore.pipeline import Candidate, Observed
from graspcore.pipeline import adapt as run_pipeline
from graspcore.quality import evaluate_grasp
from graspcore.rerank import RetrievalFeatures
from graspcore.rerank import compute_features as compute_retrieval_features
from graspcore.typed import readonly
from graspcore.units import apply_units
from service.catalog.features import (
    demo_features,
    descriptor_bytes,
    descriptor_version,
    feature_version,
    features_from_bytes,
    retrieval_bytes,
    retrieval_version,
)
from service.catalog.records import StoredCandidate
from service.jobs.progress import report
from service.jobs.requests import AdaptRequest, SimulateRequest
from service.jobs.uploads import CLOUD_FORMAT, LoadedUpload, annotate_result, load_upload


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
    stats, sil = retrieval_bytes(mesh) if with_descriptor else (None, None)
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
        "retrieval_stats": stats, "silhouettes": sil,
        "retrieval_version": retrieval_version() if with_descriptor else None,
        "seconds": time.perf_counter() - t0,
    }


def refresh_features(*, data: bytes, fmt: str, contacts: Sequence[Sequence[float]],
                     limits: MeshLimits, demo_samples: int, retrieval_only: bool = False
                     ) -> dict[str, Any]:
    """Recompute a stored demo's descriptor, features and retrieval features (after a version
    change); only the retrieval features when ``retrieval_only``."""
    mesh = load_limited(data, fmt, limits)
    stats, sil = retrieval_bytes(mesh)
    out: dict[str, Any] = {"retrieval_stats": stats, "silhouettes": sil,
                           "retrieval_version": retrieval_version()}
    if retrieval_only:
        return out
    pos = np.asarray(contacts, dtype=np.float64).reshape(-1, 3)
    return {
        "descriptor": descriptor_bytes(mesh), "descriptor_version": descriptor_version(),
        "features": demo_features(mesh, pos, demo_samples),
        "feature_version": feature_version(demo_samples), **out,
    }


@dataclass(frozen=True, eq=False)
class Reconstructed:
    """What an adaptation needs of a reconstructed cloud upload beside the surface itself:
    the observed surface (:class:`graspcore.pipeline.Observed`, per vertex of the
    reconstruction) and the reconstruction's summary for the result."""

    observed: Observed
    summary: dict[str, Any]
    loaded: LoadedUpload
    """The upload as read (its observed points, completion), for :func:`uploads.
    annotate_result`."""

    @classmethod
    def of(cls, loaded: LoadedUpload) -> Reconstructed | None:
        observed = loaded.observed()
        if loaded.reconstruction is None or loaded.cloud is None or observed is None:
            return None
        return cls(observed, {**loaded.reconstruction.to_json(), "points": len(loaded.cloud)},
                   loaded)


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
    features: RetrievalFeatures | None = None
    """The combined ranking's features of the upload (SH, statistics, silhouettes)."""
    units: dict[str, Any] | None = None
    reconstructed: Reconstructed | None = None
    """A cloud upload: its observed surface, so that the adaptation need not reconstruct it
    again (``vertices``/``faces`` are the reconstruction's)."""


def query_descriptor(*, data: bytes, fmt: str, limits: MeshLimits, units: str | None = None,
                     with_features: bool = True) -> DescriptorQuery:
    """The descriptor of an uploaded mesh for a retrieval query, with its retrieval features
    (:func:`graspcore.rerank.compute_features`, ~90 ms more) unless ``with_features`` is
    false.

    ``units`` (:func:`graspcore.units.apply_units`): the descriptor and features are computed on
    the mesh in metres (an implausible size raises ``MeshError("implausible_size")``);
    ``vertices`` stay in the upload's own units (the pipeline converts them again, identically).
    """
    t0 = time.perf_counter()
    loaded = load_upload(data, fmt, limits)
    mesh = loaded.mesh  # a cloud: the reconstructed surface
    read = None
    metric = mesh
    if units is not None:
        metric, unit_result = apply_units(mesh, units)
        read = unit_result.to_json()
    vector = descriptor_bytes(metric)
    feats = (compute_retrieval_features(metric, descriptor=np.frombuffer(vector, dtype="<f4"))
             if with_features else None)
    return DescriptorQuery(descriptor=vector, content_hash=mesh.content_hash,
                           vertices=np.asarray(mesh.vertices), faces=np.asarray(mesh.faces),
                           seconds=time.perf_counter() - t0, features=feats, units=read,
                           reconstructed=Reconstructed.of(loaded))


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
    """Validate an upload (a mesh, or a point-cloud bundle: its reconstruction) and return its
    content hash and counts."""
    mesh = load_upload(data, fmt, limits).mesh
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


def surface(*, data: bytes, fmt: str, limits: MeshLimits, spacing: float, max_faces: int
            ) -> dict[str, Any]:
    """A mesh for picking contacts in the browser: the upload's surface, in its own frame.

    Long edges are split (midpoint subdivision of the flat triangles, so every vertex lies on
    the uploaded surface) until no edge is longer than ``spacing * rho`` or the next split would
    pass ``max_faces`` faces; a mesh that already has ``max_faces`` faces is served as it is.
    A vertex of this mesh is then a valid contact position, with its outward normal
    (:attr:`graspcore.mesh.Mesh.vertex_normals` of the served mesh: the face normal inside an
    original face). plotly picks vertices, so the spacing is the snapping resolution.

    Returns plain data: ``vertices`` (n, 3), ``faces`` (m, 3), ``normals`` (n, 3) as lists, the
    ``center_of_mass`` and ``rho`` used by the quality, the achieved ``spacing`` (m, the longest
    served edge) and the uploaded ``n_vertices`` / ``n_faces``.
    """
    mesh = load_limited(data, fmt, limits)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    target = spacing * mesh.rho
    while len(f) < max_faces:
        lengths = _longest_edges(v, f)
        split = np.flatnonzero(lengths > target)
        if len(split) == 0:
            break
        if len(f) + 3 * len(split) > max_faces:  # split the longest that still fit
            keep = (max_faces - len(f)) // 3
            if keep < 1:
                break
            split = split[np.argsort(-lengths[split], kind="stable")[:keep]]
        v, f = trimesh.remesh.subdivide(v, f, face_index=split)
    served = Mesh(trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False))
    return {
        "vertices": served.vertices.tolist(),
        "faces": served.faces.tolist(),
        "normals": np.round(served.vertex_normals, 7).tolist(),
        "center_of_mass": mesh.center_of_mass.tolist(),
        "rho": float(mesh.rho),
        "spacing": float(_longest_edges(v, f).max()),
        "n_vertices": mesh.n_vertices,
        "n_faces": mesh.n_faces,
    }


def _longest_edges(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(m,) the longest edge of each face."""
    tri = v[f]
    return np.asarray(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1))


@dataclass(frozen=True)
class AdaptOutput:
    """What one adaptation computed: ``AdaptationResult.to_json()`` and its headline facts."""

    result: dict[str, Any]
    success: bool
    demo_id: Any
    load_seconds: float
    pipeline_seconds: float
    decomposition: NewDecomposition | None = None
    """With ``simulate_rank``: the upload's decomposition when this job computed it (for the
    catalog to store; None when it was read from the catalog, not needed, or a fallback)."""


def adapt(
    *, data: bytes, fmt: str, candidates: Sequence[StoredCandidate], request: AdaptRequest,
    limits: MeshLimits, demo_samples: int, cleaned: tuple[np.ndarray, np.ndarray] | None = None,
    reconstructed: Reconstructed | None = None, sim_method: str = "coacd",
    sim_decomposition_timeout: float = 60.0,
    stored_decomposition: tuple[str, bytes] | None = None,
) -> AdaptOutput:
    """Run graspcore's pipeline on an uploaded mesh against stored candidate demos.

    ``cleaned``: the upload's (vertices, faces) as :func:`query_descriptor` returned them;
    for a cloud upload, with its ``reconstructed`` observed surface (both from the query:
    the cloud is not reconstructed a second time). With ``request.simulate_rank`` the
    searched mesh is simulated with ``sim_method`` collision geometry (CoACD bounded by
    ``sim_decomposition_timeout``, then its single hull, as ``POST /simulate``): the upload's
    decomposition, keyed by its content hash as ``POST /simulate`` keys it, is
    ``stored_decomposition`` (``(content hash, parts blob)`` from the catalog) when that hash
    is the upload's, else computed here (only once a grasp is simulated) and returned for the
    catalog to store; the pipeline carries it into its upright frame.
    """
    t0 = time.perf_counter()
    report("load", 0.0)
    if fmt == CLOUD_FORMAT and (cleaned is None or reconstructed is None):
        loaded_upload = load_upload(data, fmt, limits)  # the mask comes with the surface
        new_mesh = loaded_upload.mesh
        reconstructed = Reconstructed.of(loaded_upload)
    elif cleaned is not None:  # already validated and cleaned by load_mesh in query_descriptor
        new_mesh = Mesh(trimesh.Trimesh(vertices=cleaned[0], faces=cleaned[1], process=False))
    else:
        new_mesh = load_limited(data, fmt, limits)
    if fmt != CLOUD_FORMAT:
        reconstructed = None
    built = pipeline_candidates(candidates, limits)
    loaded = time.perf_counter()
    observed = None if reconstructed is None else reconstructed.observed
    given_decomposition: Callable[[], Any] | None = None
    computed: list[NewDecomposition] = []
    if request.simulate_rank:
        given_decomposition = _upload_decomposition(new_mesh, sim_method,
                                                    sim_decomposition_timeout,
                                                    stored_decomposition, computed)

    result = run_pipeline(new_mesh, built,
                          request.params(demo_samples=demo_samples, simulate_geometry=sim_method),
                          progress=report, observed=observed,
                          simulation_decomposition=given_decomposition)
    done = time.perf_counter()
    out = result.to_json()
    if reconstructed is not None:
        out["reconstruction"] = dict(reconstructed.summary)
        annotate_result(out, reconstructed.loaded)
    return AdaptOutput(result=out, success=bool(result.success),
                       demo_id=result.demo_id, load_seconds=loaded - t0,
                       pipeline_seconds=done - loaded,
                       decomposition=computed[0] if computed else None)


def _upload_decomposition(mesh: Mesh, method: str, time_limit: float,
                          stored: tuple[str, bytes] | None, computed: list[NewDecomposition]
                          ) -> Callable[[], Any]:
    """The decomposition of the upload for ``simulate_rank`` (called once a grasp is
    simulated): the catalog's blob when it is this mesh's, else computed, and then appended to
    ``computed`` when it may be stored (CoACD's parts or a requested hull, not a fallback)."""
    from graspcore.simulation import decompose, decomposition_bytes, decomposition_from_bytes

    params = decomposition_params(time_limit)
    key = decomposition_key(method, time_limit)

    def get() -> Any:
        if stored is not None and stored[0] == mesh.content_hash:
            return decomposition_from_bytes(stored[1], mesh_hash=mesh.content_hash,
                                            params_key=key)
        d = decompose(mesh, params, method=method)
        if d.reason in ("ok", "requested"):
            computed.append(NewDecomposition(
                mesh_hash=d.mesh_hash, params_key=key, method=d.method, n_parts=d.n_parts,
                single_hull=d.single_hull, parts=decomposition_bytes(d), seconds=d.seconds))
        return d

    return get


# -- simulation (issue #16) -----------------------------------------------------------------------
def decomposition_params(time_limit: float) -> Any:
    """graspcore's default decomposition parameters with the service's time bound."""
    from graspcore.simulation import DecompositionParams

    return DecompositionParams(time_limit=float(time_limit))


def decomposition_key(method: str, time_limit: float) -> str:
    """The stored decomposition's parameter key (``"hull"`` for the single convex hull)."""
    return decomposition_params(time_limit).key() if method == "coacd" else "hull"


@dataclass(frozen=True)
class NewDecomposition:
    """A decomposition a simulation job computed, for the catalog to store."""

    mesh_hash: str
    params_key: str
    method: str
    n_parts: int
    single_hull: bool
    parts: bytes
    seconds: float


@dataclass(frozen=True)
class SimulateOutput:
    """What one simulation job computed: its stored result JSON and headline facts."""

    result: dict[str, Any]
    success: bool
    """The grasp held in at least half of the trials."""
    content_hash: str
    filmstrip_png: bytes | None
    decomposition: NewDecomposition | None
    """Set when the decomposition was computed here and may be stored (not a fallback)."""


def simulate(*, data: bytes, fmt: str, request: SimulateRequest, limits: MeshLimits,
             method: str, decomposition_timeout: float, stored: bytes | None = None
             ) -> SimulateOutput:
    """Run :func:`graspcore.simulation.run.simulate` on an uploaded mesh, reporting progress
    ``"trial i of N"``; ``stored`` is the decomposition blob the catalog holds for this mesh."""
    from graspcore.simulation import decomposition_bytes, decomposition_from_bytes
    from graspcore.simulation.run import simulate as run

    report("load", 0.0)
    mesh = load_limited(data, fmt, limits)
    params = decomposition_params(decomposition_timeout)
    key = params.key() if method == "coacd" else "hull"
    known = None if stored is None else decomposition_from_bytes(
        stored, mesh_hash=mesh.content_hash, params_key=key)
    report("decompose", 0.0)

    def progress(done: int, total: int) -> None:
        report(f"trial {done} of {total}", done / total)

    sim = run(mesh, request.grasp, request.gripper, trials=request.trials, seed=request.seed,
              density=request.density, decomposition=known, params=params, method=method,
              filmstrip_png=request.filmstrip, progress=progress)
    d = sim.object.decomposition
    new = None
    if not d.from_cache and d.reason in ("ok", "requested"):
        new = NewDecomposition(mesh_hash=d.mesh_hash, params_key=key, method=d.method,
                               n_parts=d.n_parts, single_hull=d.single_hull,
                               parts=decomposition_bytes(d), seconds=d.seconds)
    result = sim.to_json()
    if request.filmstrip and sim.result.filmstrip_png is None:
        result["filmstrip_status"] = next(
            (n for n in sim.result.notes if n.startswith("rendering unavailable")),
            "rendering unavailable")
    return SimulateOutput(result=result, success=2 * sim.result.successes >= sim.result.n_trials,
                          content_hash=mesh.content_hash, filmstrip_png=sim.result.filmstrip_png,
                          decomposition=new)


def adapted_gripper_grasp(result: dict[str, Any]) -> dict[str, Any] | str:
    """The gripper grasp JSON of an adaptation result in the upload's frame (what
    :func:`simulate` takes on the uploaded mesh), or why there is none to simulate."""
    g = result.get("gripper")
    if not result.get("success") or not g:
        return "no valid gripper grasp (the adaptation failed or had no gripper)"
    if not g.get("valid") or g.get("kind") != "parallel_jaw":
        return f"the gripper grasp is not a valid parallel-jaw configuration ({g.get('kind')})"
    up = g.get("upload") or {}
    return {"model": g["model"], "pose": up.get("pose", g["pose"]), "width": g["width"],
            "pre_grasp": up.get("pre_grasp", g.get("pre_grasp")),
            "pre_grasp_width": g.get("pre_grasp_width"), "epsilon": g.get("epsilon", 0.0)}


def gripper_models() -> list[dict[str, Any]]:
    """The built-in gripper models (:data:`graspcore.grippers.GRIPPERS`) and their sizes."""
    from graspcore.grippers import GRIPPERS, ParallelJawGripper

    out = []
    for name, g in GRIPPERS.items():
        if isinstance(g, ParallelJawGripper):
            out.append({"name": name, "kind": g.kind, "stroke": [g.stroke_min, g.stroke_max],
                        "pad_contacts": 2})
        else:
            out.append({"name": name, "kind": g.kind, "stroke": None, "pad_contacts": 3})
    return out


def solve_gripper(*, data: bytes, fmt: str, grasp: Any, limits: MeshLimits,
                  gripper: str | None, mjcf: bytes | None,
                  approach: Sequence[float] | None) -> dict[str, Any]:
    """A gripper configuration for one contact grasp on an uploaded mesh (``POST
    /grasps/solve``): a built-in model by name, or the user's MJCF gripper
    (:mod:`graspcore.grippers.mjcf`). The mesh is taken as it is (no upright transform), so the
    result's object and upload frames coincide."""
    from graspcore.grippers import get_gripper
    from graspcore.grippers.mjcf import load_mjcf_gripper
    from graspcore.grippers.solve import solve
    from graspcore.pipeline import gripper_json

    if (gripper is None) == (mjcf is None):
        raise GraspSpecError("give exactly one of gripper (a built-in model) and gripper_mjcf",
                             reason="unsupported_gripper")
    derived = load_mjcf_gripper(mjcf) if mjcf is not None else None
    model = derived.gripper if derived is not None else get_gripper(str(gripper))
    if isinstance(grasp, dict) and grasp.get("gripper") is not None:
        raise GraspSpecError("grasp: give a contact grasp (contacts); a gripper grasp is "
                             "already a configuration")
    mesh = load_limited(data, fmt, limits)
    g = parse_grasp(grasp, where="grasp")
    g.check_on_surface(mesh)
    result = solve(model, mesh, g, approach_hint=None if approach is None
                   else np.asarray(approach, dtype=np.float64))
    return {"gripper": gripper_json(result, np.eye(4)),
            "model": derived.to_json() if derived is not None else None,
            "boxes": gripper_boxes(model, result),
            "seconds": float(result.diagnostics.get("seconds", 0.0))}


def gripper_boxes(gripper: Any, result: Any) -> list[dict[str, Any]]:
    """The collision boxes of a solved configuration to draw (the authoring page): closed at
    the pose with the grasp's opening (or joints), and opened at the pre-grasp, as the 8
    corners of each box (:meth:`graspcore.grippers.frames.Box.corners` order) in the mesh's
    frame; none without a pose."""
    from graspcore.grippers import ParallelJawGripper

    boxes: list[dict[str, Any]] = []
    for state, pose, opening in (("closed", result.pose, result.width),
                                 ("pre_grasp", result.pre_grasp, result.pre_grasp_width)):
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            continue
        if isinstance(gripper, ParallelJawGripper):
            if opening is None or not np.isfinite(opening):
                continue
            parts = gripper.boxes(float(opening), pose)
        else:
            joints = result.joints
            if joints is None or not np.isfinite(joints).all():
                continue
            parts = gripper.boxes(np.asarray(joints, dtype=np.float64), pose)
        boxes += [{"name": b.name, "state": state, "corners": b.corners().tolist()}
                  for b in parts]
    return boxes
