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
    ``index_out_of_range``, ``zero_area``, ``too_many_faces``, ``too_many_vertices``, ``too_large``,
    ``too_complex`` (within the intake limits, but past a :class:`~graspcore.constants.WorkLimits`
    cap; the message names it).
    """

    reason = "invalid_mesh"


class GraspSpecError(GraspError):
    """A grasp description with the wrong shape or values (not a poor grasp: that is a result)."""

    reason = "invalid_grasp"
