"""Send corpus cases to a running server and classify the answers."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import httpx

from tests.reliability.corpus import Case

PROBLEM = "application/problem+json"


@dataclass
class Outcome:
    """What the corpus run saw: status counts and every answer that broke the rules."""

    tried: int = 0
    accepted_mutants: int = 0
    """Truncated or bit-flipped files that still were valid meshes with an on-surface grasp."""
    statuses: Counter[int] = field(default_factory=Counter)
    families: Counter[str] = field(default_factory=Counter)
    violations: list[dict[str, Any]] = field(default_factory=list)
    max_seconds: float = 0.0
    seconds: float = 0.0


def send(client: httpx.Client, case: Case) -> httpx.Response:
    files = {"mesh": (case.filename, case.mesh)} if case.mesh is not None else None
    return client.post(case.endpoint, files=files, data=case.form)


def run(base: str, cases: Iterable[Case], *, concurrency: int = 2, time_limit: float = 120.0,
        headers: dict[str, str] | None = None) -> Outcome:
    """Post every case; a violation is anything but a 4xx problem+json within ``time_limit``."""
    out = Outcome()
    t_all = time.perf_counter()

    with httpx.Client(base_url=base, timeout=time_limit, headers=headers or {}) as client:
        def one(case: Case) -> tuple[Case, int, str, float, str]:
            t0 = time.perf_counter()
            try:
                r = send(client, case)
                return (case, r.status_code, r.headers.get("content-type", ""),
                        time.perf_counter() - t0, r.text[:300])
            except httpx.HTTPError as exc:
                return case, 0, "", time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"

        with ThreadPoolExecutor(concurrency) as ex:
            for case, status, ctype, seconds, text in ex.map(one, cases):
                out.tried += 1
                out.statuses[status] += 1
                out.families[case.family] += 1
                out.max_seconds = max(out.max_seconds, seconds)
                mutant = case.family.startswith(("truncated-", "bitflip-"))
                if mutant and 200 <= status < 300:
                    out.accepted_mutants += 1
                elif not (400 <= status < 500 and ctype.startswith(PROBLEM)):
                    out.violations.append({"family": case.family, "endpoint": case.endpoint,
                                           "status": status, "body": text,
                                           "seconds": round(seconds, 2)})
    out.seconds = time.perf_counter() - t_all
    return out
