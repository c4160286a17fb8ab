"""A bounded process pool for CPU work (quality, descriptors, features, adaptation).

CPU work never runs in the event loop or inside a database transaction. The pool admits at most
``size + queue_size`` reservations at once; one more is refused at once with a 503 problem and a
``Retry-After`` header, so an overload never turns into a pile of waiting requests or a 5xx.

A task's time limit counts from when a worker *starts* it, not from when it was submitted:
waiting for a free worker has its own bound, ``queue_timeout`` (503 ``overloaded`` with
``Retry-After``; a task that waited past it is dropped by the worker that finally picks it up,
unstarted). The worker announces each start (and its pid) on a pipe of its own, written
synchronously before the task runs (a feeder thread could starve behind a busy task).

Each task gets a time limit twice over: inside the worker an interval timer raises
:class:`TaskTimeout` in the task (so the worker is free again), and the parent gives up ``grace``
seconds later and kills that worker if it is stuck in native code. The timer keeps firing
every ``REARM_SECONDS`` after the limit: libraries that catch ``BaseException`` (trimesh does, in
places) can swallow one TaskTimeout, not all of them.

Each worker is a *lane* of its own: a one-process executor that is handed a task only when it
is idle, from a queue the parent keeps (a dispatcher thread). Killing a worker (a task past its
limit, or one the kernel killed) therefore breaks only its lane, whose one task is the one that
ran over: the tasks running in the other lanes go on untouched and the queued ones wait in the
parent, and the lane is replaced with a fresh process. A task that never started before its
lane broke (a worker that died while idle) is submitted once more.

Each worker runs under an address-space limit (``RLIMIT_AS``, ``memory_mb``): a computation that
needs more fails alone with :class:`MemoryError`, answered as the 422 ``memory-limit`` problem;
``nice`` lowers the workers' CPU priority (the adaptation pool's, so that on contended CPUs the
event loop and the demo writes' lane are served first).

Tasks take keyword arguments only (``pool.run(compute.quality, timeout=..., data=..., ...)``).
They may report progress (stage, fraction) with :func:`service.jobs.progress.report`; the parent
keeps the latest report per job id in :attr:`WorkerPool.progress`. :func:`call_with_limit` is
the same time-limited call in the current process (a Celery worker's).
"""

from __future__ import annotations

import asyncio
import functools
import logging
import multiprocessing
import os
import resource
import signal
import threading
import time
import uuid
from collections import deque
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
POLL_SECONDS = 0.02


class TaskTimeout(BaseException):
    """Raised inside a worker when its task runs past the time limit.

    A BaseException, so that the ``except Exception`` of a parser (trimesh's loaders, graspcore's
    mesh intake) cannot turn it into "unparsable input".
    """


class QueueExpired(BaseException):
    """Raised by a worker instead of starting a task that waited past its queue bound."""


# -- worker side ----------------------------------------------------------------------------------
_starts: Any = None


def limit_memory(memory_mb: int) -> None:
    """Cap this process's address space at ``memory_mb`` MiB (0: leave it)."""
    if memory_mb > 0:
        soft = memory_mb * 1024 * 1024
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        if hard != resource.RLIM_INFINITY:
            soft = min(soft, hard)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _init_worker(queue: Any, starts: Any = None, memory_mb: int = 0, nice: int = 0) -> None:
    global _starts
    _starts = starts
    progress.install(queue)  # reports go to the parent's reader thread
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    limit_memory(memory_mb)
    if nice > 0:
        os.nice(nice)  # below the API process and the write lane when the CPUs are contended


def _pooled(fn: Callable[..., Any], kwargs: dict[str, Any], timeout: float, job: str | None,
            token: str, start_by: float) -> Any:
    """A pool task: dropped unstarted past ``start_by`` (wall clock), else announced and run."""
    if time.time() > start_by:
        raise QueueExpired()
    if _starts is not None:
        _starts.put((token, os.getpid()))
    return call_with_limit(fn, kwargs, timeout, job)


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
class _Retry:
    again: bool = False


