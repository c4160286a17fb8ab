"""The one adaptation runner, used alike by the in-process pool and by Celery workers.

:func:`run_adaptation` runs a claimed job to its end, synchronously, in the calling thread:
rank the stored demos (or take the one asked for), load the candidates from the catalog, run the
pipeline through ``call`` (the worker pool from an API process, a time-limited call in this
process from a Celery worker), and write the outcome into the job row. Every exception becomes
a status and a stored problem in one place, :func:`outcome_of`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from graspcore.constants import MeshLimits
from graspcore.errors import GraspError
from service.catalog import demos as catalog
from service.catalog import simulation as sim_catalog
from service.catalog.index import VectorIndex
from service.catalog.records import Ranked
from service.catalog.retrieval import Retrieval, RetrievalTable, assess_demo, retrieve
from service.jobs import compute, store
from service.jobs.requests import AdaptRequest, SimulateRequest
from service.jobs.status import JobStatus
from service.problems import Problem, from_grasp_error
from service.settings import Settings
from service.storage.db import Database

log = logging.getLogger("graspdb.service")


class Call(Protocol):
    """``call(fn, timeout=..., job=..., **kwargs)``: run one :mod:`service.jobs.compute` function
    within ``timeout`` seconds; a time-out raises the 504 ``timeout`` problem."""

    def __call__(self, fn: Callable[..., Any], /, *, timeout: float, job: str | None = None,
                 **kwargs: Any) -> Any: ...


class StageMetrics(Protocol):
    def observe_stages(self, seconds: dict[str, Any] | None) -> None: ...


@dataclass(frozen=True)
class Outcome:
    """How a job ended: its status, the problem when it is an error, whether it was written."""

    status: JobStatus
    problem: Problem | None = None
    written: bool = True


def outcome_of(exc: BaseException, job_id: str, *, timeout_errors: tuple[type[BaseException], ...]
               = ()) -> tuple[JobStatus, Problem]:
    """The status and the stored problem for the exception a job ended with."""
    if isinstance(exc, Problem):
        problem = exc
    elif isinstance(exc, GraspError):
        problem = from_grasp_error(exc)
    elif isinstance(exc, MemoryError):  # a Celery worker's own limit (the pool maps its own)
        problem = Problem("memory-limit", "the computation needed more memory than the worker "
                          "limit (GRASPDB_WORKER_MEMORY); try a smaller mesh")
    elif timeout_errors and isinstance(exc, timeout_errors):
        problem = Problem("timeout", "the computation took longer than its time limit")
    else:
        log.error("adaptation %s failed", job_id, exc_info=exc)
        problem = Problem("internal", "the adaptation failed unexpectedly; it was logged")
    problem.instance = f"/adaptations/{job_id}"
    problem.headers.setdefault("Location", problem.instance)
    return (JobStatus.TIMEOUT if problem.kind == "timeout" else JobStatus.ERROR), problem


def run_adaptation(
    *, job_id: str, data: bytes, fmt: str, request: AdaptRequest, settings: Settings,
    db: Database, index: Callable[[], VectorIndex], limits: MeshLimits, call: Call,
    attempt: int | None = None, metrics: StageMetrics | None = None,
    timeout_errors: tuple[type[BaseException], ...] = (),
    retrieval: Callable[[], RetrievalTable] | None = None,
) -> Outcome:
    """Run one claimed adaptation job and store its outcome (see the module docstring).

    ``index`` gives the descriptor index and ``retrieval`` the retrieval table (called only
    when the request ranks demos or asks ``require_similar``; default: loaded from ``db``);
    ``attempt`` fences a Celery delivery's writes (:func:`service.jobs.store.finish`).
    """
    t0 = time.perf_counter()
    table = retrieval or (lambda: RetrievalTable.load(db))
    try:
        cleaned, found, reconstructed = None, None, None
        if request.demo_id is not None:
            ranked = [Ranked(request.demo_id)]
            if request.require_similar:  # is the demo asked for like the upload?
                q = call(compute.query_descriptor, timeout=settings.cpu_timeout, job=job_id,
                         data=data, fmt=fmt, limits=limits)
                assert q.features is not None
                found = Retrieval(settings.retrieval, [], assess_demo(
                    table(), q.features, request.demo_id, settings.novelty_alpha))
                cleaned, reconstructed = (q.vertices, q.faces), q.reconstructed
        else:
            q = call(compute.query_descriptor, timeout=settings.cpu_timeout, job=job_id,
                     data=data, fmt=fmt, limits=limits, units=request.units)
            found = retrieve(db, index(), table(), descriptor=q.descriptor, features=q.features,
                             k=request.k, category=request.category, mode=settings.retrieval,
                             prefilter=settings.retrieval_prefilter,
                             alpha=settings.novelty_alpha)
            ranked = [Ranked(c.demo_id, c.distance) for c in found.candidates]
            cleaned, reconstructed = (q.vertices, q.faces), q.reconstructed
        if (request.require_similar and found is not None and found.novelty is not None
                and found.novelty.novel):
            result = no_similar_result(found, seconds=time.perf_counter() - t0)
            written = store.finish(db, job_id, status=JobStatus.FAILED, attempt=attempt,
                                   success=False, result=result,
                                   seconds=time.perf_counter() - t0)
            return Outcome(JobStatus.FAILED, None, written)
        candidates = catalog.load_candidates(db, ranked, demo_samples=settings.demo_samples)
        if not candidates and request.demo_id is not None:  # it existed when the job was made
            raise Problem("demo-deleted", f"demo {request.demo_id} was deleted after this "
                          "adaptation was accepted and before it could be used; nothing was "
                          "adapted (store the demo again and retry)")
        if not candidates:
            raise Problem("no-demos", request.no_demos_detail())
        stored = None if not request.simulate_rank else _stored_upload_decomposition(
            job_id=job_id, data=data, fmt=fmt, cleaned=cleaned, settings=settings, db=db,
            limits=limits, call=call)
        out: compute.AdaptOutput = call(
            compute.adapt, timeout=settings.adapt_call_timeout(request.simulate_rank),
            job=job_id, data=data, fmt=fmt,
            candidates=candidates, request=request, limits=limits,
            demo_samples=settings.demo_samples, cleaned=cleaned, reconstructed=reconstructed,
            sim_method=settings.sim_decomposition,
            sim_decomposition_timeout=settings.sim_decomposition_timeout,
            stored_decomposition=stored)
        if out.decomposition is not None:  # computed in the job: stored for the next one
            d = out.decomposition
            sim_catalog.store_decomposition(
                db, mesh_hash=d.mesh_hash, params_key=d.params_key, method=d.method,
                n_parts=d.n_parts, single_hull=d.single_hull, parts=d.parts, seconds=d.seconds)
        # after the gripper judge: trials of the chosen configuration (null when simulate=0)
        simulation, film = (None, None) if request.simulate <= 0 else _simulate_adapted(
            job_id=job_id, data=data, fmt=fmt, result=out.result, request=request,
            settings=settings, db=db, limits=limits, call=call)
        result = {**out.result, "simulation": simulation}
    except Exception as exc:  # noqa: BLE001  (one mapping of every failure to a status)
        status, problem = outcome_of(exc, job_id, timeout_errors=timeout_errors)
        written = store.finish(db, job_id, status=status, attempt=attempt, success=False,
                               error=problem.to_dict(), seconds=time.perf_counter() - t0)
        return Outcome(status, problem, written)
    if metrics is not None:
        metrics.observe_stages(out.result.get("seconds"))
    status = JobStatus.SUCCEEDED if out.success else JobStatus.FAILED
    chosen = next((c.demo for c in candidates if c.demo.demo_id == out.demo_id), None)
    used = chosen if out.success else None
    # the version of the chosen demo, in the result itself: a later delete (demo_id NULL in
    # the row) or a new demo can never relabel what this result was adapted from
    result["demo"] = None if chosen is None else demo_version(chosen)
    written = store.finish(db, job_id, status=status, attempt=attempt, success=out.success,
                           demo_id=used.demo_id if used else None,
                           demo_hash=used.content_hash if used else None,
                           demo_name=used.name if used else None,
                           result=with_retrieval(result, found), filmstrip_png=film,
                           seconds=time.perf_counter() - t0)
    return Outcome(status, None, written)


def demo_version(demo: Any) -> dict[str, Any]:
    """``result.demo``: which demo, in which version, an adaptation used (ids are never
    reused, and the content hash names the mesh it was adapted from)."""
    return {"id": demo.demo_id, "content_hash": demo.content_hash, "name": demo.name,
            "category": demo.category}


def with_retrieval(result: dict[str, Any], found: Retrieval | None) -> dict[str, Any]:
    """The pipeline's result with the ranking that chose its candidates: ``outcome``,
    ``retrieval``, ``candidates``, ``novelty``, and each attempt's ranking scores."""
    out = {**result, "outcome": "success" if result.get("success") else "failed"}
    if found is None:
        return out
    out.update(found.to_json())
    scores = {c.demo_id: c for c in found.candidates}
    attempts = []
    for a in result.get("attempts", []):
        c = scores.get(a.get("demo_id"))
        attempts.append(a if c is None else {
            **a, "score": c.score, "stage1_score": c.stage1_score,
            "stage2_score": c.stage2_score, "terms": c.terms})
    out["attempts"] = attempts
    return out


