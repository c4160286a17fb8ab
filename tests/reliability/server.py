"""A real graspdb server (``python -m service.cli serve``, uvicorn) on a free loopback port.

Used by tests/reliability and bench/reliability.py. The server runs in its own process group
(session), so that :meth:`Server.kill` reaches the uvicorn process and its worker processes
together, and :meth:`Server.rss_bytes` sums the resident memory of that whole group. With
``memory_limit`` every process of the group runs under that address-space limit (RLIMIT_AS),
so an attack that makes a worker run away fails in that worker, not on the machine.
Every wait is bounded.
"""

from __future__ import annotations

import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def proc_stats() -> Iterator[tuple[int, list[str]]]:
    """(pid, the fields of /proc/PID/stat after the command name) of every live process.

    ``fields[1]`` is the parent pid and ``fields[2]`` the process group (stat fields 4 and 5).
    """
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        yield int(entry), stat[stat.rindex(")") + 2:].split()


def group_rss_bytes(pgid: int) -> int:
    """Resident memory of every process in process group ``pgid`` (from /proc)."""
    total = 0
    page = os.sysconf("SC_PAGE_SIZE")
    for pid, fields in proc_stats():
        try:
            if int(fields[2]) != pgid:
                continue
            total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * page
        except (OSError, ValueError, IndexError):
            continue
    return total


class Server:
    """Start, probe, kill and restart one server on ``data_dir`` (SQLite file inside)."""

    def __init__(self, data_dir: Path, env: dict[str, str] | None = None,
                 args: tuple[str, ...] = (), memory_limit: int | None = None) -> None:
        self.data_dir = Path(data_dir)
        self.memory_limit = memory_limit
        """RLIMIT_AS (bytes) of the server process, inherited by its pool's workers."""
        self.args = tuple(args)  # more `graspdb serve` options, e.g. ("--workers", "2")
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.env = {"GRASPDB_SEED_DIR": "", "GRASPDB_POOL_SIZE": "1", **(env or {})}
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = self.data_dir / "server.log"
        self.peak_rss = 0
        self._sampling = False
        self._sampler: threading.Thread | None = None

    @property
    def database(self) -> Path:
        return self.data_dir / "graspdb.sqlite3"

    def start(self, timeout: float = 180.0) -> Server:
        env = dict(os.environ, GRASPDB_DATA_DIR=str(self.data_dir), GRASPDB_HOST="127.0.0.1",
                   GRASPDB_PORT=str(self.port), PYTHONPATH=str(ROOT), **self.env)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("ab")
        limit = self.memory_limit

        def cap() -> None:  # in the child, before exec: every process it forks inherits it
            if limit is not None:
                resource.setrlimit(resource.RLIMIT_AS, (limit, limit))

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--log-level", "info", *self.args],
            cwd=ROOT, env=env, stdout=log, stderr=log, start_new_session=True,
            preexec_fn=cap if limit is not None else None)
        log.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.base + "/readyz", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.kill()
        raise RuntimeError(f"server not ready within {timeout} s:\n{self.log()[-3000:]}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def rss_bytes(self) -> int:
        return group_rss_bytes(self.proc.pid) if self.proc is not None else 0

    def start_sampling(self, interval: float = 0.2) -> None:
        """Track the peak RSS of the server's process group in a background thread."""
        self._sampling = True

        def sample() -> None:
            while self._sampling:
                self.peak_rss = max(self.peak_rss, self.rss_bytes())
                time.sleep(interval)

        self._sampler = threading.Thread(target=sample, daemon=True)
        self._sampler.start()

    def stop_sampling(self) -> int:
        self._sampling = False
        if self._sampler is not None:
            self._sampler.join(timeout=5)
        return self.peak_rss

    def kill(self, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to the server's whole process group and reap the server."""
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=30)
        if sig != signal.SIGKILL:  # whatever of the group is left (workers) goes too
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10  # the group is gone once nothing in it has memory
        while group_rss_bytes(self.proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)

    def stop(self) -> None:
        self.stop_sampling()
        if self.alive():
            self.kill(signal.SIGTERM)

    def client(self, **kwargs: Any) -> httpx.Client:
        return httpx.Client(base_url=self.base, timeout=kwargs.pop("timeout", 120), **kwargs)
