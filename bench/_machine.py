"""What every benchmark records about the machine it ran on."""

from __future__ import annotations

import os
import platform
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo ("unknown" elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def machine_info(**extra: Any) -> dict[str, Any]:
    """Platform, Python, numpy, CPU model, cores, load average now, and the UTC date.

    The load average is there because the machine may be shared: wall-clock figures measured
    under load are inflated, and the reader should know.
    """
    load = list(os.getloadavg())
    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "loadavg": load,
        "loadavg_start": load,
        "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        **extra,
    }
