"""Point-cloud uploads of ``POST /adapt``: one stored bundle, read back into a surface.

A job row stores its input as bytes and a format (:class:`service.storage.models.Adaptation`).
A mesh upload is stored as it came; a point-cloud upload (a ``cloud`` file, or one or more
``depth`` images with ``intrinsics`` and a ``camera_pose`` each) is stored as one ``.npz``
bundle of format :data:`CLOUD_FORMAT` (:meth:`CloudUpload.to_bytes`), so that every process
that runs the job (the in-process pool, a Celery worker) reads the same input.

:func:`load_upload` is the one reader of a stored input: a mesh for a mesh, and for a bundle
the surface reconstructed from the cloud (graspcore.pointcloud: read, fuse the views, estimate
normals facing each camera, optionally completed by revolution (``complete``), screened Poisson
or ball pivoting) together with the :class:`~graspcore.pointcloud.Reconstruction` that says
which parts no observed point supports; :func:`annotate_result` marks each contact of a result
as on observed or inferred surface. Nothing here touches the database or the web framework.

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
from typing import Any

import numpy as np

from graspcore import pointcloud as pc
from graspcore.constants import MeshLimits
from graspcore.errors import PointCloudError
from graspcore.mesh import Mesh
from graspcore.mesh_io import load_mesh
from graspcore.pipeline import Observed
from graspcore.typed import readonly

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
    complete : {"none", "revolution"}
        ``revolution``: complete the cloud by revolving its rotational profile about a fitted
        vertical axis before reconstructing (:func:`graspcore.pointcloud.
        complete_by_revolution`); contacts may then lie on that inferred surface, and the
        result says which do (:func:`annotate_result`).
    """

    kind: str
    files: tuple[tuple[bytes, str], ...]
    intrinsics: tuple[float, float, float, float] | None = None
    poses: tuple[tuple[tuple[float, ...], ...], ...] | None = None
    reconstruction: str = "poisson"
    complete: str = "none"

    def to_bytes(self) -> bytes:
        """The stored bundle (``.npz``, no pickles)."""
        arrays: dict[str, np.ndarray] = {
            "kind": np.array(self.kind), "reconstruction": np.array(self.reconstruction),
            "complete": np.array(self.complete),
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
                       reconstruction=str(z["reconstruction"]),
                       complete=str(z["complete"]) if "complete" in z else "none")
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


COMPLETIONS = ("none", "revolution")
"""Values of ``complete`` (``POST /adapt``, ``graspdb adapt --complete``)."""

OBSERVED_CONTACT_TOLERANCE = 0.005
"""A contact within this distance (m, 5 mm: issue 18's tolerance) of an observed point is on
*observed* surface; farther, on surface the reconstruction or the completion inferred."""


@dataclass(frozen=True, eq=False)
class LoadedUpload:
    """A stored input, read: the mesh to adapt to and, for a cloud, how it was reconstructed.

    ``reconstruction``'s masks are against the observed points (``cloud``) only. With
    ``complete="revolution"``, ``support`` holds the completed cloud's points (observed and
    revolved) and ``support_unobserved`` the reconstruction's vertices farther than its
    ``support`` distance from all of them: where contacts may go; ``revolution`` the fit."""

    mesh: Mesh
    cloud: pc.PointCloud | None = None
    reconstruction: pc.Reconstruction | None = None
    complete: str = "none"
    support: np.ndarray | None = None
    support_unobserved: np.ndarray | None = None
    revolution: pc.Revolution | None = None

    def observed(self) -> Observed | None:
        """What the pipeline is told was seen (None for a mesh): with a completion, contacts
        may go onto the revolved surface, distances are still to the observed points."""
        rec, cloud = self.reconstruction, self.cloud
        if rec is None or cloud is None:
            return None
        if self.support is None or self.support_unobserved is None:
            return Observed.from_reconstruction(rec, cloud.points)
        return Observed(vertex_unobserved=self.support_unobserved, points=self.support,
                        support=float(rec.support), observed_share=float(rec.observed_share),
                        seen=cloud.points)

    def completion(self) -> dict[str, Any]:
        """The result's ``completion`` member before the contacts are counted."""
        fit = self.revolution
        return {"method": self.complete,
                "observed_tolerance": OBSERVED_CONTACT_TOLERANCE,
                "axis": None if fit is None else [float(x) for x in fit.axis],
                "center": None if fit is None else [float(x) for x in fit.center],
                "residual": (None if fit is None or not np.isfinite(fit.residual)
                             else fit.residual),  # no inliers: inf, not JSON
                "inlier_share": None if fit is None else fit.inlier_share,
                "revolved_share": None if fit is None else fit.rotational_share,
                "added_points": 0 if fit is None else fit.added,
                "axis_tilt_deg": None if fit is None else fit.tilt_deg,
                "axis_fitted": False if fit is None else fit.fitted}


