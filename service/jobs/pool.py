"""A bounded process pool for CPU work (quality, descriptors, features, adaptation).

CPU work never runs in the event loop or inside a database transaction. The pool admits at most
``size + queue_size`` reservations at once; one more is refused at once with a 503 problem and a
``Retry-After`` header, so an overload never turns into a pile of waiting requests or a 5xx.

Each task gets a time limit twice over: inside the worker an interval timer raises
:class:`TaskTimeout` in the task (so the worker is free again), and the parent gives up ``grace``
seconds later and replaces the pool if a worker is stuck in native code. The timer keeps firing
every ``REARM_SECONDS`` after the limit: libraries that catch ``BaseException`` (trimesh does, in
places) can swallow one TaskTimeout, not all of them.

Tasks take keyword arguments only (``pool.run(compute.quality, timeout=..., data=..., ...)``).
They may report progress (stage, fraction) with :func:`service.jobs.progress.report`; the parent
keeps the latest report per job id in :attr:`WorkerPool.progress`. :func:`call_with_limit` is
the same time-limited call in the current process (a Celery worker's).
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from service.jobs import progress
from service.problems import Problem

log = logging.getLogger("graspdb.service")
GRACE_SECONDS = 5.0
REARM_SECONDS = 0.05
_PRELOAD = ["graspcore.mesh_io", "graspcore.quality", "service.jobs.compute"]


class TaskTimeout(BaseException):
    """Raised inside a worker when its task runs past the time limit.

    A BaseException, so that the ``except Exception`` of a parser (trimesh's loaders, graspcore's
    mesh intake) cannot turn it into "unparsable input".
    """


# -- worker side ----------------------------------------------------------------------------------
def _init_worker(queue: Any) -> None:
    progress.install(queue)  # reports go to the parent's reader thread
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C


def _on_alarm(_signum: int, _frame: Any) -> None:
    raise TaskTimeout()


def call_with_limit(fn: Callable[..., Any], kwargs: dict[str, Any], timeout: float,
                    job: str | None = None) -> Any:
    """``fn(**kwargs)`` in this process, interrupted by :class:`TaskTimeout` after ``timeout``
    seconds (and again every ``REARM_SECONDS``), its progress reports attributed to ``job``."""
    previous = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout, REARM_SECONDS)  # and again until it stops
    try:
        with progress.running(job):
            return fn(**kwargs)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _noop() -> None:
    import graspcore.mesh_io  # noqa: F401  (the import is the point)


# -- parent side ----------------------------------------------------------------------------------
@dataclass
class Slot:
    """A reservation of pool capacity; release it when the request is done."""

    pool: WorkerPool
    released: bool = False

    def release(self) -> None:
        if not self.released:
            self.released = True
            self.pool._slots.release()

    def __enter__(self) -> Slot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


class WorkerPool:
    """``size`` worker processes and at most ``queue_size`` more tasks waiting for one."""

    def __init__(self, size: int, queue_size: int, *, retry_after: int = 5) -> None:
        if size < 1:
            raise ValueError(f"pool size must be >= 1, got {size}")
        self.size = size
        self.capacity = size + queue_size
        self.retry_after = retry_after
        self._slots = threading.BoundedSemaphore(self.capacity)
        self._ctx = multiprocessing.get_context("forkserver")
        try:
            self._ctx.set_forkserver_preload(_PRELOAD)
        except Exception:  # preload is an optimisation only
            pass
        self._queue = self._ctx.Queue()
        self.progress: dict[str, tuple[str, float]] = {}
        self._executor = self._new_executor()
        self._replacing = threading.Lock()
        self._closed = False
        self.on_task: Callable[[str, float], None] | None = None  # (task name, seconds) hook
        # (job, stage, fraction) hook, called from the progress thread (e.g. writes the job row)
        self.on_progress: Callable[[tuple[str, str, float]], None] | None = None
        self._reader = threading.Thread(target=self._read_progress, daemon=True,
                                        name="graspdb-progress")
        self._reader.start()

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.size, mp_context=self._ctx, initializer=_init_worker,
            initargs=(self._queue,),
        )

    def _read_progress(self) -> None:
        while True:
            try:
                item = self._queue.get()
            except (EOFError, OSError, ValueError):
                return
            if item is None:
                return
            job, stage, fraction = item
            self.progress[job] = (stage, fraction)
            if self.on_progress is not None:
                try:
                    self.on_progress(item)
                except Exception:  # progress is best effort; the reader must keep reading
                    log.warning("could not record the progress of job %s", job, exc_info=True)

    @property
    def in_use(self) -> int:
        """Reservations currently held (running plus waiting tasks)."""
        return self.capacity - self._slots._value  # noqa: SLF001

    def reserve(self) -> Slot:
        """Reserve capacity for one request, or raise the 503 ``overloaded`` problem."""
        if self._closed or not self._slots.acquire(blocking=False):
            raise Problem(
                "overloaded",
                f"all {self.size} workers are busy and {self.capacity - self.size} tasks wait; "
                f"retry in {self.retry_after} s",
                headers={"Retry-After": str(self.retry_after)},
            )
        return Slot(self)

    async def run(
        self, fn: Callable[..., Any], /, *, timeout: float, job: str | None = None, **kwargs: Any
    ) -> Any:
        """Run ``fn(**kwargs)`` in a worker (the caller holds a :class:`Slot`) within
        ``timeout`` s.

        Raises the 504 ``timeout`` problem when the limit passes; re-raises the task's exception.
        """
        future, executor = self._submit(fn, kwargs, timeout, job)
        with self._accounted(fn, timeout, job, executor):
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout + GRACE_SECONDS)

    def run_sync(
        self, fn: Callable[..., Any], /, *, timeout: float, job: str | None = None, **kwargs: Any
    ) -> Any:
        """Blocking variant of :meth:`run` for threads and the CLI (the caller holds a slot)."""
        future, executor = self._submit(fn, kwargs, timeout, job)
        with self._accounted(fn, timeout, job, executor):
            return future.result(timeout + GRACE_SECONDS)

    @contextmanager
    def _accounted(self, fn: Callable[..., Any], timeout: float, job: str | None,
                   executor: ProcessPoolExecutor) -> Iterator[None]:
        """Around waiting for one task: time-outs and crashes as problems, the task timed."""
        t0 = time.perf_counter()
        try:
            yield
        except TaskTimeout:
            raise Problem("timeout", f"the computation took longer than {timeout:g} s") from None
        except TimeoutError:
            log.warning("a worker ignored its %g s time limit; replacing the pool", timeout)
            self._replace(executor)
            raise Problem("timeout", f"the computation took longer than {timeout:g} s") from None
        except BrokenProcessPool:
            raise self._crashed(executor) from None
        finally:
            if job is not None:
                self.progress.pop(job, None)
            if self.on_task is not None:
                self.on_task(getattr(fn, "__name__", "task"), time.perf_counter() - t0)

    def _submit(self, fn: Callable[..., Any], kwargs: dict[str, Any], timeout: float,
                job: str | None) -> tuple[Future[Any], ProcessPoolExecutor]:
        """Submit to the executor (and say which); one that broke while idle (a worker was
        killed between tasks) is replaced and the task submitted again, instead of failing the
        request."""
        executor = self._executor
        try:
            return executor.submit(call_with_limit, fn, kwargs, timeout, job), executor
        except BrokenProcessPool:
            log.error("the worker pool broke while idle (a worker died); replacing it")
            self._replace(executor)
            executor = self._executor
            return executor.submit(call_with_limit, fn, kwargs, timeout, job), executor

    def _crashed(self, executor: ProcessPoolExecutor) -> Problem:
        log.error("a worker process died; replacing the pool")
        self._replace(executor)
        return Problem("overloaded", "a worker process died and was replaced; retry",
                       headers={"Retry-After": str(self.retry_after)})

    def warm(self) -> None:
        """Start every worker now (imports included) instead of on the first request."""
        futures = [self._executor.submit(call_with_limit, _noop, {}, 120.0)
                   for _ in range(self.size)]
        for f in futures:
            f.result(timeout=120.0)

    def _replace(self, broken: ProcessPoolExecutor) -> None:
        """Replace ``broken`` with a fresh executor, unless another caller did already (jobs
        wait for the pool from several threads, and may see one breakage together)."""
        with self._replacing:
            old = self._executor
            if old is not broken:
                return
            self._executor = self._new_executor()
        processes = list(getattr(old, "_processes", {}).values())
        old.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.kill()

    def close(self) -> None:
        self._closed = True
        self._executor.shutdown(wait=True, cancel_futures=True)
        try:
            self._queue.put(None)
            self._reader.join(timeout=2)
            self._queue.close()
        except (OSError, ValueError):
            pass
