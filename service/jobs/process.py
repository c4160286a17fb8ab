"""This process's identity, and whether the process behind another identity still runs.

An identity is ``"<host>:<pid>:<start>"``, where ``start`` is the process's start time in clock
ticks since boot (``/proc/<pid>/stat`` field 22), so a pid that the kernel reused for another
process does not count as the same process. Where ``/proc`` is missing, ``start`` is 0 and only
the pid is checked.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path


def _start_ticks(pid: int) -> int | None:
    """Start time of ``pid`` (clock ticks since boot), 0 without /proc, None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        if not Path("/proc/self/stat").exists():  # no procfs here: ask the kernel
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return None
            except PermissionError:
                return 0
            return 0
        return None
    except OSError:
        return None
    return int(stat[stat.rindex(")") + 2:].split()[19])


def host() -> str:
    return socket.gethostname()[:80]


_own: tuple[int, str] | None = None  # (pid, identity) of this process, once computed


def identity(pid: int | None = None) -> str:
    """``"<host>:<pid>:<start>"`` of this process (or of ``pid`` on this host)."""
    global _own
    if pid is None:
        if _own is None or _own[0] != os.getpid():  # computed again in a forked child
            _own = (os.getpid(), identity(os.getpid()))
        return _own[1]
    return f"{host()}:{pid}:{_start_ticks(pid) or 0}"


def is_gone(owner: str | None) -> bool:
    """True when ``owner`` is a process of this host that no longer runs (or is unknown).

    None (no owner recorded) counts as gone. Processes of other hosts cannot be checked from
    here and count as running; their jobs are left to the job deadline.
    """
    if not owner:
        return True
    try:
        h, pid_text, start_text = owner.rsplit(":", 2)
        pid, start = int(pid_text), int(start_text)
    except ValueError:
        return True
    if h != host():
        return False
    if pid == os.getpid():
        return True  # a restarted container reuses its pid: the jobs were its predecessor's
    now = _start_ticks(pid)
    return now is None or (start != 0 and now != start)
