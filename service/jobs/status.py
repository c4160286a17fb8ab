"""The job vocabulary: one :class:`JobStatus` for the rows, the API schema and the runners."""

from __future__ import annotations

from enum import StrEnum


class JobStatus(StrEnum):
    """The status of an adaptation job (the ``adaptations.status`` column holds its value)."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    """A good grasp was found."""
    FAILED = "failed"
    """Every candidate failed (the best attempt is in the result)."""
    TIMEOUT = "timeout"
    ERROR = "error"

    @property
    def finished(self) -> bool:
        return self in FINISHED


FINISHED: frozenset[JobStatus] = frozenset(
    {JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.TIMEOUT, JobStatus.ERROR})
"""Statuses no runner changes any more."""
UNFINISHED: frozenset[JobStatus] = frozenset({JobStatus.QUEUED, JobStatus.RUNNING})
