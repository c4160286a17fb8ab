"""Progress reporting of a running job: ``report(stage, fraction)`` from inside the work.

The work (graspcore's pipeline, via :func:`service.jobs.compute.adapt`) calls :func:`report`;
where it goes depends on the process it runs in:

* in an in-process pool worker, to the pool's queue (:func:`install` in the worker
  initialiser), which the parent reads into :attr:`service.jobs.pool.WorkerPool.progress` and
  into the job row (:class:`service.jobs.store.RowProgress`);
* in a Celery worker, straight into the job row, as that delivery (``RowProgress`` with
  its attempt number: a delivery that was taken over writes nothing).

:func:`running` names the job the current call works for; outside one, :func:`report` does
nothing. Nothing here touches the database (the pool's workers import this).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Protocol


class Sink(Protocol):
    """Where ``(job id, stage, fraction)`` reports go (a multiprocessing queue or a row)."""

    def put_nowait(self, item: tuple[str, str, float], /) -> None: ...


_sink: Sink | None = None
_job: str | None = None


def install(sink: Sink | None) -> None:
    """Send this process's reports to ``sink`` (None: drop them)."""
    global _sink
    _sink = sink


@contextmanager
def running(job: str | None) -> Iterator[None]:
    """Attribute the reports made inside the block to ``job``."""
    global _job
    previous, _job = _job, job
    try:
        yield
    finally:
        _job = previous


def report(stage: str, fraction: float) -> None:
    """Report the current job's stage and progress in [0, 1] (best effort; no-op outside)."""
    if _sink is not None and _job is not None:
        try:
            _sink.put_nowait((_job, stage, float(fraction)))
        except Exception:  # progress is best effort
            pass
