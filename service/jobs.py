"""Job-row bookkeeping shared by the in-process pool and the Celery workers (no Celery here).

* :class:`RowProgress` writes a job's stage and progress into its ``adaptations`` row (at most
  every ``PROGRESS_SECONDS`` per job and stage), so every API process answers ``GET /jobs/{id}``
  alike, whichever process or worker runs the job.
* :func:`expire_if_lost` marks a job still unfinished ``job_deadline`` seconds after it was
  queued as an error when it is read: its process, worker or queue message was lost.
"""

from __future__ import annotations

import time
from datetime import UTC, datetime, timedelta
from typing import TYPE_CHECKING

from service.models import Adaptation
from service.problems import Problem

if TYPE_CHECKING:
    from service.db import Database
    from service.settings import Settings

FINISHED = ("succeeded", "failed", "timeout", "error")
PROGRESS_SECONDS = 0.5


class RowProgress:
    """A progress sink with the queue's ``put_nowait((job, stage, fraction))`` interface.

    With ``attempt`` (a Celery delivery's number) it writes only while the row's ``attempts``
    still equal it: a delivery that was taken over writes nothing.
    """

    def __init__(self, db: Database, attempt: int | None = None) -> None:
        self.db = db
        self.attempt = attempt
        self._last: dict[str, tuple[str, float]] = {}

    def put_nowait(self, item: tuple[str, str, float]) -> None:
        job, stage, fraction = item
        now = time.monotonic()
        last = self._last.get(job)
        if last is not None and stage == last[0] and now - last[1] < PROGRESS_SECONDS:
            return
        self._last[job] = (stage, now)
        if len(self._last) > 1024:  # jobs long finished
            self._last = {job: self._last[job]}
        with self.db.write_session() as s:
            row = s.get(Adaptation, job)
            if row is not None and row.status == "running" and (
                    self.attempt is None or row.attempts == self.attempt):
                row.stage, row.progress = stage[:32], float(fraction)


def expire_if_lost(settings: Settings, db: Database, row: Adaptation) -> Adaptation:
    """Mark a job that outlived ``job_deadline`` unfinished as an error (nothing runs it)."""
    if row.status in FINISHED:
        return row
    created = row.created_at if row.created_at.tzinfo else row.created_at.replace(tzinfo=UTC)
    if datetime.now(UTC) - created <= timedelta(seconds=settings.job_deadline):
        return row
    with db.write_session() as s:
        fresh = s.get(Adaptation, row.id, with_for_update=True)
        if fresh is not None and fresh.status not in FINISHED:
            fresh.status, fresh.success = "error", False
            fresh.error = Problem(
                "internal", f"the job did not finish within {settings.job_deadline:g} s of being "
                "queued; what ran it was lost (its process or worker stopped, or the broker lost "
                "its queue message)").to_dict(f"/adaptations/{row.id}")
            fresh.finished_at = datetime.now(UTC)
        row = fresh or row
    return row
