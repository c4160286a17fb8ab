"""Reliability figures: load held, faults injected and survived, hostile inputs, writes lost.

Run from the repository root (takes several minutes; real uvicorn servers on loopback):

    /work/venv/bin/python bench/reliability.py [--inputs 5000] [--writers 8] [--per-writer 50]
        [--adapt-clients 4] [--write-results]

1. Hostile input: every hand-made case of tests/reliability/corpus.py, then ``--inputs``
   generated cases, against a server with the default limits (500,000 faces, 50 MB); every
   answer must be a 4xx problem+json; peak RSS of the server's process group; /livez after.
2. Concurrency: ``--writers`` x ``--per-writer`` POST /demos with ``--adapt-clients`` POST /adapt
   clients at once: every 201 stored exactly once, no 5xx, no "database is locked".
3. Crash safety: three SIGKILLs of the server (and its workers) in the middle of write bursts
   with adaptation jobs pending, a restart after each; integrity, acknowledged demos, orphans,
   jobs left running.
4. Overload and faults: 16 concurrent /adapt on a pool of 1 worker + 2 queued (503 +
   Retry-After), a computation past the time limit (504, then healthy), a worker process
   SIGKILLed mid-request (then healthy).
5. Attacks (issue 14, bench/attacks.py): one-edge fans, n-gon faces, garbage uploads, slow
   clients, queue time against the time limit, id reuse and deletes during adaptations, hostile
   labels, Host reflection, HEAD, /readyz with a read key, SIGTERM during a job; each with its
   answer, seconds, peak RSS of the server's process group (every process under RLIMIT_AS
   ``--memory-mb``) and database growth. ``--sections attacks`` runs only this one.

The baseline the issue names is the goal itself (0 lost writes, 0 5xx); there is no other
implementation to compare with. Prints a table, writes bench/out/reliability.json and (with
--write-results) bench/results/reliability.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sys
import tempfile
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench import attacks as attack_bench  # noqa: E402
from tests.reliability import corpus, hostile  # noqa: E402
from tests.reliability.corpus import grasp  # noqa: E402
from tests.reliability.server import Server, proc_stats  # noqa: E402
from tests.reliability.writes import (  # noqa: E402
    Burst,
    check_database,
    demo_mesh,
    pending_job,
    post_demo,
    query_mesh,
    write_burst,
)

KEY = "bench-key-0123456789abcdef"
AUTH = {"X-API-Key": KEY}
BASE_ENV = {"GRASPDB_API_KEYS": KEY, "GRASPDB_SEED_DIR": ""}


def machine() -> dict[str, Any]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cores": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
            "date_utc": datetime.now(UTC).isoformat(timespec="seconds")}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# -- 1. hostile input -------------------------------------------------------------------------
def hostile_input(tmp: Path, n: int) -> dict[str, Any]:
    server = Server(tmp / "hostile", {**BASE_ENV}).start()
    server.start_sampling()
    try:
        idle = server.rss_bytes()
        fixed = corpus.every_fixed_case(tiny_faces=1_000_000)
        log(f"hostile: {len(fixed)} hand-made cases")
        a = hostile.run(server.base, fixed, concurrency=4, time_limit=120, headers=AUTH)
        log(f"hostile: {n} generated cases")
        b = hostile.run(server.base, corpus.cases(n, seed=0, tiny_faces=1_000_000),
                        concurrency=4, time_limit=120, headers=AUTH)
        livez = httpx.get(server.base + "/livez", timeout=10).status_code
        peak = server.stop_sampling()
        statuses = a.statuses + b.statuses
        return {"tried": a.tried + b.tried, "families": len(set(a.families) | set(b.families)),
                "statuses": dict(sorted(statuses.items())),
                "violations": a.violations + b.violations,
                "accepted_mutants": a.accepted_mutants + b.accepted_mutants,
                "server_errors": sum(v for k, v in statuses.items() if k >= 500 or k == 0),
                "max_seconds": max(a.max_seconds, b.max_seconds),
                "seconds": a.seconds + b.seconds, "idle_rss_mb": idle / 1e6,
                "peak_rss_mb": peak / 1e6, "livez_after": livez,
                "locked": "database is locked" in server.log()}
    finally:
        server.stop()


# -- 2. concurrency ---------------------------------------------------------------------------
def concurrency(tmp: Path, writers: int, per_writer: int, adapt_clients: int) -> dict[str, Any]:
    server = Server(tmp / "concurrency", {**BASE_ENV}).start()
    server.start_sampling()
    try:
        with server.client(headers=AUTH) as c:
            base = post_demo(c, 0, "base")
            assert base.status_code == 201, base.text
        log(f"concurrency: {writers} x {per_writer} writes, {adapt_clients} /adapt clients")
        burst = write_burst(server.base, writers=writers, per_writer=per_writer, headers=AUTH,
                            adapt_clients=adapt_clients, adapt_demo=base.json()["id"],
                            first_index=1, timeout=600)
        check = check_database(server.database, burst.acked)
        return {"writes": writers * per_writer, "acked": len(burst.acked),
                "statuses": dict(burst.statuses), "adapt_statuses": dict(burst.adapt_statuses),
                "connection_errors": dict(burst.errors), "bodies_5xx": burst.bodies_5xx[:5],
                "adapt_refusals": burst.adapt_refusals[:5],
                "seconds": burst.seconds, "writes_per_s": len(burst.acked) / burst.seconds,
                "integrity": check.integrity, "missing": len(check.missing),
                "duplicates": len(check.duplicates), "incomplete": len(check.incomplete),
                "orphans": check.orphans, "locked": "database is locked" in server.log(),
                "peak_rss_mb": server.stop_sampling() / 1e6}
    finally:
        server.stop()


# -- 3. crash safety --------------------------------------------------------------------------
def crash(tmp: Path, kills_after: tuple[int, ...] = (5, 20, 40)) -> dict[str, Any]:
    data = tmp / "crash"
    acked: dict[str, tuple[int, int]] = {}
    rounds = []
    server = Server(data, {**BASE_ENV}).start()
    with server.client(headers=AUTH) as c:
        base_id = post_demo(c, 0, "base").json()["id"]
    first = 1
    for k, after in enumerate(kills_after):
        burst, stop = Burst(), threading.Event()
        runner = threading.Thread(target=write_burst, kwargs=dict(
            base=server.base, writers=8, per_writer=50, headers=AUTH, adapt_clients=2,
            adapt_demo=base_id, adapt_wait=False, adapt_max=3, retries=50, stop=stop,
            out=burst, first_index=first, timeout=120))
        runner.start()
        deadline = time.monotonic() + 300
        while len(burst.acked) < after and time.monotonic() < deadline and runner.is_alive():
            time.sleep(0.02)
        pending = [pending_job(server.base, base_id, 10 * k + a) for a in range(3)]
        server.kill(signal.SIGKILL)
        stop.set()
        runner.join(timeout=300)
        log(f"crash {k + 1}: SIGKILL after {len(burst.acked)} acknowledged writes")
        acked.update(burst.acked)
        jobs = burst.jobs + pending  # this round's jobs: from the burst, and just before the kill
        first += 8 * 50
        server = Server(data, {**BASE_ENV}).start()
        check = check_database(server.database, acked)
        with server.client() as c:
            states = Counter()
            for job in jobs:
                row = c.get(f"/adaptations/{job}").json()
                interrupted = row["status"] == "error" and "restarted" in (
                    (row.get("error") or {}).get("detail", ""))
                states["interrupted" if interrupted else row["status"]] += 1
        rounds.append({"acked_before_kill": len(burst.acked), "acked_total": len(acked),
                       "integrity": check.integrity, "missing": len(check.missing),
                       "incomplete": len(check.incomplete),
                       "duplicates": len(check.duplicates), "orphans": check.orphans,
                       "unfinished_jobs": check.unfinished_jobs, "jobs": dict(states),
                       "bodies_5xx": burst.bodies_5xx[:3]})
    with server.client(headers=AUTH) as c:
        after_ok = post_demo(c, 5000, "after-crashes").status_code
    server.stop()
    return {"kills": len(kills_after), "rounds": rounds, "acked": len(acked),
            "lost": sum(r["missing"] + r["incomplete"] for r in rounds[-1:]),
            "write_after_restart": after_ok}


# -- 4. overload and faults -------------------------------------------------------------------
def worker_pids(server: Server) -> list[int]:
    """Pool workers: children of the forkserver inside the server's process group."""
    assert server.proc is not None
    procs = {}
    for pid, fields in proc_stats():
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if int(fields[2]) == server.proc.pid:
            procs[pid] = (int(fields[1]), cmd)
    forkservers = {p for p, (_, cmd) in procs.items() if b"forkserver" in cmd
                   and procs[p][0] == server.proc.pid}
    return [p for p, (ppid, _) in procs.items() if ppid in forkservers]


