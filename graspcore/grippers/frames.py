"""Grasp frames and oriented boxes shared by every gripper model (DESIGN.md section 3).

The grasp frame, fixed and tested (``tests/graspcore/grippers/test_models.py``):

* origin: midway between the two pads (parallel jaw) or at the palm centre (hand);
* ``x``: the closing axis (the pads lie at ``x = -width/2`` and ``x = +width/2``);
* ``z``: the approach direction, pointing from the palm into the object;
* ``y = z x x`` (right-handed);
* metres. A *pose* is a 4x4 homogeneous matrix ``T`` mapping grasp-frame coordinates to object
  coordinates: ``p_object = T[:3, :3] @ p_grasp + T[:3, 3]``. Its columns are therefore the
  closing axis, ``y``, the approach direction and the origin, all in object coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from graspcore.errors import GraspSpecError
from graspcore.typed import FloatArray, readonly


@dataclass(frozen=True)
class Box:
    """An oriented box: ``{center + rotation @ u : |u_i| <= half_extents_i}``.

    Attributes
    ----------
    name : str
        ``"palm"``, ``"finger_left"`` ... (stable, used in failure reports).
    center : (3,) float64
    half_extents : (3,) float64
    rotation : (3, 3) float64
        Columns are the box axes in the enclosing frame.
    """

    name: str
    center: FloatArray
    half_extents: FloatArray
    rotation: FloatArray

    def transformed(self, pose: np.ndarray) -> Box:
        """This box with its frame mapped by the 4x4 ``pose``."""
        t = np.asarray(pose, dtype=np.float64)
        return Box(
            self.name,
            readonly(t[:3, :3] @ self.center + t[:3, 3]),
            self.half_extents,
            readonly(t[:3, :3] @ self.rotation),
        )

    def corners(self) -> FloatArray:
        """The 8 corners, ``(8, 3) float64``."""
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        return (self.center + (signs * self.half_extents) @ self.rotation.T).astype(np.float64)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Which of ``points (n, 3)`` lie inside the box grown by ``margin`` -> ``(n,) bool``."""
        local = (np.asarray(points, dtype=np.float64) - self.center) @ self.rotation
        return np.all(np.abs(local) <= self.half_extents + margin, axis=-1)

    def to_trimesh(self):  # noqa: ANN201 - trimesh.Trimesh, imported lazily
        """The box as a ``trimesh.Trimesh`` (for views and external collision checkers)."""
        import trimesh

        transform = np.eye(4)
        transform[:3, :3] = self.rotation
        transform[:3, 3] = self.center
        return trimesh.creation.box(extents=2.0 * self.half_extents, transform=transform)


def make_box(name: str, center: ArrayLike, half_extents: ArrayLike) -> Box:
    """An axis-aligned box in the grasp frame."""
    return Box(
        name,
        readonly(np.asarray(center, dtype=np.float64).reshape(3).copy()),
        readonly(np.asarray(half_extents, dtype=np.float64).reshape(3).copy()),
        readonly(np.eye(3)),
    )


def frame_from_axes(closing: np.ndarray, approach: np.ndarray, origin: np.ndarray) -> FloatArray:
    """The pose whose x is ``closing`` and z is ``approach`` (made orthogonal to x), at ``origin``.

    Parameters
    ----------
    closing : (3,) float
        Closing axis (normalised here).
    approach : (3,) float
        Approach direction, palm into the object; its component along ``closing`` is removed.
    origin : (3,) float

    Returns
    -------
    pose : (4, 4) float64
        ``[x, y, z, origin]`` with ``y = z x x``.

    Raises
    ------
    GraspSpecError
        When ``approach`` is parallel to ``closing``.
    """
    x = np.asarray(closing, dtype=np.float64).reshape(3)
    x = x / np.linalg.norm(x)
    z = np.asarray(approach, dtype=np.float64).reshape(3)
    z = z - (z @ x) * x
    nz = np.linalg.norm(z)
    if not np.isfinite(nz) or nz < 1e-9:
        raise GraspSpecError("approach direction is parallel to the closing axis")
    z = z / nz
    # y = z x x by the products np.cross forms (the same bits, without its generic set-up)
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2],
                  z[0] * x[1] - z[1] * x[0]])
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, y, z
    pose[:3, 3] = np.asarray(origin, dtype=np.float64).reshape(3)
    return pose


def translate_along_approach(pose: np.ndarray, distance: float) -> FloatArray:
    """``pose`` moved by ``distance`` along its own +z (negative: back towards the palm side)."""
    out = np.array(pose, dtype=np.float64)
    out[:3, 3] = out[:3, 3] + distance * out[:3, 2]
    return out


def check_pose(pose: np.ndarray) -> FloatArray:
    """Validate a 4x4 rigid transform (orthonormal, right-handed) and return it as float64."""
    t = np.asarray(pose, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise GraspSpecError("a pose must be a finite 4x4 matrix")
    r = t[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise GraspSpecError("a pose's rotation must be orthonormal and right-handed")
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0]):
        raise GraspSpecError("a pose's last row must be [0, 0, 0, 1]")
    return t
