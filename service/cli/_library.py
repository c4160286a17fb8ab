"""``graspdb adapt --library DIR``: the library's demos, with their per-demo work cached on disk.

Ranking a library needs every demo's retrieval features (SH descriptor, shape statistics,
silhouettes: :class:`graspcore.rerank.RetrievalFeatures`, what the combined ranking and the
novelty read, and what ``GRASPDB_RETRIEVAL=sh`` reads a part of), and adapting needs the tried
demos' meshes, checked grasps and correspondence features; computing them costs about 0.5 s per
demo. They (and the demo's cleaned mesh, so that a warm call parses none of the library's mesh
files) are kept in a cache folder (``--cache-dir``; default ``$GRASPDB_CACHE_DIR``, else
``$XDG_CACHE_HOME/graspdb``, else ``~/.cache/graspdb``) under ``library/<key>.npz``, the key
being the SHA-256 of the mesh file's bytes, the grasp file's bytes, the mesh cleaning's
tolerances, the descriptor version, the retrieval-feature version and the
correspondence-feature version (:mod:`service.catalog.features`,
the same versions the service keys its database cache with). A changed file or a new graspcore
gets a new key; stale entries are never read. A warm call reads the files (to hash them), the
cached features, ranks as the service ranks stored demos (:func:`service.catalog.retrieval.
rank_library`, either mode) and takes only the ``k`` nearest demos' cleaned meshes and
correspondence features from it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from graspcore.constants import TOL
from graspcore.grasp import Grasp, parse_grasp
from graspcore.library import demo_samples_of, library_entries
from graspcore.mesh import Mesh
from graspcore.pipeline import Candidate
from graspcore.rerank import RetrievalFeatures, compute_features
from service.catalog.features import (
    descriptor_version,
    feature_version,
    features_from_bytes,
    features_to_bytes,
    retrieval_version,
)

DEFAULT_DEMO_SAMPLES = 60
"""``Settings.demo_samples``' default (a test keeps the two equal)."""
DEFAULT_RETRIEVAL = "combined"
"""``Settings.retrieval``' default (a test keeps the two equal)."""


def library_settings() -> tuple[int, str]:
    """``(demo_samples, retrieval)``: ``GRASPDB_DEMO_SAMPLES`` and ``GRASPDB_RETRIEVAL`` as
    :class:`service.settings.Settings` reads them, without importing pydantic-settings (a
    tenth of a second of every warm ``adapt --library``) when both are unset or plainly
    valid (a decimal integer >= 10 without sign or leading zeros; ``combined``, ``sh`` or
    ``shd``). Anything else (another spelling, a different case of the name, an invalid
    value) is left to ``Settings()`` itself, so its values and its errors are the service's.
    No other setting is read: the library commands use none."""
    names = ("GRASPDB_DEMO_SAMPLES", "GRASPDB_RETRIEVAL")
    if any(k.upper() in names and k not in names for k in os.environ):
        return _full_settings()
    samples = os.environ.get(names[0])
    retrieval = os.environ.get(names[1])
    if samples is not None and not (samples.isascii() and samples.isdigit()
                                    and samples == str(int(samples)) and int(samples) >= 10):
        return _full_settings()
    if retrieval is not None and retrieval not in ("combined", "sh", "shd"):
        return _full_settings()
    return (DEFAULT_DEMO_SAMPLES if samples is None else int(samples),
            DEFAULT_RETRIEVAL if retrieval is None else "sh" if retrieval == "shd" else retrieval)


def _full_settings() -> tuple[int, str]:
    from service.settings import Settings

    settings = Settings()
    return settings.demo_samples, settings.retrieval


