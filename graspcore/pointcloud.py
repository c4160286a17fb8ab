"""Point-cloud input: clouds and depth images from one or several views, and a reconstructed
surface that is honest about what was not seen.

A robot sees an object as a depth image or a point cloud from one or two viewpoints, not as a
watertight mesh. This module turns that input into what the rest of graspcore works on:

* **Readers** (bytes in, never a path): PLY point clouds with or without normals (trimesh's
  parser), PCD (Open3D's), ``.npy`` arrays ``(n, 3)`` or ``(n, 6)`` (points, then normals),
  and depth images: 16-bit PNG in millimetres (Pillow, which matplotlib already requires) or
  float32/float64 ``.npy`` in metres; 0, NaN and infinity mean "no return".
* **Cameras.** A pinhole :class:`Intrinsics` ``(fx, fy, cx, cy)`` in pixels and an optional
  4 x 4 ``pose``, camera to world (the camera's position and orientation in the object's or
  robot's frame; the OpenCV camera frame: x right, y down, z forward). :func:`cloud_from_depth`
  back-projects a depth image; :func:`fuse` joins several views, each point remembering its
  view and so its camera centre.
* **Normals** (:func:`estimate_normals`): the smallest principal axis of each point's ``k``
  nearest neighbours among the points of its own view (the plane fit of Hoppe et al. 1992,
  as Open3D's ``estimate_normals``, per depth image: two views of a thin wall see both its
  sides), vectorised with numpy and a scipy k-d tree, turned to face the camera that saw the point
  (toward the centroid's outside when the camera is unknown).
* **Reconstruction** (:func:`reconstruct`, needs the ``pointcloud`` extra, Open3D): screened
  Poisson (Kazhdan & Hoppe 2013) with the vertices of lowest point density trimmed, or ball
  pivoting (Bernardini et al. 1999). Poisson closes the surface where nothing was seen; the
  result says where: each vertex's and face's distance to the nearest observed point and a
  mask of the reconstructed surface that no observed point supports (farther than
  ``support`` from every point; by default 3 x the median point spacing).
* **Observed surface** (:class:`ObservedSurface`, :func:`distance_to_observed`): the distance
  of any point (a grasp contact) to the nearest observed point.
* **Rendering** for tests and benchmarks (:func:`render_depth`, :func:`look_at`,
  :func:`ring_poses`): depth images of a mesh by ray casting (Open3D's Embree scene when
  installed, trimesh otherwise), with Gaussian depth noise.

Sizes are capped like every other input (:data:`MAX_POINTS`, :data:`MAX_DEPTH_PIXELS`);
reconstruction first thins the cloud to :data:`MAX_RECONSTRUCTION_POINTS` on a voxel grid,
so memory stays bounded. Every refusal is a :class:`~graspcore.errors.PointCloudError`.
Open3D is imported only inside the functions that need it; graspcore and the mesh path work
without it.
"""

from __future__ import annotations

import io
import math
import re
import tempfile
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from graspcore.errors import MeshError, PointCloudError
from graspcore.mesh import Mesh
from graspcore.typed import BoolArray, FloatArray, IntArray, readonly

CLOUD_FORMATS: tuple[str, ...] = ("ply", "pcd", "npy")
"""Point-cloud file formats :func:`read_cloud` accepts."""
DEPTH_FORMATS: tuple[str, ...] = ("png", "npy")
"""Depth-image formats :func:`read_depth` accepts (PNG: 16-bit millimetres; npy: metres)."""

MAX_POINTS = 2_000_000
"""Most points a cloud (or the fusion of several views) may hold."""
MAX_DEPTH_PIXELS = 4096 * 4096
"""Most pixels a depth image may hold."""
MAX_BYTES = 64 * 1024 * 1024
"""Most bytes of an uploaded cloud or depth image."""
MAX_RECONSTRUCTION_POINTS = 60_000
"""Clouds are thinned on a voxel grid to at most this many points before reconstruction."""

PNG_DEPTH_SCALE = 0.001
"""Metres per unit of a 16-bit PNG depth image (millimetres)."""

_PLY_VERTEX = re.compile(rb"^element\s+vertex\s+(\d+)\s*$", re.MULTILINE)
_PCD_POINTS = re.compile(rb"^POINTS\s+(\d+)\s*$", re.MULTILINE)


# -- cameras --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera intrinsics in pixels (OpenCV convention: pixel ``(u, v)`` = column, row).

    A camera-frame point ``(x, y, z)`` projects to ``u = fx x / z + cx``, ``v = fy y / z + cy``.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise PointCloudError(f"intrinsics {name} must be a finite number, got {v!r}",
                                      reason="invalid_intrinsics")
        if self.fx <= 0 or self.fy <= 0:
            raise PointCloudError(f"focal lengths must be positive, got fx={self.fx}, "
                                  f"fy={self.fy}", reason="invalid_intrinsics")

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float) -> Intrinsics:
        """Square pixels, principal point at the centre, ``fov_deg`` horizontal field of view."""
        if not 0 < fov_deg < 180:
            raise PointCloudError(f"field of view must lie in (0, 180) degrees, got {fov_deg}",
                                  reason="invalid_intrinsics")
        f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
        return cls(f, f, (width - 1) / 2, (height - 1) / 2, int(width), int(height))

    def to_json(self) -> dict[str, Any]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}


BENCH_CAMERA = Intrinsics.from_fov(640, 480, 60.0)
"""The benchmark's camera: 640 x 480, 60 degrees horizontal field of view."""


