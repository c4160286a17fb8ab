"""The job store: adaptation jobs as rows of ``adaptations``, the only state a job has.

Every process (an API node with its in-process pool, a Celery worker) reads and writes jobs
through these functions, each in its own transaction:

* :func:`create` stores a queued job (pruning the oldest finished ones: the table is capped);
* :func:`start` (in-process pool) or :func:`claim` (Celery: counts the delivery, fences it)
  marks it running;
* :class:`RowProgress` writes its stage and progress (at most every ``PROGRESS_SECONDS``);
* :func:`finish` writes its outcome, only while it is unfinished (and, for a Celery delivery,
  only while no later delivery claimed it);
* :func:`load` reads it, and :func:`expire_if_lost` marks one unfinished ``job_deadline``
  seconds after it was queued as an error (its process, worker or queue message was lost);
* :func:`interrupt` marks the jobs of a stopped process as errors at startup.
"""

from __future__ import annotations

import logging
import time
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any

from service.jobs import process
from service.jobs.requests import SIMULATE_KIND, AdaptRequest, SimulateRequest, request_of
from service.jobs.status import FINISHED, JobStatus
from service.problems import Problem
from service.schemas import AdaptationPublic, JobPublic
from service.settings import Settings
from service.storage import repository as repo
from service.storage.db import Database
from service.storage.models import Adaptation, Demo

log = logging.getLogger("graspdb.service")
PROGRESS_SECONDS = 0.5


def create(db: Database, settings: Settings, *, data: bytes, fmt: str,
           request: AdaptRequest | SimulateRequest, owner: str | None = None,
           client: str | None = None, content_hash: str = "") -> Adaptation:
    """Store a queued job (``owner``: the process that will run it, None for a broker's);
    a :class:`SimulateRequest` makes a simulation job (``kind="simulate"``).

    Call it only with an upload that parsed (``content_hash`` from
    :func:`service.jobs.compute.mesh_facts`): garbage never reaches the database.
    ``client`` is the address of an anonymous uploader (None with an API key); anonymous
    uploads are capped in bytes, in total and per client (:func:`make_room`).
    """
    with db.write_session() as s:
        if request.demo_id is not None and s.get(Demo, request.demo_id) is None:
            raise Problem("not-found", f"no demo with id {request.demo_id}")
        # every upload is stored (for its views and audit), so the table is capped: the oldest
        # finished adaptations make room, in the same transaction as the new row
        repo.prune_adaptations(s, keep=settings.max_adaptations - 1)
        if client is not None:
            make_room(s, settings, client=client, incoming=len(data))
        return repo.create_adaptation(s, adaptation=Adaptation(
            id=uuid.uuid4().hex, status=JobStatus.QUEUED.value, mesh_format=fmt,
            content_hash=content_hash, options=request.to_options(),
            created_at=datetime.now(UTC), owner=owner, client=client[:64] if client else None,
            kind=kind_of(request)), mesh=data)


def kind_of(request: AdaptRequest | SimulateRequest) -> str:
    """The job kind of a request (``adaptations.kind``)."""
    return SIMULATE_KIND if isinstance(request, SimulateRequest) else "adapt"


def make_room(session: Any, settings: Settings, *, client: str, incoming: int) -> None:
    """Make room for ``incoming`` anonymous bytes from ``client`` by deleting the oldest
    finished anonymous adaptations (the client's own first, then anyone's for the total cap);
    429 ``storage-quota`` when its unfinished jobs alone fill the cap."""
    retry = {"Retry-After": str(settings.retry_after)}
    per_client = settings.anonymous_adapt_bytes_per_client
    if repo.prune_anonymous(session, limit=per_client, incoming=incoming, client=client):
        raise Problem("storage-quota", f"uploads of {client} awaiting adaptation hold the "
                      f"anonymous storage cap of {per_client} bytes per client "
                      "(GRASPDB_ANONYMOUS_ADAPT_BYTES_PER_CLIENT); retry when they finish or "
                      "use an API key", headers=retry)
    total = settings.anonymous_adapt_bytes
    if repo.prune_anonymous(session, limit=total, incoming=incoming):
        raise Problem("storage-quota", f"uploads awaiting adaptation hold the anonymous storage "
                      f"cap of {total} bytes (GRASPDB_ANONYMOUS_ADAPT_BYTES); retry later or use "
                      "an API key", headers=retry)


def start(db: Database, job_id: str, stage: str = "retrieve", progress: float = 0.0) -> None:
    """Mark an in-process job running, at its first stage (what another API process answers
    for it until the first progress report reaches the row)."""
    with db.write_session() as s:
        row = repo.get_adaptation(s, adaptation_id=job_id)
        if row is not None:
            row.status = JobStatus.RUNNING.value
            row.stage, row.progress = stage, progress


@dataclass(frozen=True)
class Claim:
    """A Celery delivery's hold on a job: its input and the delivery's attempt number."""

    data: bytes
    fmt: str
    request: AdaptRequest | SimulateRequest
    attempt: int