def default_cache_dir() -> Path:
    """``$GRASPDB_CACHE_DIR``, else ``$XDG_CACHE_HOME/graspdb``, else ``~/.cache/graspdb``."""
    if os.environ.get("GRASPDB_CACHE_DIR"):
        return Path(os.environ["GRASPDB_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "graspdb"


@dataclass(frozen=True)
class CacheStats:
    """What one call found: demos, retrieval features (descriptor, statistics, silhouettes)
    read from the cache, correspondence features read from it."""

    demos: int
    descriptors_cached: int
    features_cached: int


@dataclass(frozen=True)
class LibraryRanking:
    """The ranked library: the first ``k`` as pipeline candidates (meshes and correspondence
    features loaded), and the ranking's ``retrieval``, ``candidates`` (every demo, as
    ``POST /retrieve`` reports them) and ``novelty`` for the command's output."""

    candidates: list[Candidate]
    found: dict[str, Any]
    stats: CacheStats


MESH_CLEANING = f"clean:merge{TOL.merge_digits}:area{TOL.zero_area:g}"
"""What the cached cleaned mesh depends on besides the file (``mesh_io.mesh_from_arrays``)."""


def _key(mesh_bytes: bytes, grasp_bytes: bytes, demo_samples: int) -> str:
    h = hashlib.sha256()
    for part in (mesh_bytes, grasp_bytes, MESH_CLEANING.encode(), descriptor_version().encode(),
                 retrieval_version().encode(), feature_version(demo_samples).encode()):
        h.update(hashlib.sha256(part).digest())
    return h.hexdigest()


def _write(path: Path, data: bytes) -> None:
    """Write atomically (a reader sees the old file or the new one, never half of one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _grasp_json(g: Grasp) -> dict[str, Any]:
    out = g.to_json()
    if g.approach is not None:  # a gripper grasp's approach (the gripper judge's hint)
        out["approach"] = [float(x) for x in g.approach]
    return out


def _grasp_from_json(obj: dict[str, Any]) -> Grasp:
    approach = obj.pop("approach", None)
    g = parse_grasp(obj, where="cache")
    return g if approach is None else replace(g, approach=np.asarray(approach, dtype=np.float64))


def _entry_bytes(feats: RetrievalFeatures, grasps: list[Grasp], mesh: Mesh) -> bytes:
    buf = io.BytesIO()
    text = json.dumps([_grasp_json(g) for g in grasps]).encode()
    np.savez(buf, sh=feats.sh, stats=feats.stats, silhouettes=feats.silhouettes,
             grasps=np.frombuffer(text, dtype=np.uint8), vertices=mesh.vertices,
             faces=mesh.faces)
    return buf.getvalue()


def _read_entry(path: Path) -> tuple[RetrievalFeatures, list[Grasp]] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            feats = RetrievalFeatures(sh=z["sh"], stats=z["stats"], silhouettes=z["silhouettes"])
            grasps = [_grasp_from_json(g) for g in json.loads(bytes(z["grasps"]).decode())]
            if "vertices" not in z.files or "faces" not in z.files:
                return None
        return feats, grasps
    except Exception:  # a missing, damaged or foreign file: recompute and overwrite it
        return None


def _cached_mesh(path: Path) -> Mesh | None:
    """The cleaned mesh an entry holds (its arrays as ``read_mesh`` made them, so the same
    :class:`Mesh`); None when the entry cannot be read."""
    import trimesh

    try:
        with np.load(path, allow_pickle=False) as z:
            vertices, faces = z["vertices"], z["faces"]
        if vertices.dtype != np.float64 or faces.dtype != np.int64:
            return None
        return Mesh(trimesh.Trimesh(vertices=vertices, faces=faces, process=False,
                                    validate=False))
    except Exception:  # damaged since it was ranked: parse the mesh file instead
        return None


def library_candidates(
    directory: Path, target: Mesh, *, k: int, demo_samples: int, cache_dir: Path | None,
    mode: str, read_mesh: Callable[[Path], Mesh],
    read_grasps: Callable[[Path, Mesh], list[Grasp]], say: Callable[[str], None] = lambda s: None,
) -> LibraryRanking:
    """The library ranked for ``target`` as the service ranks stored demos (``mode``:
    ``combined`` or ``sh``; the novelty is the combined ranking's in both), the ``k`` first
    with their meshes and correspondence features (``pipeline.adapt`` tries no more).

    ``cache_dir`` None disables the cache. ``read_mesh`` / ``read_grasps`` load a demo's
    files (the CLI's, which turn a bad file into a one-line error); ``say`` reports progress.
    """
    from service.catalog.retrieval import rank_library

    entries = library_entries(directory)
    folder = None if cache_dir is None else cache_dir / "library"
    demos: list[tuple[str, Path, str, RetrievalFeatures, list[Grasp], Mesh | None]] = []
    hits = 0
    for i, (name, mesh_path, grasp_path) in enumerate(entries):
        key = _key(mesh_path.read_bytes(), grasp_path.read_bytes(), demo_samples)
        found = _read_entry(folder / f"{key}.npz") if folder is not None else None
        mesh = None
        if found is None:
            say(f"describing demo {i + 1}/{len(entries)}: {name}")
            mesh = read_mesh(mesh_path)
            grasps = list(read_grasps(grasp_path, mesh))
            feats = compute_features(mesh)
            if folder is not None:
                _write(folder / f"{key}.npz", _entry_bytes(feats, grasps, mesh))
        else:
            hits += 1
            feats, grasps = found
        demos.append((name, mesh_path, key, feats, grasps, mesh))
    ranked, novelty = rank_library(compute_features(target), [d[3] for d in demos], None,
                                   mode)  # type: ignore[arg-type]
    out: list[Candidate] = []
    feature_hits = 0
    for r in ranked[:k]:
        name, mesh_path, key, _, grasps, mesh = demos[int(r.id)]
        if mesh is None and folder is not None:
            mesh = _cached_mesh(folder / f"{key}.npz")
        mesh = mesh or read_mesh(mesh_path)
        feats_path = None if folder is None else folder / f"{key}.features.npz"
        corr = None
        if feats_path is not None and feats_path.exists():
            try:
                corr = features_from_bytes(feats_path.read_bytes())
                feature_hits += 1
            except Exception:
                corr = None
        if corr is None:
            say(f"features of demo {name}")
            corr = _features(mesh, grasps, demo_samples)
            if feats_path is not None:
                _write(feats_path, features_to_bytes(corr))
        out.append(Candidate(name, mesh, grasps, distance=r.terms["sh"], features=corr,
                             name=mesh_path.name))
    public = [{"demo_id": demos[int(r.id)][0], "name": demos[int(r.id)][1].name,
               "distance": r.terms["sh"], "score": r.score, "stage1_score": r.stage1_score,
               "stage2_score": r.stage2_score, "terms": dict(r.terms)} for r in ranked]
    found_json = {"retrieval": mode, "candidates": public,
                  "novelty": novelty}
    return LibraryRanking(out, found_json, CacheStats(len(entries), hits, feature_hits))


def _features(mesh: Mesh, grasps: list[Grasp], demo_samples: int) -> Any:
    """A demo's correspondence features (as ``graspcore.library.prepare_demo`` computes them)."""
    from graspcore.features import compute_features as correspondence_features

    include = demo_samples_of(mesh, grasps, demo_samples)
    n = min(max(demo_samples, len(include)), mesh.n_vertices)
    return correspondence_features(mesh, n, include_vertices=include, seed=0)
