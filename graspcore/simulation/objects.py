"""Objects for simulation: mass properties, convex decomposition and its on-disk cache.

MuJoCo collides every mesh geom as its convex hull, so a mug simulated from its raw mesh has no
cavity and no handle hole (its hull is 3-4x its volume). The object is therefore given as a set of
convex parts from CoACD's approximate convex decomposition (Wei et al., SIGGRAPH 2022), computed
once per mesh content hash and parameter set, under a time bound, and cached.

Mass properties come from the mesh itself, not from the parts: mass = volume x density (default
500 kg/m^3, a light plastic/wood), centre of mass and inertia tensor from trimesh's exact
integration over the closed surface. A mesh that is not watertight has no volume; its convex hull's
properties are used instead and :attr:`ObjectModel.notes` says so.

Everything here except :func:`decompose` with ``method="coacd"`` needs only numpy and trimesh.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from graspcore.errors import GraspError
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, IntArray, readonly

DEFAULT_DENSITY = 500.0
"""kg/m^3: a light plastic or wood object (Dex-Net and ACRONYM use values of this order)."""

DECOMPOSITION_VERSION = "d1"
"""Bumped when the way parts are derived changes; part of every cache key."""


@dataclass(frozen=True)
class DecompositionParams:
    """Parameters of the CoACD decomposition (names follow ``coacd.run_coacd``).

    Attributes
    ----------
    threshold : float
        Concavity threshold in (0.01, 1]: CoACD splits until every part's concavity (a
        Hausdorff-style distance, relative to the mesh's bounding box) is below it. 0.05 keeps a
        mug's handle hole and cavity open; smaller values give more parts.
    max_parts : int
        At most this many parts (CoACD's ``max_convex_hull``; parts are merged down to it).
        MuJoCo's collision cost grows with the number of part pairs in contact.
    max_part_vertices : int
        Each part's hull is simplified to at most this many vertices (``max_ch_vertex``).
    resolution : int
        Sampling resolution of CoACD's concavity metric (CoACD's default 2000).
    mcts_iterations, mcts_depth, mcts_nodes : int
        CoACD's Monte-Carlo tree search budget for choosing cutting planes (CoACD's defaults
        150, 3, 20). Halved here: a generated 2.5k-vertex mug then takes ~50 s of CPU instead
        of ~100 s, and its 16 parts still fill only 1.8x its volume (its hull: over 3x).
    preprocess : str
        ``"auto"`` (remesh to a manifold only when the input is not one), ``"on"`` or ``"off"``.
    seed : int
        CoACD's random seed: the same mesh and parameters give the same parts.
    time_limit : float or None
        Seconds; a decomposition still running then is stopped and the object falls back to its
        single convex hull (the result says so). ``None`` runs without a bound, in-process.
    """

    threshold: float = 0.05
    max_parts: int = 16
    max_part_vertices: int = 64
    resolution: int = 1000
    mcts_iterations: int = 50
    mcts_depth: int = 3
    mcts_nodes: int = 10
    preprocess: str = "auto"
    seed: int = 0
    time_limit: float | None = 180.0

    def key(self) -> str:
        """A short stable string naming every parameter that changes the parts (not the limit)."""
        d = {k: v for k, v in self.__dict__.items() if k != "time_limit"}
        text = json.dumps(d, sort_keys=True) + DECOMPOSITION_VERSION + _coacd_version()
        return DECOMPOSITION_VERSION + "-" + hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class ConvexPart:
    """One convex collision part.

    Attributes
    ----------
    vertices : (n, 3) float64
        Hull vertices in mesh coordinates (m).
    faces : (m, 3) int64
        Hull triangles.
    """

    vertices: FloatArray
    faces: IntArray


@dataclass(frozen=True)
class Decomposition:
    """The convex parts an object collides with.

    Attributes
    ----------
    parts : tuple of ConvexPart
    method : str
        ``"coacd"`` or ``"convex_hull"`` (one part: the mesh's hull).
    single_hull : bool
        True when the object collides as one convex hull, however that came about.
    reason : str
        Why this method: ``"ok"``, ``"requested"``, ``"timeout"``, ``"coacd_unavailable"``,
        ``"coacd_failed"``.
    params_key : str
        :meth:`DecompositionParams.key` of the parameters used (``"hull"`` for a hull).
    mesh_hash : str
        :attr:`graspcore.mesh.Mesh.content_hash` of the mesh decomposed.
    seconds : float
        Time the decomposition took (0 when read from a cache).
    from_cache : bool
    """

    parts: tuple[ConvexPart, ...]
    method: str
    single_hull: bool
    reason: str
    params_key: str
    mesh_hash: str
    seconds: float = field(default=0.0, compare=False)
    from_cache: bool = field(default=False, compare=False)

    @property
    def n_parts(self) -> int:
        return len(self.parts)

    @property
    def hull_volume(self) -> float:
        """Sum of the parts' volumes (m^3): compare with the mesh's to see the fit."""
        return float(sum(_hull(p.vertices).volume for p in self.parts))


@dataclass(frozen=True)
class MassProperties:
    """Rigid-body properties of the object (uniform density), in mesh coordinates.

    Attributes
    ----------
    mass : float
        kg.
    center_of_mass : (3,) float64
    inertia : (3, 3) float64
        Inertia tensor about the centre of mass, mesh axes (kg m^2).
    volume : float
        m^3 of the body the properties were integrated over.
    density : float
    source : str
        ``"mesh"`` (watertight) or ``"convex_hull"`` (the mesh is not watertight).
    """

    mass: float
    center_of_mass: FloatArray
    inertia: FloatArray
    volume: float
    density: float
    source: str


@dataclass(frozen=True)
class ObjectModel:
    """Everything the simulator needs about one object.

    Attributes
    ----------
    mass : MassProperties
    decomposition : Decomposition
    bounds : (2, 3) float64
        Axis-aligned bounds of the mesh.
    notes : tuple of str
        Caveats a reader of a result must know (hull mass, single-hull collision ...).
    """

    mass: MassProperties
    decomposition: Decomposition
    bounds: FloatArray
    notes: tuple[str, ...] = ()

    @property
    def size(self) -> float:
        """Diagonal of the bounding box (m)."""
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))


# -- mass ---------------------------------------------------------------------------------------
def mass_properties(mesh: Mesh, density: float = DEFAULT_DENSITY) -> MassProperties:
    """Mass, centre of mass and inertia of ``mesh`` at uniform ``density`` (kg/m^3).

    A watertight mesh is integrated exactly (trimesh); any other mesh by its convex hull, which
    over-estimates the volume (``source="convex_hull"``).
    """
    if not (np.isfinite(density) and density > 0):
        raise GraspError(f"density must be a finite number > 0 kg/m^3, got {density!r}",
                         reason="invalid_density")
    tm = mesh.trimesh
    source = "mesh"
    if not (mesh.watertight and tm.volume > 1e-12):
        tm = tm.convex_hull
        source = "convex_hull"
    if tm.volume <= 1e-12:
        raise GraspError("the mesh encloses no volume, even as a convex hull (a flat mesh?)",
                         reason="zero_volume")
    tm.density = float(density)
    inertia = np.array(tm.moment_inertia, dtype=np.float64)
    return MassProperties(
        mass=float(tm.mass),
        center_of_mass=readonly(np.array(tm.center_mass, dtype=np.float64)),
        inertia=readonly(0.5 * (inertia + inertia.T)),
        volume=float(tm.volume),
        density=float(density),
        source=source,
    )


# -- decomposition ------------------------------------------------------------------------------
def _coacd_version() -> str:
    try:
        from importlib.metadata import version

        return version("coacd")
    except Exception:
        return "none"


def _hull(vertices: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=np.asarray(vertices, dtype=np.float64)).convex_hull


def _part(vertices: np.ndarray) -> ConvexPart | None:
    """The convex hull of ``vertices`` as a part, or None when it has no volume."""
    try:
        h = _hull(vertices)
    except Exception:  # qhull on a degenerate (flat) point set
        return None
    if len(h.vertices) < 4 or h.volume <= 1e-12:
        return None
    return ConvexPart(readonly(np.array(h.vertices, dtype=np.float64)),
                      readonly(np.array(h.faces, dtype=np.int64)))


def _run_coacd(vertices: np.ndarray, faces: np.ndarray, p: DecompositionParams) -> list[np.ndarray]:
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32)),
        threshold=p.threshold, max_convex_hull=p.max_parts, preprocess_mode=p.preprocess,
        resolution=p.resolution, mcts_iterations=p.mcts_iterations,
        mcts_max_depth=p.mcts_depth, mcts_nodes=p.mcts_nodes, max_ch_vertex=p.max_part_vertices,
        merge=True, seed=p.seed,
    )
    return [np.asarray(v, dtype=np.float64) for v, _f in parts]


def _coacd_child(conn: Any, vertices: np.ndarray, faces: np.ndarray,
                 p: DecompositionParams) -> None:  # pragma: no cover - runs in a child process
    try:
        conn.send(("ok", _run_coacd(vertices, faces, p)))
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _coacd_bounded(vertices: np.ndarray, faces: np.ndarray,
                   p: DecompositionParams) -> tuple[str, Any]:
    """Run CoACD in a child process stopped after ``p.time_limit`` s (CoACD has no own bound)."""
    if p.time_limit is None:
        try:
            return "ok", _run_coacd(vertices, faces, p)
        except Exception as exc:
            return "error", f"{type(exc).__name__}: {exc}"
    ctx = mp.get_context("spawn")  # no fork of a threaded parent
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_coacd_child, args=(child, vertices, faces, p), daemon=True)
    proc.start()
    child.close()
    try:
        if parent.poll(p.time_limit):
            return parent.recv()
        return "timeout", None
    except EOFError:
        return "error", f"CoACD process ended with exit code {proc.exitcode}"
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join(5)
        parent.close()


def decompose(mesh: Mesh, params: DecompositionParams | None = None, *,
              method: str = "coacd") -> Decomposition:
    """Convex parts of ``mesh``: a pure function of the mesh and the parameters.

    Parameters
    ----------
    mesh : Mesh
    params : DecompositionParams, optional
    method : {"coacd", "convex_hull"}
        ``"convex_hull"`` skips CoACD (convex objects, quick tests). ``"coacd"`` falls back to
        the hull, saying why, when CoACD is missing, fails or exceeds ``params.time_limit``.

    Returns
    -------
    Decomposition
        Store it with :class:`DecompositionCache` (CLI) or in the database (service), keyed by
        ``(mesh.content_hash, params.key())``.
    """
    p = params or DecompositionParams()
    if method not in ("coacd", "convex_hull"):
        raise GraspError(f"decomposition method must be 'coacd' or 'convex_hull', got {method!r}",
                         reason="invalid_decomposition")
    t0 = time.perf_counter()
    reason = "requested"
    if method == "coacd":
        try:
            import coacd  # noqa: F401
        except ImportError:
            reason = "coacd_unavailable"
        else:
            status, out = _coacd_bounded(mesh.vertices, mesh.faces, p)
            if status == "ok":
                parts = [q for q in (_part(v) for v in out) if q is not None]
                if parts:
                    return Decomposition(
                        parts=tuple(parts), method="coacd", single_hull=len(parts) == 1,
                        reason="ok", params_key=p.key(), mesh_hash=mesh.content_hash,
                        seconds=time.perf_counter() - t0,
                    )
                reason = "coacd_failed"
            else:
                reason = "timeout" if status == "timeout" else "coacd_failed"
    hull = _part(mesh.vertices)
    if hull is None:
        raise GraspError("the mesh has no convex hull with volume (a flat mesh?)",
                         reason="zero_volume")
    return Decomposition(
        parts=(hull,), method="convex_hull", single_hull=True, reason=reason,
        params_key="hull", mesh_hash=mesh.content_hash, seconds=time.perf_counter() - t0,
    )


class DecompositionCache:
    """A directory of decompositions keyed by mesh content hash and parameter key (for the CLI).

    One ``.npz`` file per entry, written atomically (temporary file + rename), so concurrent
    writers of the same entry are safe. A hull fallback caused by a timeout or a failure is not
    cached (a later run may have more time); a requested hull is.

    Parameters
    ----------
    directory : str or Path
        Created when missing.
    """

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self.hits = 0
        self.misses = 0

    def path(self, mesh_hash: str, params_key: str) -> Path:
        return self.directory / f"{mesh_hash}-{params_key}.npz"

    def get(self, mesh_hash: str, params_key: str) -> Decomposition | None:
        """The stored decomposition, or None (unreadable entries count as missing)."""
        p = self.path(mesh_hash, params_key)
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                parts = tuple(
                    ConvexPart(readonly(np.array(z[f"v{i}"], dtype=np.float64)),
                               readonly(np.array(z[f"f{i}"], dtype=np.int64)))
                    for i in range(int(meta["n_parts"]))
                )
        except (OSError, KeyError, ValueError):
            self.misses += 1
            return None
        self.hits += 1
        return Decomposition(parts=parts, method=meta["method"], single_hull=meta["single_hull"],
                             reason=meta["reason"], params_key=params_key, mesh_hash=mesh_hash,
                             seconds=0.0, from_cache=True)

    def put(self, d: Decomposition, params_key: str) -> Path:
        """Store ``d`` under ``(d.mesh_hash, params_key)``; returns the file written."""
        self.directory.mkdir(parents=True, exist_ok=True)
        meta = {"method": d.method, "single_hull": d.single_hull, "reason": d.reason,
                "n_parts": d.n_parts, "version": DECOMPOSITION_VERSION}
        arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta))}
        for i, part in enumerate(d.parts):
            arrays[f"v{i}"] = part.vertices
            arrays[f"f{i}"] = part.faces
        final = self.path(d.mesh_hash, params_key)
        fd, tmp = tempfile.mkstemp(dir=self.directory, suffix=".npz.tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez_compressed(fh, **arrays)
            os.replace(tmp, final)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return final


def decomposition_bytes(d: Decomposition) -> bytes:
    """The parts of ``d`` as one compressed ``.npz`` blob (what the service stores in its
    database; :func:`decomposition_from_bytes` reads it back)."""
    import io

    arrays: dict[str, Any] = {"meta": np.array(json.dumps({
        "method": d.method, "single_hull": d.single_hull, "reason": d.reason,
        "n_parts": d.n_parts, "version": DECOMPOSITION_VERSION}))}
    for i, part in enumerate(d.parts):
        arrays[f"v{i}"] = part.vertices
        arrays[f"f{i}"] = part.faces
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def decomposition_from_bytes(data: bytes, *, mesh_hash: str, params_key: str) -> Decomposition:
    """The :class:`Decomposition` a :func:`decomposition_bytes` blob holds (``from_cache``).

    Raises
    ------
    GraspError
        ``reason="decomposition_unreadable"`` for a blob that is not one.
    """
    import io

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            parts = tuple(
                ConvexPart(readonly(np.array(z[f"v{i}"], dtype=np.float64)),
                           readonly(np.array(z[f"f{i}"], dtype=np.int64)))
                for i in range(int(meta["n_parts"])))
    except (OSError, KeyError, ValueError) as exc:
        raise GraspError(f"stored decomposition unreadable: {exc}",
                         reason="decomposition_unreadable") from None
    return Decomposition(parts=parts, method=meta["method"], single_hull=meta["single_hull"],
                         reason=meta["reason"], params_key=params_key, mesh_hash=mesh_hash,
                         seconds=0.0, from_cache=True)


def moved_decomposition(d: Decomposition, transform: np.ndarray, mesh: Mesh) -> Decomposition:
    """``d`` carried by ``transform`` (4x4: a rotation, translation and uniform scale) onto
    ``mesh``, the decomposed mesh moved by it (and maybe refined: the same surface).

    Convex parts moved rigidly (or scaled uniformly) stay the convex parts of the moved
    surface, so a stored decomposition of an upload serves the pipeline's upright copy of it
    without a second CoACD run; the result names ``mesh``'s content hash and keeps ``d``'s
    method, reason, parameter key and ``from_cache``. A reflection (negative determinant)
    reverses each part's triangles so that their normals still point out.
    """
    t = np.asarray(transform, dtype=np.float64)
    rot, shift = t[:3, :3], t[:3, 3]
    flip = np.linalg.det(rot) < 0
    parts = tuple(ConvexPart(readonly(p.vertices @ rot.T + shift),
                             readonly(p.faces[:, ::-1].copy() if flip else p.faces))
                  for p in d.parts)
    return Decomposition(parts=parts, method=d.method, single_hull=d.single_hull,
                         reason=d.reason, params_key=d.params_key,
                         mesh_hash=mesh.content_hash, seconds=d.seconds,
                         from_cache=d.from_cache)


def decompose_cached(mesh: Mesh, params: DecompositionParams | None = None, *,
                     cache: DecompositionCache | None = None,
                     method: str = "coacd") -> Decomposition:
    """:func:`decompose` through ``cache``: a second call with the same mesh and parameters
    reads the stored parts (``from_cache=True``) instead of recomputing them."""
    p = params or DecompositionParams()
    key = p.key() if method == "coacd" else "hull"
    if cache is not None:
        hit = cache.get(mesh.content_hash, key)
        if hit is not None:
            return hit
    d = decompose(mesh, p, method=method)
    if cache is not None and d.reason in ("ok", "requested"):
        cache.put(d, key)
    return d


def object_model(mesh: Mesh, *, density: float = DEFAULT_DENSITY,
                 decomposition: Decomposition | None = None,
                 params: DecompositionParams | None = None,
                 cache: DecompositionCache | None = None,
                 method: str = "coacd") -> ObjectModel:
    """The simulation model of ``mesh``: mass properties plus collision parts.

    Pass ``decomposition`` when it is already known (e.g. stored in the database); otherwise it
    is computed (through ``cache`` when given).
    """
    mass = mass_properties(mesh, density)
    d = decomposition or decompose_cached(mesh, params, cache=cache, method=method)
    if d.mesh_hash != mesh.content_hash:
        raise GraspError("the decomposition belongs to another mesh (content hash differs)",
                         reason="decomposition_mismatch")
    notes = []
    if mass.source == "convex_hull":
        notes.append("mesh not watertight: mass and inertia from its convex hull")
    if d.single_hull:
        why = {"ok": "CoACD found one part", "requested": "single hull requested",
               "timeout": "CoACD exceeded its time limit",
               "coacd_unavailable": "CoACD not installed",
               "coacd_failed": "CoACD failed"}.get(d.reason, d.reason)
        notes.append(f"collision geometry is a single convex hull ({why})")
    return ObjectModel(mass=mass, decomposition=d, bounds=mesh.bounds, notes=tuple(notes))