def check_pose(pose: np.ndarray | Sequence[Sequence[float]] | None) -> FloatArray:
    """A validated (4, 4) rigid camera-to-world pose (the identity when ``None``)."""
    if pose is None:
        return np.eye(4)
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4) or not np.isfinite(p).all():
        raise PointCloudError(f"camera pose must be a finite 4x4 matrix, got shape {p.shape}",
                              reason="invalid_pose")
    r = p[:3, :3]
    if (not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0
            or not np.allclose(p[3], [0, 0, 0, 1])):
        raise PointCloudError("camera pose must be rigid: a rotation (orthonormal, det +1), a "
                              "translation and a last row 0 0 0 1", reason="invalid_pose")
    return p


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """(4, 4) camera-to-world pose of a camera at ``eye`` looking at ``target`` (OpenCV frame:
    z forward, x right, y down, with ``up`` pointing up in the image)."""
    e, t, u = (np.asarray(x, dtype=np.float64) for x in (eye, target, up))
    z = t - e
    z /= np.linalg.norm(z)
    x = np.cross(z, u)
    if np.linalg.norm(x) < 1e-9:  # looking along up: any sideways axis
        x = np.cross(z, [1.0, 0, 0] if abs(z[0]) < 0.9 else [0, 1.0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, e
    return pose


def ring_poses(center: ArrayLike, *, distance: float = 0.5, n: int = 8,
               elevation_deg: float = 30.0, azimuth0_deg: float = 0.0) -> FloatArray:
    """(n, 4, 4) poses of cameras ``distance`` from ``center``, evenly around it in azimuth, at
    ``elevation_deg`` above the horizontal plane, all looking at ``center``."""
    c = np.asarray(center, dtype=np.float64)
    el = math.radians(elevation_deg)
    out = []
    for k in range(n):
        az = math.radians(azimuth0_deg) + 2 * math.pi * k / n
        eye = c + distance * np.array([math.cos(el) * math.cos(az),
                                       math.cos(el) * math.sin(az), math.sin(el)])
        out.append(look_at(eye, c))
    return np.array(out)


# -- the cloud ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PointCloud:
    """Observed points with optional normals and the view each came from.

    Attributes
    ----------
    points : (n, 3) float64
    normals : (n, 3) float64 or None
        Unit normals facing the camera (outward for a surface seen from outside).
    view : (n,) int64
        Index of the view (into ``cameras``) that saw each point.
    cameras : (v, 3) float64
        Camera centre of each view; NaN where unknown (a cloud file).
    """

    points: FloatArray
    normals: FloatArray | None
    view: IntArray
    cameras: FloatArray

    def __len__(self) -> int:
        return len(self.points)

    @classmethod
    def from_arrays(cls, points: np.ndarray, normals: np.ndarray | None = None,
                    camera: ArrayLike | None = None, *,
                    max_points: int = MAX_POINTS) -> PointCloud:
        """Validate ``points (n, 3)`` (and ``normals (n, 3)``) into a one-view cloud."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise PointCloudError(f"a cloud needs (n, 3) points, got shape {p.shape}",
                                  reason="empty")
        if len(p) > max_points:
            raise PointCloudError(f"cloud has {len(p)} points, more than the limit of "
                                  f"{max_points}", reason="too_many_points")
        if not np.isfinite(p).all():
            raise PointCloudError(f"{int((~np.isfinite(p).all(axis=1)).sum())} points have NaN "
                                  "or infinite coordinates", reason="non_finite")
        n = None
        if normals is not None:
            n = np.asarray(normals, dtype=np.float64)
            if n.shape != p.shape or not np.isfinite(n).all():
                raise PointCloudError("normals must be finite and shaped like the points",
                                      reason="non_finite")
            length = np.linalg.norm(n, axis=1, keepdims=True)
            n = np.divide(n, length, out=np.zeros_like(n), where=length > 1e-12)
            n = readonly(n) if (length > 1e-12).all() else None  # unusable normals: estimate
        cam = np.full((1, 3), np.nan) if camera is None else np.asarray(
            camera, dtype=np.float64).reshape(1, 3)
        return cls(readonly(p.copy()), n, readonly(np.zeros(len(p), dtype=np.int64)),
                   readonly(cam))


def _too_large(data: bytes, max_bytes: int) -> None:
    if len(data) > max_bytes:
        raise PointCloudError(f"upload is {len(data)} bytes, more than the limit of {max_bytes}",
                              reason="too_large")


def _fmt(file_type: str | None, allowed: tuple[str, ...], what: str) -> str:
    fmt = (file_type or "").strip().lower().lstrip(".")
    if fmt not in allowed:
        raise PointCloudError(f"unsupported {what} format {file_type!r}; accepted: "
                              f"{', '.join(allowed)}", reason="unsupported_format")
    return fmt


def _load_npy(data: bytes) -> np.ndarray:
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as exc:  # any parser failure is the file's fault
        raise PointCloudError(f"cannot parse npy data: {exc}", reason="unparsable") from None
    if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.number):
        raise PointCloudError("npy data must hold one numeric array", reason="unparsable")
    return arr


def read_cloud(data: bytes, file_type: str, *, max_points: int = MAX_POINTS,
               max_bytes: int = MAX_BYTES) -> PointCloud:
    """Read a point cloud from bytes in an explicitly named format.

    Parameters
    ----------
    data : bytes
    file_type : {"ply", "pcd", "npy"}
        PLY and PCD with or without normals (ASCII or binary); ``npy`` holds an ``(n, 3)``
        array of points or ``(n, 6)`` of points then normals, in metres.
    max_points, max_bytes : int

    Returns
    -------
    PointCloud
        One view with an unknown camera (NaN centre).

    Raises
    ------
    PointCloudError
        ``unsupported_format``, ``unparsable``, ``empty``, ``non_finite``, ``too_many_points``,
        ``too_large``; ``unavailable`` for PCD without the ``pointcloud`` extra.
    """
    fmt = _fmt(file_type, CLOUD_FORMATS, "point-cloud")
    data = bytes(data)
    if not data.strip():
        raise PointCloudError("point-cloud data is empty", reason="empty")
    _too_large(data, max_bytes)
    normals = None
    if fmt == "npy":
        arr = _load_npy(data)
        if arr.ndim != 2 or arr.shape[1] not in (3, 6):
            raise PointCloudError(f"npy cloud must be (n, 3) or (n, 6), got {arr.shape}",
                                  reason="unparsable")
        if len(arr) > max_points:
            raise PointCloudError(f"cloud has {len(arr)} points, more than the limit of "
                                  f"{max_points}", reason="too_many_points")
        points = arr[:, :3]
        normals = arr[:, 3:] if arr.shape[1] == 6 else None
    else:
        header = data[: 8192]
        m = (_PLY_VERTEX if fmt == "ply" else _PCD_POINTS).search(header)
        if m and int(m.group(1)) > max_points:
            raise PointCloudError(f"cloud declares {int(m.group(1))} points, more than the "
                                  f"limit of {max_points}", reason="too_many_points")
        points, normals = _read_ply(data) if fmt == "ply" else _read_pcd(data)
    return PointCloud.from_arrays(points, normals, max_points=max_points)


def _read_ply(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded: Any = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
        points = np.asarray(loaded.vertices, dtype=np.float64)
    except Exception as exc:
        raise PointCloudError(f"cannot parse ply data: {exc}", reason="unparsable") from None
    normals = None
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    names = (set(raw) if isinstance(raw, dict)  # ASCII: a dict of columns; binary: records
             else set(getattr(getattr(raw, "dtype", None), "names", None) or ()))
    if raw is not None and {"nx", "ny", "nz"} <= names:
        normals = np.column_stack([np.asarray(raw[k], dtype=np.float64).ravel()
                                   for k in ("nx", "ny", "nz")])
    elif getattr(loaded, "faces", None) is not None and len(loaded.faces):
        normals = np.asarray(loaded.vertex_normals, dtype=np.float64)  # a mesh given as a cloud
    return points, normals


def open3d() -> Any:
    """The ``open3d`` module, or ``PointCloudError("unavailable")`` when it is not installed."""
    try:
        import open3d as o3d
    except (ImportError, OSError) as exc:  # OSError: a missing system library (libusb)
        raise PointCloudError(
            f"this needs the optional 'pointcloud' extra (Open3D): {exc}", reason="unavailable"
        ) from None
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def _read_pcd(data: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    o3d = open3d()
    with tempfile.TemporaryDirectory(prefix="graspdb-pcd-") as tmp:
        path = Path(tmp) / "cloud.pcd"
        path.write_bytes(data)
        pc = o3d.io.read_point_cloud(str(path), format="pcd")
    points = np.asarray(pc.points, dtype=np.float64)
    if len(points) == 0:
        raise PointCloudError("pcd data holds no readable points", reason="unparsable")
    normals = np.asarray(pc.normals, dtype=np.float64) if pc.has_normals() else None
    return points, normals


def read_depth(data: bytes, file_type: str, *, max_pixels: int = MAX_DEPTH_PIXELS,
               max_bytes: int = MAX_BYTES, png_scale: float = PNG_DEPTH_SCALE) -> FloatArray:
    """Read a depth image: ``(h, w)`` float64 metres along the camera's z, 0 where nothing.

    ``png``: 16-bit greyscale, one unit = ``png_scale`` m (millimetres), 0 = no return.
    ``npy``: a 2-D float array in metres; NaN, infinity and values <= 0 mean no return.
    """
    fmt = _fmt(file_type, DEPTH_FORMATS, "depth-image")
    data = bytes(data)
    if not data.strip():
        raise PointCloudError("depth-image data is empty", reason="empty")
    _too_large(data, max_bytes)
    if fmt == "npy":
        depth = _load_npy(data)
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
            raise PointCloudError(f"npy depth must be a 2-D float array in metres, got "
                                  f"{depth.dtype} {depth.shape}", reason="unparsable")
        depth = depth.astype(np.float64)
    else:
        from PIL import Image

        try:
            img = Image.open(io.BytesIO(data), formats=["PNG"])
            w, h = img.size
            if w * h > max_pixels:
                raise PointCloudError(f"depth image has {w}x{h} pixels, more than the limit "
                                      f"of {max_pixels}", reason="too_large")
            if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise PointCloudError(f"PNG depth must be 16-bit greyscale (millimetres), got "
                                      f"mode {img.mode}", reason="unparsable")
            raw = np.asarray(img, dtype=np.float64)
        except PointCloudError:
            raise
        except Exception as exc:
            raise PointCloudError(f"cannot parse png data: {exc}", reason="unparsable") from None
        depth = raw * png_scale
    if depth.size > max_pixels:
        raise PointCloudError(f"depth image has {depth.size} pixels, more than the limit of "
                              f"{max_pixels}", reason="too_large")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    if not (depth > 0).any():
        raise PointCloudError("depth image has no valid depth", reason="empty")
    return depth


def encode_depth_png(depth: np.ndarray, *, png_scale: float = PNG_DEPTH_SCALE) -> bytes:
    """A depth image in metres (0 = nothing) as 16-bit PNG bytes in units of ``png_scale``."""
    from PIL import Image

    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    units = np.clip(np.round(d / png_scale), 0, 65535).astype(np.uint16)
    buf = io.BytesIO()
    Image.fromarray(units).save(buf, format="PNG")
    return buf.getvalue()


def back_project(depth: np.ndarray, intrinsics: Intrinsics,
                 pose: np.ndarray | None = None) -> tuple[FloatArray, IntArray]:
    """Points of a depth image in the world frame, and the pixel of each.

    Parameters
    ----------
    depth : (h, w) float
        Metres along the camera's z axis; 0 or non-finite where nothing was seen.
    intrinsics : Intrinsics
    pose : (4, 4) float, optional
        Camera-to-world pose (identity: points in the camera frame).

    Returns
    -------
    points : (k, 3) float64
    pixels : (k, 2) int64
        ``(row, column)`` of each point.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise PointCloudError(f"depth must be a 2-D image, got shape {d.shape}",
                              reason="unparsable")
    t = check_pose(pose)
    rows, cols = np.nonzero(np.isfinite(d) & (d > 0))
    z = d[rows, cols]
    cam = np.column_stack([(cols - intrinsics.cx) * z / intrinsics.fx,
                           (rows - intrinsics.cy) * z / intrinsics.fy, z])
    return cam @ t[:3, :3].T + t[:3, 3], np.column_stack([rows, cols]).astype(np.int64)


def cloud_from_depth(depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray | None = None,
                     *, max_points: int = MAX_POINTS) -> PointCloud:
    """One view's cloud from a depth image, remembering the camera centre."""
    points, _ = back_project(depth, intrinsics, pose)
    if len(points) == 0:
        raise PointCloudError("depth image has no valid depth", reason="empty")
    return PointCloud.from_arrays(points, camera=check_pose(pose)[:3, 3], max_points=max_points)


def fuse(clouds: Sequence[PointCloud], *, max_points: int = MAX_POINTS) -> PointCloud:
    """Several views (already in one world frame) as one cloud; views keep their cameras.

    Normals are kept only when every view has them.
    """
    if not clouds:
        raise PointCloudError("no views to fuse", reason="empty")
    total = sum(len(c) for c in clouds)
    if total > max_points:
        raise PointCloudError(f"the views hold {total} points, more than the limit of "
                              f"{max_points}", reason="too_many_points")
    offsets = np.cumsum([0] + [len(c.cameras) for c in clouds])
    normals = (np.concatenate([c.normals for c in clouds if c.normals is not None])
               if all(c.normals is not None for c in clouds) else None)
    return PointCloud(
        points=readonly(np.concatenate([c.points for c in clouds])),
        normals=None if normals is None else readonly(normals),
        view=readonly(np.concatenate([c.view + o for c, o in zip(clouds, offsets, strict=False)])),
        cameras=readonly(np.concatenate([c.cameras for c in clouds])),
    )


def voxel_indices(points: np.ndarray, voxel: float) -> IntArray:
    """Indices of one point per occupied voxel of side ``voxel`` (the first in input order)."""
    p = np.asarray(points, dtype=np.float64)
    keys = np.floor((p - p.min(axis=0)) / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first).astype(np.int64)


def thin(cloud: PointCloud, max_points: int) -> PointCloud:
    """``cloud`` thinned on a voxel grid to at most ``max_points`` (unchanged when smaller)."""
    if len(cloud) <= max_points:
        return cloud
    extent = float(np.ptp(cloud.points, axis=0).max())
    voxel = extent / 512
    keep = voxel_indices(cloud.points, voxel)
    while len(keep) > max_points:
        voxel *= 1.25
        keep = voxel_indices(cloud.points, voxel)
    return _subset(cloud, keep)


def _subset(cloud: PointCloud, keep: np.ndarray) -> PointCloud:
    return PointCloud(
        points=readonly(cloud.points[keep]),
        normals=None if cloud.normals is None else readonly(cloud.normals[keep]),
        view=readonly(cloud.view[keep]),
        cameras=cloud.cameras,
    )


def spacing(points: np.ndarray) -> float:
    """Median distance from a point to its nearest neighbour (a sample of at most 5000)."""
    p = np.asarray(points, dtype=np.float64)
    idx = np.random.default_rng(0).choice(len(p), size=min(len(p), 5000), replace=False)
    d, _ = cKDTree(p).query(p[idx], k=2)
    return float(np.median(d[:, 1]))


# -- normals --------------------------------------------------------------------------------------
def _plane_normals(p: np.ndarray, k: int, chunk: int,
                   query: np.ndarray | None = None) -> FloatArray:
    """Unoriented normals at ``query`` (default: ``p`` itself), fitted to ``p``: the
    smallest-eigenvalue eigenvector of the covariance of each query point's ``k`` nearest
    points of ``p`` (in chunks of ``chunk`` points)."""
    k = int(min(max(k, 3), len(p)))
    tree = cKDTree(p)
    qs = p if query is None else query
    normals = np.empty_like(qs)
    for s in range(0, len(qs), chunk):
        q = qs[s: s + chunk]
        _, nb = tree.query(q, k=k)
        x = p[nb] - p[nb].mean(axis=1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", x, x)
        _, vecs = np.linalg.eigh(cov)
        normals[s: s + chunk] = vecs[:, :, 0]
    return normals


def estimate_normals(cloud: PointCloud, *, k: int = 20, chunk: int = 50_000,
                     per_view: bool = True) -> PointCloud:
    """``cloud`` with unit normals from local plane fits, facing the camera that saw each point.

    The normal is the eigenvector of the smallest eigenvalue of the covariance of the point's
    ``k`` nearest neighbours. With ``per_view`` (the default) the neighbours are taken among
    the points of the same view (each view with at least ``k`` points; smaller views use the
    whole cloud): two views of a thin wall see its two sides a few millimetres apart, and a
    neighbourhood mixing both sheets tilts or flips the fitted plane (two opposite depth
    views of a mug: 15 % of the normals more than 30 degrees off against 6 % per view,
    bench/results/real_input.md). It is turned toward the camera centre of the point's view;
    for a view without a known camera, away from the cloud's centroid. Existing normals are
    replaced. Works in chunks of ``chunk`` points (bounded memory).
    """
    p = cloud.points
    if len(p) < 3:
        raise PointCloudError("at least 3 points are needed to estimate normals",
                              reason="empty")
    view = np.asarray(cloud.view)
    kk = int(min(max(k, 3), len(p)))
    counts = np.bincount(view)
    own = per_view and len(counts) > 1 and bool((counts >= kk).any())
    if own:
        normals = np.empty_like(p)
        small = np.isin(view, np.flatnonzero(counts < kk))
        for v in np.flatnonzero(counts >= kk):
            members = np.flatnonzero(view == v)
            normals[members] = _plane_normals(p[members], kk, chunk)
        if small.any():
            normals[small] = _plane_normals(p, kk, chunk, p[small])
    else:
        normals = _plane_normals(p, kk, chunk)
    cams = cloud.cameras[cloud.view]
    known = np.asarray(np.isfinite(cams).all(axis=1))
    toward = np.where(known[:, None], cams - p, p - p.mean(axis=0))
    flip = np.einsum("ij,ij->i", normals, toward) < 0
    normals[flip] *= -1
    return PointCloud(cloud.points, readonly(normals), cloud.view, cloud.cameras)


# -- observed surface -----------------------------------------------------------------------------
class ObservedSurface:
    """The observed points, for distance queries (build once, query many times).

    Parameters
    ----------
    points : (n, 3) float or PointCloud
    """

    def __init__(self, points: PointCloud | np.ndarray) -> None:
        p = points.points if isinstance(points, PointCloud) else np.asarray(points, float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise PointCloudError("no observed points", reason="empty")
        self.points = readonly(np.array(p, dtype=np.float64))
        self._tree = cKDTree(self.points)

    def distance(self, points: np.ndarray) -> FloatArray:
        """(q,) distance from each of ``points (q, 3)`` to the nearest observed point."""
        q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        d, _ = self._tree.query(q)
        return np.asarray(d, dtype=np.float64)


def distance_to_observed(observed: PointCloud | np.ndarray, points: np.ndarray) -> FloatArray:
    """(q,) distance from each of ``points (q, 3)`` (grasp contacts) to the nearest observed
    point (one-shot form of :class:`ObservedSurface`)."""
    return ObservedSurface(observed).distance(points)


# -- reconstruction -------------------------------------------------------------------------------
RECONSTRUCTION_METHODS: tuple[str, ...] = ("poisson", "ball_pivoting")

POISSON_DEPTH = 6
"""Default octree depth of the Poisson solve: 64^3 cells over the cloud's bounding box (about
2.5 mm for a mug seen from 0.5 m). Depth 8 costs about 2.5x the CPU time and gives 3x the
vertices, which the pipeline then pays for too (bench/results/real_input.md)."""


@dataclass(frozen=True)
class Reconstruction:
    """A surface reconstructed from a cloud, with what no observed point supports.

    Attributes
    ----------
    mesh : Mesh
        The cleaned reconstructed surface (metres, the cloud's frame).
    vertex_distance : (n,) float64
        Distance of each vertex to the nearest observed point.
    vertex_unobserved : (n,) bool
        ``vertex_distance > support``: surface invented by the reconstruction.
    face_unobserved : (m,) bool
        Faces whose centroid is farther than ``support`` from every observed point.
    support : float
        The distance threshold (m).
    observed_share : float
        Share of the surface area on observed faces, in [0, 1].
    method : str
    points_used : int
        Points after thinning.
    seconds : float
    """

    mesh: Mesh
    vertex_distance: FloatArray
    vertex_unobserved: BoolArray
    face_unobserved: BoolArray
    support: float
    observed_share: float
    method: str
    points_used: int
    seconds: float

    def to_json(self) -> dict[str, Any]:
        return {"method": self.method, "vertices": self.mesh.n_vertices,
                "faces": self.mesh.n_faces, "support": self.support,
                "observed_share": self.observed_share,
                "unobserved_vertices": int(self.vertex_unobserved.sum()),
                "points_used": self.points_used, "seconds": self.seconds}


def reconstruct(cloud: PointCloud, *, method: str = "poisson", depth: int = POISSON_DEPTH,
                density_quantile: float = 0.02, support: float | None = None,
                max_points: int = MAX_RECONSTRUCTION_POINTS,
                observed: PointCloud | np.ndarray | None = None) -> Reconstruction:
    """Reconstruct a triangle surface from ``cloud`` (needs the ``pointcloud`` extra).

    Parameters
    ----------
    cloud : PointCloud
        Normals are estimated (facing the cameras) when missing.
    method : {"poisson", "ball_pivoting"}
        Screened Poisson (closes the surface, also where nothing was seen; the vertices of the
        lowest ``density_quantile`` of point density are trimmed) or ball pivoting with radii
        1, 2 and 4 times the point spacing (only where points are; holes stay open).
    depth : int
        Octree depth of the Poisson solve (:data:`POISSON_DEPTH`; 8: 256^3 cells over the
        bounding box).
    support : float, optional
        Distance (m) beyond which the surface counts as unobserved; default 3 x the median
        point spacing.
    max_points : int
        The cloud is thinned on a voxel grid to at most this many points first.
    observed : PointCloud or (k, 3) array, optional
        The points that count as seen when the masks are computed (default: ``cloud``). Pass
        the views' own cloud when ``cloud`` was completed (:func:`complete_by_revolution`):
        the completion then shapes the surface but does not count as observed.

    Raises
    ------
    PointCloudError
        ``unavailable`` without Open3D; ``reconstruction_failed`` when no usable surface comes
        out; ``empty`` for fewer than 20 points.
    """
    if method not in RECONSTRUCTION_METHODS:
        raise PointCloudError(f"method must be one of {', '.join(RECONSTRUCTION_METHODS)}, got "
                              f"{method!r}", reason="invalid_params")
    if len(cloud) < 20:
        raise PointCloudError(f"{len(cloud)} points are too few to reconstruct a surface",
                              reason="empty")
    o3d = open3d()
    t0 = time.perf_counter()
    used = thin(cloud, max_points)
    if used.normals is None:
        used = estimate_normals(used)
    h = spacing(used.points)
    thr = float(support) if support is not None else 3.0 * h
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(used.points)))
    pcd.normals = o3d.utility.Vector3dVector(np.array(used.normals))
    if method == "poisson":
        tm, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=int(depth), scale=1.1, linear_fit=False, n_threads=1)
        dens = np.asarray(dens)
        if len(dens):
            tm.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    else:
        radii = o3d.utility.DoubleVector([h, 2 * h, 4 * h])
        tm = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pcd, radii)
    vertices = np.asarray(tm.vertices, dtype=np.float64)
    faces = np.asarray(tm.triangles, dtype=np.int64)
    from graspcore.mesh_io import mesh_from_arrays

    try:
        mesh = mesh_from_arrays(vertices, faces)
    except MeshError as exc:
        raise PointCloudError(f"{method} reconstruction gave no usable surface: {exc}",
                              reason="reconstruction_failed") from None
    seen = ObservedSurface(cloud if observed is None else observed)
    vd = seen.distance(mesh.vertices)
    centers = mesh.vertices[mesh.faces].mean(axis=1)
    fu = seen.distance(centers) > thr
    area = mesh.face_areas
    return Reconstruction(
        mesh=mesh,
        vertex_distance=readonly(vd),
        vertex_unobserved=readonly(vd > thr),
        face_unobserved=readonly(fu),
        support=thr,
        observed_share=float(area[~fu].sum() / area.sum()),
        method=method,
        points_used=len(used),
        seconds=time.perf_counter() - t0,
    )


