"""Point-cloud uploads of ``POST /adapt``: one stored bundle, read back into a surface.

A job row stores its input as bytes and a format (:class:`service.storage.models.Adaptation`).
A mesh upload is stored as it came; a point-cloud upload (a ``cloud`` file, or one or more
``depth`` images with ``intrinsics`` and a ``camera_pose`` each) is stored as one ``.npz``
bundle of format :data:`CLOUD_FORMAT` (:meth:`CloudUpload.to_bytes`), so that every process
that runs the job (the in-process pool, a Celery worker) reads the same input.

:func:`load_upload` is the one reader of a stored input: a mesh for a mesh, and for a bundle
the surface reconstructed from the cloud (graspcore.pointcloud: read, fuse the views, estimate
normals facing each camera, screened Poisson or ball pivoting) together with the
:class:`~graspcore.pointcloud.Reconstruction` that says which parts no point supports. Nothing
here touches the database or the web framework.

A reconstruction is the dearest step of a cloud job (screened Poisson: seconds), and one job
reads its input several times (validated at submission, then the retrieval query, the
adaptation, the views). Each process keeps its last :data:`RECONSTRUCTION_CACHE_SIZE`
reconstructions by the bundle's SHA-256 (the reconstruction is deterministic), and the runner
passes the query's reconstruction on to the adaptation (:class:`service.jobs.compute.
DescriptorQuery`), so that it does not depend on both running in the same worker.
"""

from __future__ import annotations

import hashlib
import io
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graspcore import pointcloud as pc
from graspcore.constants import MeshLimits
from graspcore.errors import PointCloudError
from graspcore.mesh import Mesh
from graspcore.mesh_io import load_mesh

CLOUD_FORMAT = "cloud"
"""``mesh_format`` of a stored point-cloud bundle."""


@dataclass(frozen=True)
class CloudUpload:
    """A point-cloud input: a cloud file, or depth images with their cameras.

    Attributes
    ----------
    kind : {"cloud", "depth"}
    files : tuple of (bytes, format)
        One cloud (ply, pcd, npy) or one file per depth image (png: 16-bit mm; npy: metres).
    intrinsics : (4,) float or None
        fx, fy, cx, cy (pixels) of the depth images.
    poses : (v, 4, 4) float or None
        Camera-to-world pose of each depth image (OpenCV camera frame).
    reconstruction : {"poisson", "ball_pivoting"}
    """

    kind: str
    files: tuple[tuple[bytes, str], ...]
    intrinsics: tuple[float, float, float, float] | None = None
    poses: tuple[tuple[tuple[float, ...], ...], ...] | None = None
    reconstruction: str = "poisson"

    def to_bytes(self) -> bytes:
        """The stored bundle (``.npz``, no pickles)."""
        arrays: dict[str, np.ndarray] = {
            "kind": np.array(self.kind), "reconstruction": np.array(self.reconstruction),
            "n_files": np.array(len(self.files)),
        }
        for i, (data, fmt) in enumerate(self.files):
            arrays[f"data_{i}"] = np.frombuffer(data, dtype=np.uint8)
            arrays[f"format_{i}"] = np.array(fmt)
        if self.intrinsics is not None:
            arrays["intrinsics"] = np.asarray(self.intrinsics, dtype=np.float64)
        if self.poses is not None:
            arrays["poses"] = np.asarray(self.poses, dtype=np.float64)
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> CloudUpload:
        """The upload a stored bundle holds."""
        try:
            z = np.load(io.BytesIO(data), allow_pickle=False)
            n = int(z["n_files"])
            files = tuple((z[f"data_{i}"].tobytes(), str(z[f"format_{i}"])) for i in range(n))
            intr = None
            if "intrinsics" in z:
                fx, fy, cx, cy = (float(x) for x in z["intrinsics"])
                intr = (fx, fy, cx, cy)
            poses = (tuple(tuple(tuple(float(x) for x in row) for row in p)
                           for p in z["poses"]) if "poses" in z else None)
            return cls(kind=str(z["kind"]), files=files, intrinsics=intr, poses=poses,
                       reconstruction=str(z["reconstruction"]))
        except (KeyError, ValueError, OSError) as exc:
            raise PointCloudError(f"stored point-cloud bundle is unreadable: {exc}",
                                  reason="unparsable") from None