def claim(db: Database, job_id: str, max_attempts: int) -> Claim | None:
    """Count this delivery; None when there is nothing (more) to run."""
    with db.write_session() as s:
        row = s.get(Adaptation, job_id, with_for_update=True)
        if row is None or row.status in FINISHED:
            return None  # deleted, or finished by an earlier delivery whose ack was lost
        row.attempts = (row.attempts or 0) + 1
        if row.attempts > max_attempts:
            row.status, row.success = JobStatus.ERROR.value, False
            row.error = Problem(
                "internal", f"the worker running this adaptation died during each of "
                f"{max_attempts} attempts; it was not tried again").to_dict(
                f"/adaptations/{job_id}")
            row.finished_at = datetime.now(UTC)
            log.error("adaptation %s abandoned after %d attempts", job_id, max_attempts)
            return None
        row.status, row.started_at = JobStatus.RUNNING.value, datetime.now(UTC)
        row.stage, row.progress = "retrieve", 0.0
        data = repo.adaptation_mesh(s, adaptation_id=job_id)
        if data is None:
            return None
        return Claim(data=data, fmt=row.mesh_format,
                     request=request_of(row.kind or "adapt", dict(row.options)),
                     attempt=int(row.attempts))


def finish(db: Database, job_id: str, *, status: JobStatus, attempt: int | None = None,
           **values: Any) -> bool:
    """Write a job's outcome; False (nothing written) when the row is gone or not ours.

    A finished row is never written again; with ``attempt`` (a Celery delivery's number from
    :func:`claim`), the write also needs that no later delivery claimed the row. A ``demo_id``
    whose demo was deleted during the job (or no longer holds ``demo_hash``) is stored as
    NULL: the result keeps ``demo_hash`` and ``demo_name``, the version it used.
    """
    with db.write_session() as s:
        row = s.get(Adaptation, job_id, with_for_update=True)
        if row is None:
            return False
        demo_id = values.get("demo_id")
        if demo_id is not None:
            demo = s.get(Demo, demo_id)
            if demo is None or demo.content_hash != values.get("demo_hash", demo.content_hash):
                log.info("adaptation %s: demo %s was deleted while it ran; the result keeps "
                         "its hash and name", job_id, demo_id)
                values["demo_id"] = None
        if row.status in FINISHED or (attempt is not None and row.attempts != attempt):
            log.warning("adaptation %s: an outcome (%s) came after the job was %s (delivery "
                        "%s of %s); it is dropped", job_id, status, row.status, attempt,
                        row.attempts)
            return False
        for k, v in values.items():
            setattr(row, k, v)
        row.status = status.value
        row.finished_at = datetime.now(UTC)
        row.stage, row.progress = "done", 1.0
        return True


def load(db: Database, settings: Settings, job_id: str) -> Adaptation:
    """A stored job (404 ``not-found``), marked lost when nothing can run it any more."""
    with db.read_session() as s:
        row = repo.get_adaptation(s, adaptation_id=job_id)
        if row is None:
            raise Problem("not-found", f"no adaptation or job with id {job_id}")
    return expire_if_lost(settings, db, row)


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
            fresh.status, fresh.success = JobStatus.ERROR.value, False
            fresh.error = Problem(
                "internal", f"the job did not finish within {settings.job_deadline:g} s of being "
                "queued; what ran it was lost (its process or worker stopped, or the broker lost "
                "its queue message)").to_dict(f"/adaptations/{row.id}")
            fresh.finished_at = datetime.now(UTC)
        row = fresh or row
    return row


def interrupt(db: Database) -> int:
    """Mark the unfinished jobs of stopped processes of this host as errors (at startup).

    The jobs of a live sibling process (``graspdb serve --workers N``) are left to it.
    """
    with db.write_session() as session:
        return repo.interrupt_unfinished(session, error=Problem(
            "internal", "the service restarted while this adaptation was pending").to_dict(),
            is_gone=process.is_gone)


class RowProgress:
    """A progress sink (``put_nowait((job, stage, fraction))``) writing into the job row.

    With ``attempt`` (a Celery delivery's number) it writes only while the row's ``attempts``
    still equal it: a delivery that was taken over writes nothing.
    """

    def __init__(self, db: Database, attempt: int | None = None) -> None:
        self.db = db
        self.attempt = attempt
        self._last: dict[str, tuple[str, float]] = {}

    def put_nowait(self, item: tuple[str, str, float], /) -> None:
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
            if row is not None and row.status == JobStatus.RUNNING and (
                    self.attempt is None or row.attempts == self.attempt):
                row.stage, row.progress = stage[:32], float(fraction)


def public(row: Adaptation) -> AdaptationPublic:
    """The API view of a stored adaptation (404 for a simulation job: it has its own view)."""
    if row.kind == SIMULATE_KIND:
        raise Problem("not-found", f"{row.id} is a simulation, not an adaptation; see "
                      f"/simulations/{row.id}")
    return AdaptationPublic.model_validate(row)


def job_public(row: Adaptation, live: tuple[str, float] | None = None) -> JobPublic:
    """The API view of a job: ``live`` is this process's latest (stage, progress) report;
    without one a running job shows the stage its row holds (another process's report)."""
    if row.status == JobStatus.QUEUED:
        stage, progress = "queued", 0.0
    elif row.status == JobStatus.RUNNING:
        stage, progress = live or (row.stage or "starting", row.progress or 0.0)
    else:
        stage, progress = "done", 1.0
    where = "simulations" if row.kind == SIMULATE_KIND else "adaptations"
    return JobPublic(id=row.id, status=JobStatus(row.status), stage=stage,
                     progress=min(max(progress, 0.0), 1.0), adaptation=f"/adaptations/{row.id}",
                     result=f"/{where}/{row.id}",
                     kind="simulate" if row.kind == SIMULATE_KIND else "adapt",
                     created_at=row.created_at, finished_at=row.finished_at)


def filmstrip(db: Database, job_id: str) -> bytes | None:
    """The stored filmstrip PNG of a simulation job (None when there is none)."""
    with db.read_session() as s:
        return repo.adaptation_filmstrip(s, adaptation_id=job_id)