# -- completion by symmetry -----------------------------------------------------------------------
@dataclass(frozen=True)
class Revolution:
    """A surface-of-revolution fit of a cloud (:func:`fit_revolution`).

    Attributes
    ----------
    center : (3,) float64
        A point on the axis (m).
    axis : (3,) float64
        Unit axis direction (the up axis given to the fit).
    residual : float
        Median distance (m) of the inliers' normal lines to the axis.
    inlier_share : float
        Share of the points whose normal line passes within ``tolerance`` of the axis.
    rotational_share : float
        Share of the points on profile cells seen over at least ``min_arc_deg`` of azimuth
        (the ones revolved).
    added : int
        Points the completion added.
    tilt_deg : float or None
        :func:`complete_by_revolution`: angle between the given up axis and the direction
        fitted freely (:func:`fit_axis_direction`); None when not checked.
    fitted : bool
        The completion revolved about the freely fitted direction instead of the given axis
        (the cloud's axis of revolution is tilted; the camera pose does not stand it upright).
    azimuth_gap_deg : float or None
        :func:`complete_by_revolution`: median, over the profile cells seen over a wide arc
        by one view (each view's points on their own), of the largest gap (degrees of azimuth)
        *within* the arc the cell's points cover; None when no cell was.
    round : bool
        ``azimuth_gap_deg`` is at most :data:`ROUND_GAP_DEG`: the cloud looks like a surface
        of revolution. When it is not, nothing was revolved (``added`` 0).
    """

    center: FloatArray
    axis: FloatArray
    residual: float
    inlier_share: float
    rotational_share: float = 0.0
    added: int = 0
    tilt_deg: float | None = None
    fitted: bool = False
    azimuth_gap_deg: float | None = None
    round: bool = True

    def to_json(self) -> dict[str, Any]:
        return {"center": [float(x) for x in self.center], "axis": [float(x) for x in self.axis],
                "residual": self.residual, "inlier_share": self.inlier_share,
                "rotational_share": self.rotational_share, "added": self.added,
                "tilt_deg": self.tilt_deg, "fitted": self.fitted,
                "azimuth_gap_deg": self.azimuth_gap_deg, "round": self.round}


