"""Versions and bytes of the per-demo cache (descriptor, correspondence features and the
combined ranking's retrieval features).

A demo's descriptor and features are computed once when it is stored and kept in
``demo_features`` under a version string; a graspcore whose version differs (or a different
``demo_samples``) makes them stale, and the service recomputes them at startup
(:func:`service.catalog.demos.refresh_stale`). Nothing here touches the database.
"""

from __future__ import annotations

import hashlib
import io
from typing import Any

import numpy as np

from graspcore import descriptor, features, rerank, shape_stats, silhouette
from graspcore.mesh import Mesh


def descriptor_version() -> str:
    """The descriptor version of the installed graspcore."""
    return str(descriptor.DESCRIPTOR_VERSION)


def feature_version(demo_samples: int) -> str:
    """The feature-cache key: graspcore's FEATURE_VERSION plus the sampling the service uses."""
    key = hashlib.sha256(f"{features.FeatureParams().key()};samples={demo_samples}".encode())
    return f"{features.FEATURE_VERSION}:{key.hexdigest()[:16]}"


def features_to_bytes(feats: features.MeshFeatures) -> bytes:
    """npz bytes of a demo's correspondence features."""
    buf = io.BytesIO()
    arrays: dict[str, Any] = feats.to_arrays()
    np.savez(buf, **arrays)
    return buf.getvalue()


def features_from_bytes(data: bytes) -> features.MeshFeatures:
    """The correspondence features :func:`features_to_bytes` stored."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return features.MeshFeatures.from_arrays({k: z[k] for k in z.files})


def descriptor_bytes(mesh: Mesh) -> bytes:
    """The shape descriptor of ``mesh`` as little-endian float32 bytes (the stored form)."""
    return np.ascontiguousarray(descriptor.compute_descriptor(mesh).vector, dtype="<f4").tobytes()


def demo_features(mesh: Mesh, positions: np.ndarray, demo_samples: int) -> bytes:
    """A demo's correspondence features, sampling every contact's nearest vertex first."""
    include = np.unique(mesh.nearest_vertices(positions)) if len(positions) else None
    n = min(demo_samples, mesh.n_vertices)  # a coarse mesh has fewer vertices than samples
    if include is not None and len(include) > n:
        include = include[:n]
    return features_to_bytes(features.compute_features(mesh, n, include_vertices=include, seed=0))


def retrieval_version() -> str:
    """The version of the stored retrieval features (shape statistics and silhouettes): the
    combined ranking's, the statistics' and the silhouettes' versions of the installed
    graspcore. A change of any recomputes them (not the descriptor or correspondence features)."""
    return (f"{rerank.RETRIEVAL_FEATURE_VERSION}|{shape_stats.STATS_VERSION}|"
            f"{silhouette.SILHOUETTE_VERSION}")


def retrieval_bytes(mesh: Mesh) -> tuple[bytes, bytes]:
    """``(stats, silhouettes)`` of ``mesh`` as little-endian float32 bytes (the stored form:
    :attr:`~graspcore.shape_stats.ShapeStats.vector`, 400 bytes, and
    :attr:`~graspcore.silhouette.Silhouettes.vector`, 1440 bytes)."""
    stats = shape_stats.compute_shape_stats(mesh).vector
    sil = silhouette.compute_silhouettes(mesh).vector
    return (np.ascontiguousarray(stats, dtype="<f4").tobytes(),
            np.ascontiguousarray(sil, dtype="<f4").tobytes())


def retrieval_features_from_bytes(sh: bytes, stats: bytes, silhouettes: bytes
                                  ) -> rerank.RetrievalFeatures:
    """The :class:`~graspcore.rerank.RetrievalFeatures` of stored descriptor, statistics and
    silhouette bytes (raises GraspError when a blob has the wrong length)."""
    return rerank.RetrievalFeatures(
        sh=np.frombuffer(sh, dtype="<f4"), stats=np.frombuffer(stats, dtype="<f4"),
        silhouettes=np.frombuffer(silhouettes, dtype="<f4"))