def overload(tmp: Path) -> dict[str, Any]:
    env = {**BASE_ENV, "GRASPDB_POOL_SIZE": "1", "GRASPDB_QUEUE_SIZE": "2",
           "GRASPDB_CPU_TIMEOUT": "4"}
    server = Server(tmp / "overload", env).start()
    server.start_sampling()
    out: dict[str, Any] = {}
    try:
        with server.client(headers=AUTH) as c:
            demo_id = post_demo(c, 0, "base").json()["id"]

        def adapt(a: int) -> httpx.Response:
            return httpx.post(server.base + "/adapt", files={"mesh": ("q.ply", query_mesh(a))},
                              data={"demo_id": str(demo_id)}, timeout=300)

        log("overload: 16 concurrent /adapt on capacity 3")
        t0 = time.perf_counter()
        with ThreadPoolExecutor(16) as ex:
            answers = list(ex.map(adapt, range(16)))
        out["burst_seconds"] = time.perf_counter() - t0
        out["burst_statuses"] = dict(Counter(r.status_code for r in answers))
        out["refusals_without_retry_after"] = sum(
            1 for r in answers if r.status_code == 503 and "retry-after" not in r.headers)
        out["peak_rss_mb"] = server.peak_rss / 1e6

        log("fault: a computation past the 4 s limit")
        mesh = demo_mesh(3, subdivisions=3)
        t0 = time.perf_counter()
        r = httpx.post(server.base + "/quality", files={"mesh": ("s.ply", mesh)},
                       data={"grasp": json.dumps(grasp(scale=1.0003, n=16)), "linf": "true"},
                       timeout=120)
        out["timeout_status"] = r.status_code
        out["timeout_seconds"] = time.perf_counter() - t0
        out["pool_replaced_after_timeout"] = "replacing the pool" in server.log()
        ok = httpx.post(server.base + "/quality", files={"mesh": ("s.ply", mesh)},
                        data={"grasp": json.dumps(grasp(scale=1.0003, n=3))}, timeout=120)
        out["healthy_after_timeout"] = ok.status_code

        log("fault: SIGKILL the worker in the middle of an /adapt")
        killed: list[int] = []
        box: dict[str, Any] = {}
        for attempt in range(5):  # until a kill lands while the request is in the worker
            th = threading.Thread(target=lambda a=attempt: box.update(r=adapt(99 + a)))
            th.start()
            while th.is_alive() and not killed:
                time.sleep(0.05)
                metrics = httpx.get(server.base + "/metrics", timeout=10).text
                if "graspdb_pool_in_use 1.0" in metrics:
                    time.sleep(0.3)  # into the computation
                    for pid in worker_pids(server):
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
            th.join(timeout=300)
            if killed:
                break
        out["worker_killed"] = len(killed)
        out["worker_kill_status"] = box["r"].status_code if "r" in box else None
        again = adapt(200)
        out["healthy_after_worker_kill"] = again.status_code
        out["livez_after"] = httpx.get(server.base + "/livez", timeout=10).status_code
        out["peak_rss_mb"] = server.stop_sampling() / 1e6
        out["server_alive"] = server.alive()
    finally:
        server.stop()
    return out