def _axis_frame(axis: np.ndarray) -> FloatArray:
    """(3, 3) rows e1, e2, axis: an orthonormal frame whose third row is ``axis``."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(a, e1), a])


def fit_revolution(cloud: PointCloud, *, axis: ArrayLike = (0.0, 0.0, 1.0),
                   tolerance: float | None = None, rounds: int = 5) -> Revolution:
    """Fit an axis of revolution of direction ``axis`` to a cloud with normals.

    On a surface of revolution every normal line meets the axis (the normal lies in the plane
    through the point and the axis). With the direction known (a camera pose puts the cloud in
    the world frame, whose +z is up), the axis's position is the 2-D point, in the plane normal
    to ``axis``, that the projected normal lines pass closest to: a linear least-squares
    problem, weighted by how horizontal each normal is and re-solved ``rounds`` times on the
    lines within a band of the current estimate that narrows from 4 x to 1 x ``tolerance``
    (default 2 x the point spacing), so a handle or a spout does not pull it.

    Raises
    ------
    PointCloudError
        ``empty`` without normals or with fewer than 20 points.
    """
    if cloud.normals is None or len(cloud) < 20:
        raise PointCloudError("fitting an axis of revolution needs at least 20 points with "
                              "normals", reason="empty")
    frame = _axis_frame(np.asarray(axis, dtype=np.float64))
    p = cloud.points @ frame.T
    n = cloud.normals @ frame.T
    nxy = n[:, :2]
    w = np.linalg.norm(nxy, axis=1)
    ok = w > 0.3  # normals along the axis (a lid, a base) say nothing about its position
    if ok.sum() < 10:
        raise PointCloudError("too few points with a normal across the axis to fit it",
                              reason="empty")
    d = nxy / np.maximum(w, 1e-12)[:, None]
    # line through p_xy with direction d: distance of c to it = |d x (c - p)| =
    # |d_x c_y - d_y c_x - (d_x p_y - d_y p_x)|
    a = np.stack([-d[:, 1], d[:, 0]], axis=1)
    b = d[:, 0] * p[:, 1] - d[:, 1] * p[:, 0]
    tol = float(tolerance) if tolerance is not None else 2.0 * spacing(cloud.points)
    use = ok.copy()
    c = np.zeros(2)
    for j in range(max(rounds, 1)):
        if use.sum() < 10:
            break
        c = np.linalg.lstsq(a[use] * w[use, None], b[use] * w[use], rcond=None)[0]
        # the band narrows from 4 x to 1 x tolerance: the first rounds drop the lines of a
        # handle or spout far off the axis, the last the ones that still pull it a little
        use = ok & (np.abs(a @ c - b) < tol * max(1.0, 4.0 - j))
    res = np.abs(a @ c - b)
    inl = ok & (res < tol)
    z0 = float(p[:, 2].mean())
    center = np.array([c[0], c[1], z0]) @ frame
    return Revolution(center=readonly(center), axis=readonly(frame[2].copy()),
                      residual=float(np.median(res[inl])) if inl.any() else float("inf"),
                      inlier_share=float(inl.mean()))


ROUND_GAP_DEG = 35.0
""":func:`complete_by_revolution` revolves nothing when the median gap inside its wide-arc
profile cells' arcs exceeds this (degrees): on a surface of revolution the points of one cell
(one height, one distance from the axis) lie along one arc, broken only by noise (medians of
12-15 degrees on the generated bottle and glass and the YCB cup, one view each); on a
flat-sided object the same distance from the axis is met on each side of a face's middle, two
arcs with the face between them (57-82 degrees on the YCB bleach and mustard bottles, whose
revolved rings lay up to 18 mm off their true surface). Set from those five objects' views
(session 7), after the real-mesh bench showed the two bottles' contacts off the surface."""

