"""Typed errors. A poor grasp is a result, not an error; these are for input that cannot be used."""

from __future__ import annotations


class GraspError(ValueError):
    """Base class: input graspcore cannot work with.

    Attributes
    ----------
    reason : str
        A stable machine-readable code (``"empty"``, ``"unparsable"`` ...), used by the service as
        the suffix of its problem ``type``.
    """

    reason: str = "invalid"

    def __init__(self, message: str, *, reason: str | None = None) -> None:
        super().__init__(message)
        if reason is not None:
            self.reason = reason

    @property
    def message(self) -> str:
        return str(self.args[0]) if self.args else ""


class MeshError(GraspError):
    """A mesh that cannot be read or used, with the reason.

    Reasons: ``unsupported_format``, ``empty``, ``unparsable``, ``non_finite``,
    ``index_out_of_range``, ``zero_area``, ``too_many_faces``, ``too_many_vertices``, ``too_large``.
    """

    reason = "invalid_mesh"


class GraspSpecError(GraspError):
    """A grasp description with the wrong shape or values (not a poor grasp: that is a result)."""

    reason = "invalid_grasp"


class PointCloudError(GraspError):
    """A point cloud or depth image that cannot be read or used, with the reason.

    Reasons: ``unsupported_format``, ``empty``, ``unparsable``, ``non_finite``,
    ``too_many_points``, ``too_large``, ``invalid_intrinsics``, ``invalid_pose``,
    ``reconstruction_failed``, ``unavailable`` (the ``pointcloud`` extra, Open3D, is not
    installed: a server without it answers this for inputs that need it).
    """

    reason = "invalid_cloud"
