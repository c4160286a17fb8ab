"""Typed errors. A poor grasp is a result, not an error; these are for input that cannot be used.

Every error graspcore raises for its input is a :class:`GraspError` with a stable ``reason``:

* :class:`MeshError` -- a mesh that cannot be read or used;
* :class:`GraspSpecError` -- a grasp description, or a parameter, with the wrong shape or values
  (:func:`invalid_parameter` builds the one for a parameter out of its range, reason
  ``invalid_parameter``);
* :class:`GraspTypeError` -- an argument of the wrong Python type (also a ``TypeError``);
* :class:`GraspError` itself for the rest (``no_candidates``, ``feature_version``,
  ``invalid_descriptor``, ``duplicate_id`` ...).
"""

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
    ``index_out_of_range``, ``zero_area``, ``too_many_faces``, ``too_many_vertices``, ``too_large``,
    ``too_complex`` (within the intake limits, but past a :class:`~graspcore.constants.WorkLimits`
    cap; the message names it).
    """

    reason = "invalid_mesh"


class GraspSpecError(GraspError):
    """A grasp description or a parameter with the wrong shape or values.

    Not a poor grasp: that is a result. Reasons: ``invalid_grasp`` (the default),
    ``contact_off_surface``, ``invalid_parameter`` (see :func:`invalid_parameter`).
    """

    reason = "invalid_grasp"


class GraspTypeError(GraspError, TypeError):
    """An argument of the wrong type (a ``str`` where a :class:`~graspcore.mesh.Mesh` belongs)."""

    reason = "wrong_type"


def invalid_parameter(name: str, rule: str, value: object) -> GraspSpecError:
    """The error for a parameter out of range: ``"{name} must be {rule}, got {value!r}"``.

    Raise it (``raise invalid_parameter("k", "an integer >= 1", k)``); every parameter check in
    graspcore goes through it, so the message names the parameter, the allowed values and what
    was given, and the reason is always ``invalid_parameter``.
    """
    return GraspSpecError(f"{name} must be {rule}, got {value!r}", reason="invalid_parameter")


def wrong_type(name: str, expected: str, value: object) -> GraspTypeError:
    """The error for argument ``name`` of the wrong type: ``"{name} must be {expected}, got T"``."""
    return GraspTypeError(f"{name} must be {expected}, got {type(value).__name__}")


class PointCloudError(GraspError):
    """A point cloud or depth image that cannot be read or used, with the reason.

    Reasons: ``unsupported_format``, ``empty``, ``unparsable``, ``non_finite``,
    ``too_many_points``, ``too_large``, ``invalid_intrinsics``, ``invalid_pose``,
    ``reconstruction_failed``, ``unavailable`` (the ``pointcloud`` extra, Open3D, is not
    installed: a server without it answers this for inputs that need it).
    """

    reason = "invalid_cloud"