# -- report -----------------------------------------------------------------------------------
def table(res: dict[str, Any]) -> str:
    h, c, k, o = res["hostile"], res["concurrency"], res["crash"], res["overload"]
    last = k["rounds"][-1]
    jobs: Counter[str] = Counter()
    for r in k["rounds"]:
        jobs.update(r["jobs"])
    others = {x: n for x, n in jobs.items() if x != "interrupted"}
    rows = [
        ("hostile inputs tried (POST /demos, /adapt, /quality)",
         f"{h['tried']} in {h['families']} families", "≥ 5000"),
        ("answers: 4xx problem+json / 5xx or dropped",
         f"{h['tried'] - len(h['violations'])} / {h['server_errors']}", "all / 0"),
        ("slowest hostile answer", f"{h['max_seconds']:.1f} s", "< 120 s limit"),
        ("server RSS (process group) idle / peak under hostile input",
         f"{h['idle_rss_mb']:.0f} / {h['peak_rss_mb']:.0f} MB", "bounded"),
        ("/livez after the corpus", str(h["livez_after"]), "200"),
        (f"concurrent writes ({c['writes']} POST /demos, 8 writers + 4 /adapt clients)",
         f"{c['acked']} × 201, {c['writes_per_s']:.2f} writes/s", "all 201"),
        ("  5xx / 'database is locked' / duplicates / missing",
         f"{sum(v for s, v in c['statuses'].items() if s >= 500)} / {c['locked']} / "
         f"{c['duplicates']} / {c['missing']}", "0 / False / 0 / 0"),
        ("  /adapt answers during the writes", json.dumps(c["adapt_statuses"]), "200"),
        ("SIGKILLs mid-burst, restarts", f"{k['kills']}", "≥ 1"),
        ("  acknowledged writes lost (missing or incomplete)",
         f"{last['missing'] + last['incomplete']} of {k['acked']}", "0"),
        ("  integrity_check / orphan rows / jobs left running",
         f"{last['integrity']} / {sum(last['orphans'].values())} / {last['unfinished_jobs']}",
         "ok / 0 / 0"),
        ("  jobs pending at the kills: marked failed with a reason after the restart",
         f"{jobs.get('interrupted', 0)} (jobs that had finished before a kill: {others})",
         "every pending one"),
        ("overload: 16 concurrent /adapt, 1 worker + 2 queued",
         json.dumps(o["burst_statuses"]) + f", {o['refusals_without_retry_after']} 503 "
         "without Retry-After", "200 or 503+Retry-After"),
        ("time limit (4 s): /quality ε_L∞ of 16 contacts",
         f"{o['timeout_status']} after {o['timeout_seconds']:.1f} s, then "
         f"{o['healthy_after_timeout']}", "504, then 200"),
        ("worker SIGKILLed during an /adapt request (in the task or just after)",
         f"{o['worker_kill_status']} ({o['worker_killed']} killed), then "
         f"{o['healthy_after_worker_kill']}", "503 or 200, then 200"),
        ("peak RSS under overload and faults", f"{o['peak_rss_mb']:.0f} MB", "bounded"),
    ]
    lines = ["| measure | result | goal |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {g} |" for a, b, g in rows]
    return "\n".join(lines)