def annotate_result(out: dict[str, Any], loaded: LoadedUpload, *,
                    tolerance: float = OBSERVED_CONTACT_TOLERANCE) -> dict[str, Any]:
    """Mark, in a result's JSON (``AdaptationResult.to_json()``, changed in place and
    returned), each contact of ``grasp`` and ``grasps`` with ``distance_to_observed`` (to the
    nearest *observed* point, never a revolved one, in the upload's frame and units) and
    ``observed`` (that distance at most ``tolerance`` metres, converted to the upload's units
    with the result's ``units.factor``); add the result's ``completion`` (method, fitted axis,
    revolved share, ``contacts_inferred`` of the chosen grasp) and a warning when the chosen
    grasp touches inferred surface, and one when the completion found the object tilted
    (:func:`graspcore.pointcloud.complete_by_revolution` revolved about a fitted axis)."""
    if loaded.cloud is None:
        return out
    seen = pc.ObservedSurface(loaded.cloud)
    factor = float((out.get("units") or {}).get("factor") or 1.0)  # upload unit -> m
    tol = tolerance / factor
    for g in [out.get("grasp"), *out.get("grasps", [])]:
        if not g:
            continue
        contacts = g.get("contacts") or []
        if not contacts:
            continue
        d = seen.distance(np.array([c["position"] for c in contacts], dtype=np.float64))
        for c, x in zip(contacts, d, strict=True):
            c["distance_to_observed"] = float(x)
            c["observed"] = bool(x <= tol)
    completion = loaded.completion()
    chosen = out.get("grasp") or {}
    flags = [c["observed"] for c in chosen.get("contacts") or []]
    completion["contacts"] = len(flags)
    completion["contacts_inferred"] = int(sum(not f for f in flags))
    out["completion"] = completion
    fit = loaded.revolution
    if fit is not None and not fit.round:
        out.setdefault("warnings", []).append(
            f"complete=revolution: the cloud is not a surface of revolution (its profile's "
            f"points at one height and distance from the axis lie on separate arcs, median "
            f"gap {fit.azimuth_gap_deg:.0f} degrees, as on a flat-sided object), so nothing "
            f"was revolved and unseen surface stays unobserved")
    if completion["axis_fitted"]:
        out.setdefault("warnings", []).append(
            f"complete=revolution: the cloud's axis of revolution is "
            f"{completion['axis_tilt_deg']:.0f} degrees from +z, so the camera pose does not "
            f"stand the object upright; the cloud was revolved about the fitted axis (send a "
            f"camera pose whose +z is up, or upright=auto)")
    if completion["contacts_inferred"]:
        where = ("surface completed by revolution" if loaded.complete == "revolution"
                 else "reconstructed surface")
        farthest = 1000 * factor * max(c["distance_to_observed"] for c in chosen["contacts"])
        out.setdefault("warnings", []).append(
            f"{completion['contacts_inferred']} of {len(flags)} contacts lie on inferred "
            f"{where}, farther than {1000 * tolerance:g} mm from every observed point "
            f"(the farthest {farthest:.1f} mm)")
    return out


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
    loaded = reconstruct_upload(CloudUpload.from_bytes(data))
    reconstructions_run += 1
    rec = loaded.reconstruction
    assert rec is not None
    if rec.mesh.n_faces > limits.max_faces or rec.mesh.n_vertices > limits.max_vertices:
        raise PointCloudError(f"the reconstructed surface has {rec.mesh.n_faces} faces, more "
                              f"than the limit of {limits.max_faces}", reason="too_large")
    return loaded


def reconstruct_upload(upload: CloudUpload, *, depth: int = POISSON_DEPTH) -> LoadedUpload:
    """Read, complete (``upload.complete``) and reconstruct a cloud upload (no cache, no
    limits: :func:`load_upload` adds them; the CLI calls this directly).

    With ``complete="revolution"`` the completed cloud shapes the surface and supports
    contacts, as ``bench/real_input.py --complete rev`` measured it (``support_unobserved``),
    while the reconstruction's own masks (the views' faded faces, ``observed_share``) count
    only the observed points."""
    if upload.complete not in COMPLETIONS:
        raise PointCloudError(f"complete must be one of {', '.join(COMPLETIONS)}, got "
                              f"{upload.complete!r}", reason="invalid_params")
    cloud = read_cloud_upload(upload)
    if upload.complete == "none":
        rec = pc.reconstruct(cloud, method=upload.reconstruction, depth=depth)
        return LoadedUpload(rec.mesh, cloud, rec)
    shaped, fit = pc.complete_by_revolution(cloud)
    rec = pc.reconstruct(shaped, method=upload.reconstruction, depth=depth, observed=cloud)
    support = np.asarray(shaped.points)
    unsupported = pc.ObservedSurface(shaped).distance(rec.mesh.vertices) > rec.support
    return LoadedUpload(rec.mesh, cloud, rec, complete=upload.complete,
                        support=readonly(support.copy()),
                        support_unobserved=readonly(unsupported), revolution=fit)