def check_depth_cameras(intrinsics: Sequence[float], poses: Sequence[np.ndarray]) -> None:
    """Validate the cameras of depth images (cheap; ``PointCloudError`` when bad)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    pc.Intrinsics(fx, fy, cx, cy)
    for p in poses:
        pc.check_pose(p)


def read_cloud_upload(upload: CloudUpload, *, max_points: int = pc.MAX_POINTS) -> pc.PointCloud:
    """The observed points of an upload, every view in the world frame, normals estimated."""
    if upload.kind == "cloud":
        (data, fmt), = upload.files
        cloud = pc.read_cloud(data, fmt, max_points=max_points)
    elif upload.kind == "depth":
        if upload.intrinsics is None or upload.poses is None or len(upload.poses) != len(
                upload.files):
            raise PointCloudError("depth images need intrinsics and one camera pose each",
                                  reason="invalid_pose")
        fx, fy, cx, cy = upload.intrinsics
        intr = pc.Intrinsics(fx, fy, cx, cy)
        views = [pc.cloud_from_depth(pc.read_depth(data, fmt), intr, np.asarray(pose),
                                     max_points=max_points)
                 for (data, fmt), pose in zip(upload.files, upload.poses, strict=True)]
        cloud = pc.fuse(views, max_points=max_points)
    else:
        raise PointCloudError(f"unknown point-cloud upload kind {upload.kind!r}",
                              reason="unparsable")
    return pc.estimate_normals(cloud) if cloud.normals is None else cloud


@dataclass(frozen=True, eq=False)
class LoadedUpload:
    """A stored input, read: the mesh to adapt to and, for a cloud, how it was reconstructed."""

    mesh: Mesh
    cloud: pc.PointCloud | None = None
    reconstruction: pc.Reconstruction | None = None


POISSON_DEPTH = pc.POISSON_DEPTH
"""Octree depth of the service's Poisson solves (:data:`graspcore.pointcloud.POISSON_DEPTH`)."""

RECONSTRUCTION_CACHE_SIZE = 2
"""Reconstructed cloud uploads a process keeps (by bundle hash, limits and depth). Small: an
entry holds the cloud too (up to ``MAX_POINTS`` points with normals, about 110 MB), and a job
needs only its own."""
_RECONSTRUCTED: OrderedDict[tuple[str, MeshLimits, int], LoadedUpload] = OrderedDict()
_LOCK = threading.Lock()
reconstructions_run = 0
"""How many reconstructions this process ran (the cache's misses; tests read it)."""


def load_upload(data: bytes, fmt: str, limits: MeshLimits) -> LoadedUpload:
    """Read a stored input (see the module docstring); errors are typed GraspErrors.

    A cloud bundle read before in this process (same bytes, same limits) is not reconstructed
    again; the cached :class:`LoadedUpload` is returned (its arrays are read-only).
    """
    if fmt != CLOUD_FORMAT:
        return LoadedUpload(load_mesh(data, fmt, max_faces=limits.max_faces,
                                      max_vertices=limits.max_vertices,
                                      max_bytes=limits.max_bytes))
    key = (hashlib.sha256(data).hexdigest(), limits, POISSON_DEPTH)
    with _LOCK:
        hit = _RECONSTRUCTED.get(key)
        if hit is not None:
            _RECONSTRUCTED.move_to_end(key)
            return hit
    loaded = _reconstruct_upload(data, limits)
    with _LOCK:
        _RECONSTRUCTED[key] = loaded
        while len(_RECONSTRUCTED) > RECONSTRUCTION_CACHE_SIZE:
            _RECONSTRUCTED.popitem(last=False)
    return loaded


def clear_reconstruction_cache() -> None:
    """Forget this process's cached reconstructions (tests)."""
    with _LOCK:
        _RECONSTRUCTED.clear()


def _reconstruct_upload(data: bytes, limits: MeshLimits) -> LoadedUpload:
    global reconstructions_run
    upload = CloudUpload.from_bytes(data)
    cloud = read_cloud_upload(upload)
    rec = pc.reconstruct(cloud, method=upload.reconstruction, depth=POISSON_DEPTH)
    reconstructions_run += 1
    if rec.mesh.n_faces > limits.max_faces or rec.mesh.n_vertices > limits.max_vertices:
        raise PointCloudError(f"the reconstructed surface has {rec.mesh.n_faces} faces, more "
                              f"than the limit of {limits.max_faces}", reason="too_large")
    return LoadedUpload(rec.mesh, cloud, rec)