AXIS_TILT_LIMIT_DEG = 10.0
""":func:`complete_by_revolution` revolves about the freely fitted direction only when it is
farther than this from the given axis (and explains the cloud clearly better)."""

AXIS_FIT_GAIN = 1.25
"""... clearly better: its fit's inlier share at least this many times the given axis's."""


def fit_axis_direction(cloud: PointCloud, *, tolerance: float | None = None,
                       rounds: int = 6) -> tuple[FloatArray, float]:
    """The direction of a cloud's axis of revolution, fitted freely (no up axis assumed).

    Every normal line of a surface of revolution meets the axis. In Plücker coordinates a
    normal line is ``(n, p x n)`` and the axis ``(a, a_bar)``; two lines meet when their
    reciprocal product ``n . a_bar + (p x n) . a`` is zero, which is linear in the axis
    (Pottmann and Randrup's line-complex fit of rotational surfaces). For unit ``a`` the best
    ``a_bar`` is a linear least-squares solution, and ``a`` the eigenvector of the smallest
    eigenvalue of the reduced 3 x 3 matrix. Re-solved ``rounds`` times on the lines within a
    band of the current axis that narrows from 4 x to 1 x ``tolerance`` (default 2 x the point
    spacing), as :func:`fit_revolution`, so a handle does not pull it.

    Returns ``(axis, inlier_share)``: the unit direction (sign: +z side up) and the share of
    the points whose normal line passes within ``tolerance`` of it.
    """
    if cloud.normals is None or len(cloud) < 20:
        raise PointCloudError("fitting an axis of revolution needs at least 20 points with "
                              "normals", reason="empty")
    p = cloud.points - cloud.points.mean(axis=0)
    n = np.asarray(cloud.normals, dtype=np.float64)
    m = np.cross(p, n)
    tol = float(tolerance) if tolerance is not None else 2.0 * spacing(cloud.points)
    use = np.ones(len(p), dtype=bool)
    a = np.array([0.0, 0.0, 1.0])
    inl = use
    for j in range(max(rounds, 1)):
        mm, nn = m[use], n[use]
        ntn = nn.T @ nn + 1e-9 * len(nn) * np.eye(3)
        mtn = mm.T @ nn
        _, vecs = np.linalg.eigh(mm.T @ mm - mtn @ np.linalg.solve(ntn, mtn.T))
        a = vecs[:, 0]
        a_bar = -np.linalg.solve(ntn, mtn.T @ a)
        across = np.linalg.norm(np.cross(n, a), axis=1)  # normals along the axis say nothing
        res = np.abs(m @ a + n @ a_bar) / np.maximum(across, 1e-6)  # ~ distance to the axis
        inl = (across > 0.3) & (res < tol)
        nxt = (across > 0.3) & (res < tol * max(1.0, 4.0 - j))
        if nxt.sum() < 20:
            break
        use = nxt
    a = a / np.linalg.norm(a)
    return readonly(a if a[2] >= 0 else -a), float(inl.mean())


