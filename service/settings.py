"""Service settings, read from the environment with the prefix ``GRASPDB_`` (pydantic-settings)."""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from graspcore.constants import LIMITS

REPO_ROOT = Path(__file__).resolve().parents[1]
"""The source tree (``migrations/`` and ``seed_data/`` live beside ``service/``)."""


def _default_pool_size() -> int:
    return max(1, min(4, (os.cpu_count() or 2) - 1))


def _default_worker_memory() -> int:
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // (1024 * 1024)
    except (ValueError, OSError, AttributeError):
        return 3072
    return int(max(1024, min(3072, total // 2)))


class Settings(BaseSettings):
    """Every tunable of the service. ``GRASPDB_DATABASE_URL`` etc. override the defaults."""

    model_config = SettingsConfigDict(env_prefix="GRASPDB_", extra="ignore")

    host: str = Field(default="127.0.0.1", description="Address `graspdb serve` listens on.")
    port: int = Field(default=8000, ge=1, le=65535, description="Port `graspdb serve` listens on.")
    data_dir: Path = Field(
        default=Path("data"),
        description="Folder for the embedded SQLite database."
    )
    database_url: str = Field(
        default="",
        description="SQLAlchemy URL; empty means an SQLite file graspdb.sqlite3 in data_dir.",
    )
    api_keys: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Comma-separated API keys; when set, POST/DELETE on demos and grasps need one.",
    )
    require_key_for_reads: bool = Field(
        default=False,
        description="Require an API key on every endpoint (except /livez and /readyz).",
    )
    max_upload_bytes: int = Field(
        default=LIMITS.max_bytes, ge=1, description="Largest mesh upload."
    )
    max_adaptations: int = Field(
        default=10_000, ge=1,
        description="Finished adaptations kept (each holds its uploaded mesh); creating one more "
        "deletes the oldest finished ones. Queued and running jobs are never deleted.",
    )
    anonymous_adapt_bytes: int = Field(
        default=256 * 1024 * 1024, ge=0,
        description="Bytes of uploaded meshes stored for POST /adapt requests without an API "
        "key, in total; a new one first deletes the oldest finished anonymous adaptations, "
        "and is refused (429 storage-quota) when unfinished ones fill the cap.",
    )
    anonymous_adapt_bytes_per_client: int = Field(
        default=32 * 1024 * 1024, ge=0,
        description="The same cap per client address (the oldest finished adaptations of "
        "that address make room first).",
    )
    max_faces: int = Field(
        default=LIMITS.max_faces, ge=1, description="Largest accepted face count."
    )
    max_vertices: int = Field(
        default=LIMITS.max_vertices, ge=1, description="Largest vertex count."
    )
    adapt_timeout: float = Field(default=120.0, gt=0, description="Seconds one adaptation may run.")
    cpu_timeout: float = Field(
        default=60.0, gt=0,
        description="Seconds another CPU task (quality, descriptor, features) may run.",
    )
    pool_size: int = Field(
        default_factory=_default_pool_size, ge=1, description="Worker processes for CPU work."
    )
    queue_size: int = Field(
        default=16, ge=0,
        description="CPU tasks that may wait for a worker; beyond that requests get 503.",
    )
    pool_nice: int = Field(
        default=5, ge=0, le=19,
        description="Niceness added to the compute pool's workers (adaptations, retrieval, "
        "quality), so that on busy CPUs the API's event loop and the demo writes' lane run "
        "first; 0: the server's own priority.",
    )
    write_pool_size: int = Field(
        default=1, ge=0,
        description="Worker processes of the demo writes' own lane (POST /demos, POST "
        "/demos/{id}/grasps), so that adaptation traffic never queues ahead of a write; 0: "
        "writes share the compute pool.",
    )
    write_queue_size: int = Field(
        default=4, ge=0,
        description="Demo writes that may wait for a write worker; beyond that 503 with "
        "Retry-After.",
    )
    header_timeout: float = Field(
        default=10.0, gt=0,
        description="Seconds a client may take to send a request line and headers (from "
        "connecting, or from the first byte of a later request on a kept-alive connection); "
        "a slower one gets 408 and its connection is closed (`graspdb serve`).",
    )
    body_timeout: float = Field(
        default=60.0, gt=0,
        description="Seconds a request body may take to arrive; a slower client gets 408 "
        "request-timeout and its connection is closed.",
    )
    shutdown_timeout: float = Field(
        default=20.0, gt=0,
        description="Seconds `graspdb serve` waits on SIGTERM for open requests before it "
        "cancels them (uvicorn timeout_graceful_shutdown); running jobs are marked error.",
    )
    queue_timeout: float = Field(
        default=30.0, gt=0,
        description="Seconds a CPU task may wait for a free worker; past that the request gets "
        "503 overloaded with Retry-After (the time limits count from when the work starts).",
    )
    worker_memory: int = Field(
        default_factory=lambda: _default_worker_memory(),
        ge=0,
        description="Address-space limit of each worker process in MiB (RLIMIT_AS); a task "
        "that needs more fails alone with 422 memory-limit. 0: no limit. Default: 3 GiB, or "
        "less on a machine with less memory.",
    )
    retry_after: int = Field(default=5, ge=1, description="Retry-After seconds sent with a 503.")
    linf_max_contacts: int = Field(
        default=6, ge=0, le=16,
        description="epsilon_Linf is computed for grasps with at most this many contacts (its "
        "Minkowski-sum hull grows fast: ~0.15 s at 4, ~1 s at 6, ~3 s at 8); null beyond.",
    )
    demo_samples: int = Field(default=60, ge=10, description="Feature samples per demo mesh.")
    seed_dir: Path | None = Field(
        default=REPO_ROOT / "seed_data" / "library",
        description="Library folder loaded once into a fresh database; empty disables seeding.",
    )
    vector_index: Literal["auto", "exact"] = Field(
        default="auto",
        description="auto: pgvector's HNSW index on PostgreSQL where the extension is "
        "installed, else exact search in memory; exact: always the in-memory index.",
    )
    hnsw_ef_search: int = Field(
        default=100,
        ge=1, le=1000,
        description="pgvector hnsw.ef_search (candidate list per query).",
    )
    retrieval: Literal["combined", "sh"] = Field(
        default="combined",
        description="combined: the two-stage ranking (SH descriptor, then size and silhouettes "
        "for the best 10; docs/retrieval.md); sh (or shd): SH descriptor distance alone. The "
        "novelty check runs in both.",
    )
    retrieval_prefilter: int = Field(
        default=200, ge=1, le=10_000,
        description="With pgvector, the SH shortlist the combined ranking re-ranks (in memory "
        "it ranks every demo).",
    )
    novelty_alpha: float = Field(
        default=0.05, gt=0.0, le=0.5,
        description="False-novel rate of the library's own novelty threshold: conformal over "
        "the leave-one-out scores of the stored demos with a category fellow (at least 39 of "
        "them at 0.05, 19 at 0.1, else the fixed threshold; docs/retrieval.md).",
    )
    broker_url: str = Field(
        default="",
        description="Celery broker (e.g. redis://127.0.0.1:6379/0); set, POST /adapt jobs "
        "go to `graspdb worker` processes; empty keeps them in the in-process pool.",
    )
    task_retries: int = Field(
        default=2,
        ge=0, le=10, description="Redeliveries of an adaptation whose worker died mid-job.")
    broker_queue: str = Field(default="graspdb", min_length=1, max_length=100,
                              description="Celery queue the API nodes send jobs to.")
    visibility_timeout: float = Field(
        default=600.0, gt=0,
        description="Seconds before Redis hands an unacknowledged job (its worker "
        "died) to another worker; must exceed the longest job (adapt_timeout + 4 x "
        "cpu_timeout: an adaptation with simulate_rank=N and simulate=N).",
    )
    job_deadline: float = Field(
        default=3600.0, gt=0,
        description="A job unfinished this long after it was queued is marked error when read "
        "(its process or worker stopped, or the broker lost its message); must exceed "
        "adapt_timeout + 4 x cpu_timeout.",
    )
    migrate_on_start: bool = Field(default=True, description="Bring the schema to head at startup.")
    sim_decomposition: Literal["coacd", "convex_hull"] = Field(
        default="coacd",
        description="Collision geometry of simulated objects (POST /simulate, POST /adapt "
        "simulate and simulate_rank): CoACD's convex "
        "decomposition (stored once per mesh) or the single convex hull.")
    sim_decomposition_timeout: float = Field(
        default=60.0, gt=0,
        description="Seconds a CoACD decomposition may take; then the object collides as its "
        "hull and the result says so (a simulation job as a whole has adapt_timeout).")

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: object) -> object:
        if isinstance(value, str):
            return [k.strip() for k in value.split(",") if k.strip()]
        return value

    @field_validator("retrieval", mode="before")
    @classmethod
    def _shd_is_sh(cls, value: object) -> object:
        return "sh" if value == "shd" else value

    @field_validator("seed_dir", mode="before")
    @classmethod
    def _empty_is_none(cls, value: object) -> object:
        return None if value in ("", None) else value

    @model_validator(mode="after")
    def _default_url(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{(self.data_dir / 'graspdb.sqlite3').as_posix()}"
        return self

    def adapt_call_timeout(self, simulate_rank: int = 0) -> float:
        """Seconds the adaptation call of a job may run: ``adapt_timeout``, plus
        ``cpu_timeout`` with ``simulate_rank`` (the searched mesh's decomposition and the
        ranking's trials, within the same call)."""
        return self.adapt_timeout + (self.cpu_timeout if simulate_rank > 0 else 0.0)

    @property
    def longest_job(self) -> float:
        """Seconds the longest job may run: ``adapt_timeout + 4 cpu_timeout``.

        An adaptation with ``simulate_rank=N`` and ``simulate=N`` makes, one after the other,
        the query's descriptor call (``cpu_timeout``; with a ``demo_id`` and no query, the
        upload's facts for its stored decomposition instead), the adaptation with its ranking trials
        (:meth:`adapt_call_timeout`: ``adapt_timeout + cpu_timeout``), and for the trials the
        mesh's facts and the trials themselves (``cpu_timeout`` each); a simulation job runs
        within ``adapt_timeout`` after its ``cpu_timeout``-bounded mesh facts. Celery's hard
        limit and the checks of ``visibility_timeout`` and ``job_deadline`` count this."""
        return self.adapt_call_timeout(1) + 3 * self.cpu_timeout

    @model_validator(mode="after")
    def _visibility_exceeds_jobs(self) -> Settings:
        longest = self.longest_job
        if self.broker_url and self.visibility_timeout <= longest:
            raise ValueError(
                f"visibility_timeout ({self.visibility_timeout:g} s) must exceed adapt_timeout + "
                f"4 x cpu_timeout ({longest:g} s: the longest job, an adaptation with "
                f"simulate_rank=N and simulate=N), or Redis hands running jobs to a second "
                f"worker")
        if self.job_deadline <= longest:
            raise ValueError(
                f"job_deadline ({self.job_deadline:g} s) must exceed adapt_timeout + "
                f"4 x cpu_timeout ({longest:g} s), or running jobs are marked lost")
        return self

    @property
    def max_request_bytes(self) -> int:
        """Largest request body: one upload plus room for the form's other fields."""
        return self.max_upload_bytes + 1024 * 1024


@lru_cache
def get_settings() -> Settings:
    """The settings of this process (read from the environment once)."""
    return Settings()