def no_similar_result(found: Retrieval, *, seconds: float) -> dict[str, Any]:
    """The stored result of a ``require_similar`` job whose upload is novel: nothing adapted,
    ``outcome: "no_similar_demo"``, with the candidates and the novelty."""
    return {"success": False, "outcome": "no_similar_demo", "demo_id": None,
            "epsilon_l1": None, "grasp": None, "grasps": [], "attempts": [],
            "seconds": {"retrieve": seconds, "total": seconds},
            "upright_transform": np.eye(4).tolist(), "correspondence": None,
            "refined_vertices": 0, **found.to_json()}


def _simulate_adapted(*, job_id: str, data: bytes, fmt: str, result: dict[str, Any],
                      request: AdaptRequest, settings: Settings, db: Database,
                      limits: MeshLimits, call: Call) -> tuple[dict[str, Any], bytes | None]:
    """POST /adapt simulate=N: MuJoCo trials of the chosen gripper grasp on the upload (within
    ``cpu_timeout``), or why they did not run; the adaptation's own outcome is kept either way.

    Returns the result's ``simulation`` member and the filmstrip PNG of trial 0 (None when
    rendering is unavailable: ``filmstrip_status`` says why), which the adaptation's row keeps
    for its views (``GET /adaptations/{id}/filmstrip.png`` and the HTML view)."""
    grasp = compute.adapted_gripper_grasp(result)
    if isinstance(grasp, str):
        return {"skipped": grasp}, None
    sim = SimulateRequest(grasp=grasp, gripper=str(grasp["model"]), trials=request.simulate,
                          seed=request.seed, filmstrip=True)
    try:
        out = _simulated(job_id, data, fmt, sim, settings, db, limits, call,
                         timeout=settings.cpu_timeout)
    except (Problem, GraspError) as exc:
        problem = exc if isinstance(exc, Problem) else from_grasp_error(exc)
        return {"skipped": "the simulation stopped with an error",
                "error": problem.to_dict()}, None
    return out.result, out.filmstrip_png