@dataclass
class _Lane:
    """One worker process (a one-process executor); given a task only when idle."""

    index: int
    executor: ProcessPoolExecutor


@dataclass
class _Task:
    """One submitted task: its future (set by the lane that ran it), its lane once dispatched,
    and when a worker started it."""

    future: Future[Any]
    args: tuple[Any, ...]
    token: str
    started: threading.Event
    pids: list[int]
    queue_deadline: float
    pool: WorkerPool
    executor: ProcessPoolExecutor | None = None

    def check_queue(self) -> None:
        """503 when no worker started the task within the queue bound."""
        if time.monotonic() > self.queue_deadline:
            self.future.cancel()  # still in the parent's queue: it is never dispatched
            raise self.pool._queue_full()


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
    """``size`` worker processes (lanes) and at most ``queue_size`` more tasks waiting for one."""

    def __init__(self, size: int, queue_size: int, *, retry_after: int = 5,
                 queue_timeout: float = 30.0, memory_mb: int = 0, nice: int = 0) -> None:
        if size < 1:
            raise ValueError(f"pool size must be >= 1, got {size}")
        self.size = size
        self.capacity = size + queue_size
        self.retry_after = retry_after
        self.queue_timeout = queue_timeout
        self.memory_mb = memory_mb
        self.nice = nice
        """Niceness the workers add to their own (0: the parent's priority)."""
        self._starts: dict[str, tuple[threading.Event, list[int]]] = {}
        self._slots = threading.BoundedSemaphore(self.capacity)
        self._ctx = multiprocessing.get_context("forkserver")
        try:
            self._ctx.set_forkserver_preload(_PRELOAD)
        except Exception:  # preload is an optimisation only
            pass
        self._queue = self._ctx.Queue()
        self._started_q = self._ctx.SimpleQueue()
        self.progress: dict[str, tuple[str, float]] = {}
        # jobs whose progress outlives each task (several tasks of one job in this process:
        # the entry stays between them, so the job's stage never falls back; the owner pops it)
        self.held: set[str] = set()
        self._lanes = [_Lane(i, self._new_executor()) for i in range(size)]
        self._free = list(range(size))[::-1]  # idle lanes (pop() takes lane 0 first)
        self._pending: deque[_Task] = deque()
        self._cond = threading.Condition()
        self._replacing = threading.Lock()
        self._closed = False
        self.on_task: Callable[[str, float], None] | None = None  # (task name, seconds) hook
        # (job, stage, fraction) hook, called from the progress thread (e.g. writes the job row)
        self.on_progress: Callable[[tuple[str, str, float]], None] | None = None
        self._reader = threading.Thread(target=self._read_progress, daemon=True,
                                        name="graspdb-progress")
        self._reader.start()
        self._start_reader = threading.Thread(target=self._read_starts, daemon=True,
                                              name="graspdb-starts")
        self._start_reader.start()
        self._dispatcher = threading.Thread(target=self._dispatch, daemon=True,
                                            name="graspdb-dispatch")
        self._dispatcher.start()

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=1, mp_context=self._ctx, initializer=_init_worker,
            initargs=(self._queue, self._started_q, self.memory_mb, self.nice),
        )

    @property
    def _executor(self) -> ProcessPoolExecutor:
        """The first lane's executor (the only one of a one-worker pool)."""
        return self._lanes[0].executor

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

    def _read_starts(self) -> None:
        while True:
            try:
                item = self._started_q.get()
            except (EOFError, OSError, ValueError):
                return
            if item is None:
                return
            token, pid = item
            start = self._starts.get(token)
            if start is not None:
                start[1].append(int(pid))
                start[0].set()

    # -- dispatching: a task goes to an idle lane, in submission order -------------------------
    def _dispatch(self) -> None:
        while True:
            with self._cond:
                while not self._closed and not (self._pending and self._free):
                    self._cond.wait()
                if self._closed:
                    return
                task = self._pending.popleft()
                if not task.future.set_running_or_notify_cancel():
                    continue  # given up while it waited (its queue bound)
                lane = self._lanes[self._free.pop()]
            self._start_on(lane, task)

    def _start_on(self, lane: _Lane, task: _Task) -> None:
        """Submit ``task`` to the idle ``lane``; a lane that broke while idle (its worker died
        between tasks) is replaced first."""
        for _ in range(2):
            executor = lane.executor
            try:
                inner = executor.submit(_pooled, *task.args)
            except BrokenProcessPool:
                log.error("a worker died while idle; replacing it")
                self._replace(executor)
                continue
            except RuntimeError as exc:  # shut down: the pool is closing
                self._fail(task, lane, BrokenProcessPool(str(exc)))
                return
            task.executor = executor
            inner.add_done_callback(functools.partial(self._done, lane, task))
            return
        self._fail(task, lane, BrokenProcessPool("no worker could be started"))

    def _done(self, lane: _Lane, task: _Task, inner: Future[Any]) -> None:
        if inner.cancelled():
            self._fail(task, lane, BrokenProcessPool("the pool was shut down"))
            return
        exc = inner.exception()
        if exc is None:
            task.future.set_result(inner.result())
        else:
            task.future.set_exception(exc)
        self._release(lane)

    def _fail(self, task: _Task, lane: _Lane, exc: BaseException) -> None:
        if not task.future.done():
            task.future.set_exception(exc)
        self._release(lane)

    def _release(self, lane: _Lane) -> None:
        with self._cond:
            self._free.append(lane.index)
            self._cond.notify()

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
        ``timeout`` s of its start, after at most ``queue_timeout`` s of waiting for one.

        Raises the 504 ``timeout`` problem when the limit passes, 503 ``overloaded`` when no
        worker took it in time, 422 ``memory-limit``; re-raises the task's exception.
        """
        for attempt in (1, 2):
            task = self._submit(fn, kwargs, timeout, job)
            with self._accounted(fn, timeout, job, task, last=attempt == 2) as retry:
                while not task.started.is_set() and not task.future.done():
                    task.check_queue()
                    await asyncio.sleep(POLL_SECONDS)
                return await asyncio.wait_for(asyncio.wrap_future(task.future),
                                              timeout + GRACE_SECONDS)
            if not retry.again:
                break
        raise AssertionError("unreachable")  # pragma: no cover

    def run_sync(
        self, fn: Callable[..., Any], /, *, timeout: float, job: str | None = None, **kwargs: Any
    ) -> Any:
        """Blocking variant of :meth:`run` for threads and the CLI (the caller holds a slot)."""
        for attempt in (1, 2):
            task = self._submit(fn, kwargs, timeout, job)
            with self._accounted(fn, timeout, job, task, last=attempt == 2) as retry:
                while not task.started.wait(POLL_SECONDS) and not task.future.done():
                    task.check_queue()
                return task.future.result(timeout + GRACE_SECONDS)
            if not retry.again:
                break
        raise AssertionError("unreachable")  # pragma: no cover

    @contextmanager
    def _accounted(self, fn: Callable[..., Any], timeout: float, job: str | None, task: _Task,
                   *, last: bool) -> Iterator[_Retry]:
        """Around waiting for one task: time-outs, crashes and memory as problems, the task
        timed; ``retry.again`` is set (and nothing raised) when the task's lane broke before
        the task started (its worker died while idle), so it may be submitted once more."""
        t0 = time.perf_counter()
        retry = _Retry()
        try:
            yield retry
        except TaskTimeout:
            raise Problem("timeout", f"the computation took longer than {timeout:g} s") from None
        except QueueExpired:
            raise self._queue_full() from None
        except TimeoutError:
            log.warning("a worker ignored its %g s time limit; killing it", timeout)
            self._kill(task)
            raise Problem("timeout", f"the computation took longer than {timeout:g} s") from None
        except MemoryError:
            raise Problem(
                "memory-limit", f"the computation needed more memory than the worker limit of "
                f"{self.memory_mb} MiB (GRASPDB_WORKER_MEMORY); try a smaller mesh") from None
        except BrokenProcessPool:
            if not task.started.is_set() and not last and not self._closed:
                log.warning("a task's worker died before it started the task; resubmitting")
                retry.again = True
            else:
                raise self._crashed(task.executor) from None
        finally:
            self._starts.pop(task.token, None)
            if job is not None and job not in self.held:
                self.progress.pop(job, None)
            if self.on_task is not None:
                self.on_task(getattr(fn, "__name__", "task"), time.perf_counter() - t0)

    def _queue_full(self) -> Problem:
        return Problem(
            "overloaded", f"no worker was free within {self.queue_timeout:g} s "
            f"(GRASPDB_QUEUE_TIMEOUT); retry in {self.retry_after} s",
            headers={"Retry-After": str(self.retry_after)})

    def _submit(self, fn: Callable[..., Any], kwargs: dict[str, Any], timeout: float,
                job: str | None) -> _Task:
        """Queue a task for the next idle lane (the dispatcher thread hands it over)."""
        token = uuid.uuid4().hex
        start: tuple[threading.Event, list[int]] = (threading.Event(), [])
        self._starts[token] = start
        start_by = time.time() + self.queue_timeout
        # the parent waits a second longer than the worker's own bound, so that a task the
        # worker started just in time is not given up while it runs
        task = _Task(Future(), (fn, kwargs, timeout, job, token, start_by), token, start[0],
                     start[1], time.monotonic() + self.queue_timeout + 1.0, self)
        with self._cond:
            if self._closed:
                task.future.set_exception(BrokenProcessPool("the pool is closed"))
            else:
                self._pending.append(task)
                self._cond.notify()
        return task

    def _kill(self, task: _Task) -> None:
        """Kill the worker stuck in ``task`` and replace its lane (no other task ran there)."""
        for pid in task.pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        if task.executor is not None:
            self._replace(task.executor)

    def _crashed(self, executor: ProcessPoolExecutor | None) -> Problem:
        log.error("a worker process died; replacing it")
        if executor is not None:
            self._replace(executor)
        return Problem("overloaded", "a worker process died and was replaced; retry",
                       headers={"Retry-After": str(self.retry_after)})

    def warm(self) -> None:
        """Start every worker now (imports included) instead of on the first request."""
        futures = [lane.executor.submit(call_with_limit, _noop, {}, 120.0)
                   for lane in self._lanes]
        for f in futures:
            f.result(timeout=120.0)

    def _replace(self, broken: ProcessPoolExecutor) -> None:
        """Give the lane of ``broken`` a fresh executor, unless another caller did already
        (jobs wait for the pool from several threads, and may see one breakage together)."""
        with self._replacing:
            lane = next((x for x in self._lanes if x.executor is broken), None)
            if lane is None or self._closed:
                return
            lane.executor = self._new_executor()
        processes = list(getattr(broken, "_processes", {}).values())
        broken.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.kill()

    def close(self, *, kill: bool = False) -> None:
        """Stop the pool: wait for running tasks, or (``kill``, at service shutdown: their jobs
        are marked as stopped) kill the workers at once. Queued tasks are not started."""
        with self._cond:
            self._closed = True
            pending = list(self._pending)
            self._pending.clear()
            self._cond.notify_all()
        for task in pending:
            if task.future.set_running_or_notify_cancel():
                task.future.set_exception(BrokenProcessPool("the pool was closed"))
        for lane in self._lanes:
            if kill:
                processes = list(getattr(lane.executor, "_processes", {}).values())
                lane.executor.shutdown(wait=False, cancel_futures=True)
                for p in processes:
                    p.kill()
            else:
                lane.executor.shutdown(wait=True, cancel_futures=True)
        try:
            self._queue.put(None)
            self._started_q.put(None)
            self._reader.join(timeout=2)
            self._start_reader.join(timeout=2)
            self._dispatcher.join(timeout=2)
            self._queue.close()
            self._started_q.close()
        except (OSError, ValueError):
            pass