SECTIONS = ("hostile", "concurrency", "crash", "overload", "attacks")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=5000)
    ap.add_argument("--writers", type=int, default=8)
    ap.add_argument("--per-writer", type=int, default=50)
    ap.add_argument("--adapt-clients", type=int, default=4)
    ap.add_argument("--write-results", action="store_true")
    ap.add_argument("--sections", nargs="*", default=list(SECTIONS), choices=list(SECTIONS))
    attack_bench.add_arguments(ap)
    args = ap.parse_args()
    res: dict[str, Any] = {"machine": machine(), "args": vars(args)}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="graspdb-rel-") as d:
        tmp = Path(d)
        if "hostile" in args.sections:
            res["hostile"] = hostile_input(tmp, args.inputs)
        if "concurrency" in args.sections:
            res["concurrency"] = concurrency(tmp, args.writers, args.per_writer,
                                             args.adapt_clients)
        if "crash" in args.sections:
            res["crash"] = crash(tmp)
        if "overload" in args.sections:
            res["overload"] = overload(tmp)
        if "attacks" in args.sections:
            res["attacks"] = attack_bench.run_all(tmp, **attack_bench.from_args(args))
    res["machine"]["loadavg_end"] = list(os.getloadavg())
    res["seconds"] = time.perf_counter() - t0
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "reliability.json").write_text(json.dumps(res, indent=2, default=str))
    text = table(res) if all(k in res for k in SECTIONS[:4]) else ""
    if "attacks" in res:
        text += ("\n\n" if text else "") + attack_bench.table(res["attacks"])
    print(text)
    if args.write_results and not all(k in res for k in SECTIONS):
        raise SystemExit("--write-results needs every section")
    if res.get("hostile", {}).get("violations"):
        print("violations:", json.dumps(res["hostile"]["violations"][:10], indent=1))
    if args.write_results:
        m = res["machine"]
        md = [
            "## Reliability", "",
            f"Measured {m['date_utc']} on {m['cpu']}, {m['cores']} cores, {m['platform']}, "
            f"Python {m['python']}; load average {m['loadavg_start'][0]:.1f} at the start and "
            f"{m['loadavg_end'][0]:.1f} at the end (the machine is shared). "
            f"Total {res['seconds'] / 60:.1f} min.", "",
            "Command: `python bench/reliability.py --inputs "
            f"{args.inputs} --writers {args.writers} --per-writer {args.per_writer} "
            f"--adapt-clients {args.adapt_clients} --write-results`", "",
            "Real uvicorn servers on loopback with a temporary SQLite database, an API key, "
            "default limits (500,000 faces, 50 MB uploads) and the default pool "
            "(1 worker on 2 cores, 16 queued) unless stated.", "",
            text, "",
            f"Hostile status counts: `{json.dumps(res['hostile']['statuses'])}`; truncated or "
            f"bit-flipped files that were still valid meshes: "
            f"{res['hostile']['accepted_mutants']}.", "",
            "Memory bound: a request body is refused past `max_upload_bytes` + 1 MiB (413); a "
            "route reserves pool capacity *before* it reads the upload, so the server holds at "
            "most `pool_size + queue_size` meshes (each ≤ `max_upload_bytes`) at once, however "
            "many clients send; declared element counts over `max_faces`/`max_vertices` are "
            "refused before parsing. The peaks above are the resident memory of the whole "
            "process group (uvicorn, forkserver, workers) sampled every 0.2 s.", "",
            "The test suite (tests/reliability, real servers too) runs a smaller slice of each: "
            "183 hand-made + 300 generated inputs, 4 × 6 writes with 2 /adapt clients, one "
            "SIGKILL, a 6-request overload, the time limit.", "",
        ]
        (ROOT / "bench" / "results").mkdir(exist_ok=True)
        (ROOT / "bench" / "results" / "reliability.md").write_text("\n".join(md))


if __name__ == "__main__":
    main()