def _stored_upload_decomposition(*, job_id: str, data: bytes, fmt: str,
                                 cleaned: tuple[np.ndarray, np.ndarray] | None,
                                 settings: Settings, db: Database, limits: MeshLimits,
                                 call: Call) -> tuple[str, bytes] | None:
    """``simulate_rank``: the catalog's decomposition of the upload, ``(content hash, blob)``,
    keyed as ``POST /simulate`` keys it (the mesh's content hash and the parameter key), or
    None. The hash is that of the mesh :func:`compute.adapt` builds: from the query's cleaned
    arrays when there are any, else of the validated upload (one cpu-bounded call)."""
    if cleaned is not None:
        import trimesh

        from graspcore.mesh import Mesh

        mesh_hash = Mesh(trimesh.Trimesh(vertices=cleaned[0], faces=cleaned[1],
                                         process=False)).content_hash
    else:
        mesh_hash = call(compute.mesh_facts, timeout=settings.cpu_timeout, job=job_id,
                         data=data, fmt=fmt, limits=limits)["content_hash"]
    key = compute.decomposition_key(settings.sim_decomposition,
                                    settings.sim_decomposition_timeout)
    blob = sim_catalog.load_decomposition(db, mesh_hash, key)
    return None if blob is None else (mesh_hash, blob)