def complete_by_revolution(cloud: PointCloud, *, axis: ArrayLike = (0.0, 0.0, 1.0),
                           cell: float | None = None, min_arc_deg: float = 60.0,
                           max_points: int = MAX_RECONSTRUCTION_POINTS,
                           check_axis: bool = True
                           ) -> tuple[PointCloud, Revolution]:
    """``cloud`` completed by revolving its rotational profile about the fitted axis.

    Most household objects (cups, glasses, bottles, bowls) are surfaces of revolution, of
    which one view sees about half. The axis is fitted (:func:`fit_revolution`); each point is
    put in a profile cell (height along the axis, distance from it, side of the wall its
    normal faces; cells of ``cell``, default 2 x the point spacing). A cell whose points span
    at least ``min_arc_deg`` of azimuth is rotational surface and is revolved: a ring of
    points at the cell's median radius and height, spaced like the cloud, with the cell's
    median normal turned with it. Cells seen over a narrow arc only (a handle, a spout) are
    not revolved, so the completion does not invent a ring where one was seen once. The added
    points belong to a view of their own without a camera; the result is thinned to
    ``max_points``.

    The given ``axis`` (world +z: a camera pose puts the cloud in a frame whose +z is up) is
    checked with ``check_axis``: the direction is also fitted freely
    (:func:`fit_axis_direction`), and when it is more than :data:`AXIS_TILT_LIMIT_DEG` from
    ``axis`` and its fit's inlier share is at least :data:`AXIS_FIT_GAIN` times the given
    axis's, the object does not stand along ``axis`` (a camera pose that does not stand it
    upright) and the completion revolves about the fitted direction (``fitted``, ``tilt_deg``
    in the returned fit). Otherwise the given axis is used exactly as without the check.

    A cloud that does not look like a surface of revolution (:data:`ROUND_GAP_DEG`: a cell's
    points lie on two arcs, as on a flat-sided bottle) is returned as it is, with ``round``
    false in the fit: revolving it would invent surface off the object.

    Returns the completed cloud and the fit (``added`` = points added).
    """
    if cloud.normals is None:
        cloud = estimate_normals(cloud)
    assert cloud.normals is not None
    fit = fit_revolution(cloud, axis=axis)
    if check_axis:
        given = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        free, _ = fit_axis_direction(cloud)
        tilt = float(np.degrees(np.arccos(np.clip(abs(float(free @ given)), 0.0, 1.0))))
        fit = replace(fit, tilt_deg=tilt)
        if tilt > AXIS_TILT_LIMIT_DEG:
            refit = fit_revolution(cloud, axis=free if free @ given >= 0 else -free)
            if refit.inlier_share >= AXIS_FIT_GAIN * fit.inlier_share:
                fit = replace(refit, tilt_deg=tilt, fitted=True)
    frame = np.stack([*_axis_frame(fit.axis)[:2], fit.axis])
    q = (cloud.points - fit.center) @ frame.T
    nq = cloud.normals @ frame.T
    r = np.hypot(q[:, 0], q[:, 1])
    phi = np.arctan2(q[:, 1], q[:, 0])
    er = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    n_r = np.einsum("ij,ij->i", nq[:, :2], er)
    h = spacing(cloud.points)
    size = float(cell) if cell is not None else 2.0 * h
    keys = np.stack([np.floor(q[:, 2] / size), np.floor(r / size), n_r >= 0], axis=1).astype(
        np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    bounds = np.flatnonzero(np.diff(inv[order])) + 1
    rings: list[np.ndarray] = []
    ring_normals: list[np.ndarray] = []
    rotational = np.zeros(len(cloud), dtype=bool)
    inner_gaps: list[float] = []
    min_arc = math.radians(min_arc_deg)
    for members in np.split(order, bounds):
        if len(members) < 3:
            continue
        a = np.sort(phi[members])
        gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
        if 2 * np.pi - gaps.max() < min_arc:
            continue
        rotational[members] = True
        rr, zz = float(np.median(r[members])), float(np.median(q[members, 2]))
        nr, nz = float(np.median(n_r[members])), float(np.median(nq[members, 2]))
        m = max(int(math.ceil(2 * np.pi * rr / h)), 8)
        t = np.linspace(0.0, 2 * np.pi, m, endpoint=False)
        ring = np.stack([rr * np.cos(t), rr * np.sin(t), np.full(m, zz)], axis=1)
        nn = np.stack([nr * np.cos(t), nr * np.sin(t), np.full(m, nz)], axis=1)
        nn /= np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-12)
        # only where the cloud has no point yet (the unseen side)
        rings.append(ring)
        ring_normals.append(nn)
    # roundness, per view (fused opposite views see one cell on two arcs: the two views')
    vkeys = np.concatenate([keys, cloud.view[:, None].astype(np.int64)], axis=1)
    _, vinv = np.unique(vkeys, axis=0, return_inverse=True)
    vinv = vinv.ravel()
    vorder = np.argsort(vinv, kind="stable")
    for members in np.split(vorder, np.flatnonzero(np.diff(vinv[vorder])) + 1):
        if len(members) < 3:
            continue
        a = np.sort(phi[members])
        gaps = np.diff(np.concatenate([a, a[:1] + 2 * np.pi]))
        if 2 * np.pi - gaps.max() >= min_arc:
            inner_gaps.append(float(np.sort(gaps)[-2]))  # the largest is the unseen side
    gap = math.degrees(float(np.median(inner_gaps))) if inner_gaps else None
    fit = replace(fit, azimuth_gap_deg=gap)
    if gap is not None and gap > ROUND_GAP_DEG:
        return cloud, replace(fit, rotational_share=0.0, added=0, round=False)
    if not rings:
        return cloud, replace(fit, rotational_share=0.0, added=0)
    new_q = np.concatenate(rings)
    seen = cKDTree(q).query(new_q)[0] > 1.5 * h
    new_p = new_q[seen] @ frame + fit.center
    new_n = np.concatenate(ring_normals)[seen] @ frame
    virtual = len(cloud.cameras)
    out = PointCloud(
        points=readonly(np.concatenate([cloud.points, new_p])),
        normals=readonly(np.concatenate([cloud.normals, new_n])),
        view=readonly(np.concatenate([cloud.view, np.full(len(new_p), virtual)])),
        cameras=readonly(np.concatenate([cloud.cameras, np.full((1, 3), np.nan)])),
    )
    return thin(out, max_points), replace(fit, rotational_share=float(rotational.mean()),
                                          added=len(new_p))


