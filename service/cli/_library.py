"""``graspdb adapt --library DIR``: the library's demos, with their per-demo work cached on disk.

Ranking a library needs every demo's shape descriptor, and adapting needs the tried demos'
meshes, checked grasps and correspondence features; computing them costs seconds per call
(about 0.25 s per demo). They are kept in a cache folder (``--cache-dir``; default
``$GRASPDB_CACHE_DIR``, else ``$XDG_CACHE_HOME/graspdb``, else ``~/.cache/graspdb``) under
``library/<key>.npz``, the key being the SHA-256 of the mesh file's bytes, the grasp file's
bytes, the descriptor version and the feature-cache version (:mod:`service.catalog.features`,
the same versions the service keys its database cache with). A changed file or a new graspcore
gets a new key; stale entries are never read. A warm call reads the files (to hash them), the
cached descriptors, and loads only the ``k`` nearest demos' meshes.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graspcore.descriptor import ShapeDescriptor, compute_descriptor
from graspcore.grasp import parse_grasps
from graspcore.library import LibraryDemo, demo_samples_of, library_entries, read_grasps
from graspcore.mesh import Mesh
from graspcore.pipeline import Candidate
from service.catalog.features import (
    descriptor_version,
    feature_version,
    features_from_bytes,
    features_to_bytes,
)


def default_cache_dir() -> Path:
    """``$GRASPDB_CACHE_DIR``, else ``$XDG_CACHE_HOME/graspdb``, else ``~/.cache/graspdb``."""
    if os.environ.get("GRASPDB_CACHE_DIR"):
        return Path(os.environ["GRASPDB_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "graspdb"


@dataclass(frozen=True)
class CacheStats:
    """What one call found: demos, descriptors read from the cache, features read from it."""

    demos: int
    descriptors_cached: int
    features_cached: int


def _key(mesh_bytes: bytes, grasp_bytes: bytes, demo_samples: int) -> str:
    h = hashlib.sha256()
    for part in (mesh_bytes, grasp_bytes, descriptor_version().encode(),
                 feature_version(demo_samples).encode()):
        h.update(hashlib.sha256(part).digest())
    return h.hexdigest()


def _write(path: Path, data: bytes) -> None:
    """Write atomically (a reader sees the old file or the new one, never half of one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _read_entry(path: Path) -> tuple[ShapeDescriptor, list[Any]] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            values = np.array(z["descriptor"], dtype=np.float32)
            grasps = parse_grasps(json.loads(bytes(z["grasps"]).decode()))
        return ShapeDescriptor(values), grasps
    except Exception:  # a damaged or foreign file: recompute and overwrite it
        return None


def library_candidates(
    directory: Path, target: Mesh, *, k: int, demo_samples: int, cache_dir: Path | None,
    read_mesh: Callable[[Path], Mesh], say: Callable[[str], None] = lambda s: None,
) -> tuple[list[Candidate], CacheStats]:
    """The ``k`` nearest of the library's demos as candidates (nearest descriptor first), with
    their meshes and features (``pipeline.adapt`` tries no more than the first ``k``).

    ``cache_dir`` None disables the cache. ``read_mesh`` loads a mesh file (the CLI's, which
    turns a bad file into a one-line error); ``say`` reports progress.
    """
    entries = library_entries(directory)
    folder = None if cache_dir is None else cache_dir / "library"
    demos: list[tuple[str, Path, str, ShapeDescriptor, list[Any], Mesh | None]] = []
    hits = 0
    for i, (name, mesh_path, grasp_path) in enumerate(entries):
        key = _key(mesh_path.read_bytes(), grasp_path.read_bytes(), demo_samples)
        found = _read_entry(folder / f"{key}.npz") if folder is not None else None
        mesh = None
        if found is None:
            say(f"describing demo {i + 1}/{len(entries)}: {name}")
            mesh = read_mesh(mesh_path)
            grasps = list(read_grasps(grasp_path, mesh, where=grasp_path.name))
            desc = compute_descriptor(mesh)
            if folder is not None:
                buf = io.BytesIO()
                text = json.dumps([g.to_json() for g in grasps]).encode()
                np.savez(buf, descriptor=desc.values, grasps=np.frombuffer(text, dtype=np.uint8))
                _write(folder / f"{key}.npz", buf.getvalue())
        else:
            hits += 1
            desc, grasps = found
        demos.append((name, mesh_path, key, desc, grasps, mesh))
    d_new = compute_descriptor(target)
    ranked = sorted(demos, key=lambda d: d_new.distance(d[3]))
    out: list[Candidate] = []
    feature_hits = 0
    for name, mesh_path, key, desc, grasps, mesh in ranked[:k]:
        distance = d_new.distance(desc)
        mesh = mesh or read_mesh(mesh_path)
        feats_path = None if folder is None else folder / f"{key}.features.npz"
        feats = None
        if feats_path is not None and feats_path.exists():
            try:
                feats = features_from_bytes(feats_path.read_bytes())
                feature_hits += 1
            except Exception:
                feats = None
        if feats is None:
            say(f"features of demo {name}")
            feats = _features(LibraryDemo(name, mesh, tuple(grasps), desc), demo_samples)
            if feats_path is not None:
                _write(feats_path, features_to_bytes(feats))
        out.append(Candidate(name, mesh, grasps, distance=distance, features=feats, name=name))
    return out, CacheStats(len(entries), hits, feature_hits)


def _features(demo: LibraryDemo, demo_samples: int) -> Any:
    from graspcore.features import compute_features

    include = demo_samples_of(demo.mesh, demo.grasps, demo_samples)
    n = min(max(demo_samples, len(include)), demo.mesh.n_vertices)
    return compute_features(demo.mesh, n, include_vertices=include, seed=0)