def _simulated(job_id: str, data: bytes, fmt: str, request: SimulateRequest,
               settings: Settings, db: Database, limits: MeshLimits, call: Call, *,
               timeout: float) -> compute.SimulateOutput:
    """Hash the mesh, read its stored decomposition, run the trials, store a new one."""
    facts = call(compute.mesh_facts, timeout=settings.cpu_timeout, job=job_id, data=data,
                 fmt=fmt, limits=limits)
    key = compute.decomposition_key(settings.sim_decomposition,
                                    settings.sim_decomposition_timeout)
    stored = sim_catalog.load_decomposition(db, facts["content_hash"], key)
    out: compute.SimulateOutput = call(
        compute.simulate, timeout=timeout, job=job_id, data=data, fmt=fmt, request=request,
        limits=limits, method=settings.sim_decomposition,
        decomposition_timeout=settings.sim_decomposition_timeout, stored=stored)
    if out.decomposition is not None:
        d = out.decomposition
        sim_catalog.store_decomposition(
            db, mesh_hash=d.mesh_hash, params_key=d.params_key, method=d.method,
            n_parts=d.n_parts, single_hull=d.single_hull, parts=d.parts, seconds=d.seconds)
    return out


def run_simulation(
    *, job_id: str, data: bytes, fmt: str, request: SimulateRequest, settings: Settings,
    db: Database, limits: MeshLimits, call: Call, attempt: int | None = None,
    timeout_errors: tuple[type[BaseException], ...] = (),
) -> Outcome:
    """Run one claimed simulation job (``POST /simulate``) and store its outcome.

    Validate the mesh and hash it, read its stored decomposition (mesh hash, parameter key),
    run the trials through ``call`` within ``adapt_timeout`` (progress ``trial i of N``), store
    a decomposition computed here, and write the result and the filmstrip into the job row.
    """
    t0 = time.perf_counter()
    try:
        out = _simulated(job_id, data, fmt, request, settings, db, limits, call,
                         timeout=settings.adapt_timeout)
    except Exception as exc:  # noqa: BLE001  (one mapping of every failure to a status)
        status, problem = outcome_of(exc, job_id, timeout_errors=timeout_errors)
        problem.instance = f"/simulations/{job_id}"
        problem.headers["Location"] = problem.instance
        written = store.finish(db, job_id, status=status, attempt=attempt, success=False,
                               error=problem.to_dict(), seconds=time.perf_counter() - t0)
        return Outcome(status, problem, written)
    written = store.finish(db, job_id, status=JobStatus.SUCCEEDED, attempt=attempt,
                           success=out.success, result=out.result,
                           content_hash=out.content_hash, filmstrip_png=out.filmstrip_png,
                           demo_id=request.demo_id, seconds=time.perf_counter() - t0)
    return Outcome(JobStatus.SUCCEEDED, None, written)