# -- rendering (tests, benchmarks) ----------------------------------------------------------------
def _rays(intrinsics: Intrinsics, pose: np.ndarray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ray origins and unit directions (world) of every pixel, and each direction's camera z."""
    if intrinsics.width is None or intrinsics.height is None:
        raise PointCloudError("rendering needs the image width and height",
                              reason="invalid_intrinsics")
    v, u = np.mgrid[0: intrinsics.height, 0: intrinsics.width]
    d = np.stack([(u.ravel() - intrinsics.cx) / intrinsics.fx,
                  (v.ravel() - intrinsics.cy) / intrinsics.fy, np.ones(u.size)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dz = d[:, 2].copy()
    world = d @ pose[:3, :3].T
    return np.broadcast_to(pose[:3, 3], world.shape), world, dz


def render_depth(mesh: Mesh, intrinsics: Intrinsics, pose: np.ndarray, *,
                 noise: float = 0.0, seed: int = 0, backend: str = "auto") -> FloatArray:
    """Depth image of ``mesh`` seen by a camera: ``(h, w)`` float64 metres along the camera's
    z, 0 where the ray misses, with Gaussian noise of standard deviation ``noise`` (m) on the
    depth of every hit (seeded).

    ``backend``: ``"open3d"`` (Embree, fast), ``"trimesh"`` (pure Python ray tests, slow; for
    small images) or ``"auto"`` (Open3D when installed).
    """
    pose = check_pose(pose)
    origins, dirs, dz = _rays(intrinsics, pose)
    if backend == "auto":
        try:
            open3d()
            backend = "open3d"
        except PointCloudError:
            backend = "trimesh"
    hit_t = np.full(len(dirs), np.inf)
    if backend == "open3d":
        o3d = open3d()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.array(mesh.vertices, dtype=np.float32)),
                            o3d.core.Tensor(np.array(mesh.faces, dtype=np.uint32)))
        rays = np.hstack([origins, dirs]).astype(np.float32)
        hit_t = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy().astype(
            np.float64)
    elif backend == "trimesh":
        loc, ray, _ = mesh.trimesh.ray.intersects_location(
            np.ascontiguousarray(origins), dirs, multiple_hits=False)
        hit_t[ray] = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray])
    else:
        raise PointCloudError(f"unknown render backend {backend!r}", reason="invalid_params")
    depth = np.where(np.isfinite(hit_t), hit_t * dz, 0.0)
    if noise > 0:
        hit = depth > 0
        depth[hit] += np.random.default_rng(seed).normal(0.0, noise, int(hit.sum()))
        depth[hit & (depth <= 0)] = 0.0
    return depth.reshape(intrinsics.height, intrinsics.width)  # type: ignore[arg-type]
