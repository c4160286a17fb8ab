"""Benchmark of the REST service: a real uvicorn process on loopback.

Run from the repository root:

    /work/venv/bin/python bench/service.py [--demos 1000] [--requests 40] [--write-results]

Measures p50/p95 latency and throughput of GET /demos, POST /retrieve and POST /adapt at
concurrency 1, 4 and 16, then an overload burst (more concurrent CPU requests than the pool admits).
Baselines in the same run: for POST /retrieve and POST /adapt the same work as a library call in
this process (load_mesh + compute_descriptor + DemoIndex.query; and + pipeline.adapt), so the
service's own overhead is the difference.

The database is filled before the server starts: a few seed demos are prepared for real
(qualities, descriptor, features) and copied under distinct content hashes up to --demos rows,
so GET /demos pages real rows and the index holds --demos descriptors. Prints tables, writes
bench/out/service.json and (with --write-results) bench/results/service.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from graspcore.constants import LIMITS  # noqa: E402
from service.catalog.features import feature_version, features_from_bytes  # noqa: E402
from service.catalog.seeding import scan_library  # noqa: E402
from service.jobs.compute import prepare_demo  # noqa: E402
from service.storage import migrate  # noqa: E402
from service.storage import repository as repo  # noqa: E402
from service.storage.db import Database  # noqa: E402

LIBRARY = ROOT / "seed_data" / "library"
CONCURRENCY = (1, 4, 16)


def machine() -> dict:
    return machine_info()


def fill(url: str, n_demos: int, n_real: int) -> list[Path]:
    """Store n_real prepared seed demos and copies of them up to n_demos rows."""
    db = Database(url)
    migrate.upgrade(db.engine)
    items = scan_library(LIBRARY)[:n_real]
    prepared = []
    for item in items:
        data = item.mesh.read_bytes()
        grasps = json.loads(item.grasps.read_text())
        prepared.append((item, data, prepare_demo(data=data, fmt="ply", grasps=grasps,
                                                    limits=LIMITS, demo_samples=60)))
    with db.write_session() as s:
        for i in range(n_demos):
            item, data, p = prepared[i % len(prepared)]
            copy = dict(p, content_hash=p["content_hash"] if i < len(prepared)
                        else f"bench-copy-{i:06d}")
            repo.create_demo(s, name=f"{item.name}-{i}", category=item.category,
                             mesh_format="ply", mesh_bytes=data, prepared=copy)
    db.dispose()
    return [item.mesh for item in items]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(data_dir: Path, port: int, env_extra: dict[str, str],
                 cwd: Path = ROOT) -> subprocess.Popen:
    env = dict(os.environ, GRASPDB_DATA_DIR=str(data_dir), GRASPDB_SEED_DIR="",
               GRASPDB_PORT=str(port), GRASPDB_HOST="127.0.0.1", **env_extra)
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "--log-level",
                             "warning"], cwd=cwd, env=env)
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=2).status_code == 200:
                return proc
        except httpx.HTTPError:
            pass
        if proc.poll() is not None:
            raise SystemExit(f"server exited with {proc.returncode}")
        time.sleep(0.5)
    proc.terminate()
    raise SystemExit("server did not become ready")


async def load(base: str, make: Any, concurrency: int, total: int) -> dict[str, Any]:
    """Run ``total`` requests with ``concurrency`` in flight; latencies and status counts."""
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    refusals_without_retry_after = 0
    queue = list(range(total))

    async with httpx.AsyncClient(base_url=base, timeout=600) as client:
        async def worker() -> None:
            nonlocal refusals_without_retry_after
            while queue:
                queue.pop()
                t0 = time.perf_counter()
                r = await make(client)
                latencies.append(time.perf_counter() - t0)
                statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
                if r.status_code == 503 and "retry-after" not in r.headers:
                    refusals_without_retry_after += 1

        t0 = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        wall = time.perf_counter() - t0
    ok = sorted(lat for lat in latencies)
    q = statistics.quantiles(ok, n=20) if len(ok) >= 2 else ok * 19
    return {"concurrency": concurrency, "requests": total, "p50_ms": 1e3 * statistics.median(ok),
            "p95_ms": 1e3 * q[18], "throughput_rps": total / wall, "statuses": statuses,
            "server_errors": sum(v for k, v in statuses.items() if k >= 500 and k != 503),
            "refusals_503": statuses.get(503, 0),
            "refusals_without_retry_after": refusals_without_retry_after}


def library_retrieve(mesh_bytes: bytes, url: str) -> float:
    """The same retrieval as a library call: load, descriptor, index query (seconds)."""
    import numpy as np

    from graspcore.descriptor import DESCRIPTOR_VERSION, compute_descriptor
    from graspcore.mesh_io import load_mesh
    from graspcore.retrieval import DemoIndex

    db = Database(url)
    index = DemoIndex()
    with db.read_session() as s:
        for demo_id, blob, _category in repo.descriptors(s, version=DESCRIPTOR_VERSION):
            index.add(demo_id, np.frombuffer(blob, dtype="<f4"))
    db.dispose()
    t0 = time.perf_counter()
    index.query(compute_descriptor(load_mesh(mesh_bytes, "ply")).vector, 5)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=1000)
    ap.add_argument("--real", type=int, default=9, help="seed demos prepared for real")
    ap.add_argument("--requests", type=int, default=40, help="requests per cell (GET: x5)")
    ap.add_argument("--adapt-requests", type=int, default=8)
    ap.add_argument("--pairs", type=int, default=10, help="alternated POST /adapt + library runs")
    ap.add_argument("--write-results", action="store_true")
    args = ap.parse_args()
    info = machine()
    out: dict[str, Any] = {"machine": info, "args": vars(args), "cells": []}
    tmp = Path(tempfile.mkdtemp(prefix="graspdb-bench-"))
    url = f"sqlite:///{tmp / 'graspdb.sqlite3'}"
    t0 = time.perf_counter()
    meshes = fill(url, args.demos, args.real)
    print(f"filled {args.demos} demos in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    port = free_port()
    proc = start_server(tmp, port, {})
    base = f"http://127.0.0.1:{port}"
    query = meshes[1 % len(meshes)].read_bytes()
    try:
        async def get_demos(c: httpx.AsyncClient) -> httpx.Response:
            return await c.get("/demos", params={"skip": 500, "limit": 50})

        async def post_retrieve(c: httpx.AsyncClient) -> httpx.Response:
            return await c.post("/retrieve", files={"mesh": ("q.ply", query)}, data={"k": "5"})

        async def post_adapt(c: httpx.AsyncClient) -> httpx.Response:
            return await c.post("/adapt", files={"mesh": ("q.ply", query)}, data={"k": "3"})

        endpoints = [("GET /demos", get_demos, args.requests * 5),
                     ("POST /retrieve", post_retrieve, args.requests)]
        endpoints.append(("POST /adapt", post_adapt, args.adapt_requests))
        for name, make, total in endpoints:
            for conc in CONCURRENCY:
                cell = asyncio.run(load(base, make, conc, max(total, conc)))
                cell["endpoint"] = name
                out["cells"].append(cell)
                print(f"{name:<15} c={conc:<3} p50 {cell['p50_ms']:8.1f} ms  p95 "
                      f"{cell['p95_ms']:8.1f} ms  {cell['throughput_rps']:7.2f} req/s  "
                      f"{cell['statuses']}", file=sys.stderr)
        # overload: far more concurrent CPU requests than workers + queue
        burst = asyncio.run(load(base, post_retrieve, 64, 128))
        burst["endpoint"] = "POST /retrieve (overload burst)"
        out["overload"] = burst
        # baselines in the same run (the same work as library calls in this process)
        lib = sorted(library_retrieve(query, url) for _ in range(5))
        out["baseline"] = {"retrieve_library_ms": 1e3 * statistics.median(lib)}
        out["adapt_paired"] = paired_adapt(base, query, url, args.pairs)
        print(f"POST /adapt vs library, alternated x{args.pairs}: "
              f"{out['adapt_paired']}", file=sys.stderr)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    info["loadavg_end"] = list(os.getloadavg())
    report(out, args.write_results)


def make_library_adapt(query: bytes, url: str, k: int) -> Any:
    """A callable doing the adaptation as library calls in this process: load_mesh,
    compute_descriptor, DemoIndex.query, the candidates' meshes and cached features from the
    database, pipeline.adapt. Returns its seconds."""
    import numpy as np

    from graspcore.descriptor import DESCRIPTOR_VERSION, compute_descriptor
    from graspcore.grasp import parse_grasp
    from graspcore.mesh_io import load_mesh
    from graspcore.pipeline import AdaptParams, Candidate, adapt
    from graspcore.retrieval import DemoIndex

    db = Database(url)
    index = DemoIndex()
    with db.read_session() as s:
        for demo_id, blob, _category in repo.descriptors(s, version=DESCRIPTOR_VERSION):
            index.add(demo_id, np.frombuffer(blob, dtype="<f4"))

    def run() -> float:
        t0 = time.perf_counter()
        mesh = load_mesh(query, "ply")
        hits = index.query(compute_descriptor(mesh).vector, k)
        cands = []
        with db.read_session() as s:
            for demo_id, dist in hits:
                demo = repo.get_demo(s, demo_id=demo_id)
                data, fmt = repo.demo_mesh(s, demo_id=demo_id)
                blob = repo.demo_features_blob(s, demo_id=demo_id,
                                               version=feature_version(60))
                cands.append(Candidate(
                    demo_id=demo_id, mesh=load_mesh(data, fmt), distance=dist, name=demo.name,
                    grasps=[parse_grasp({"label": g.label, "contacts": g.contacts})
                            for g in demo.grasps],
                    features=features_from_bytes(blob) if blob else None))
        adapt(mesh, cands, AdaptParams(demo_samples=60))
        return time.perf_counter() - t0

    return run


def paired_adapt(base: str, query: bytes, url: str, n: int) -> dict[str, Any]:
    """POST /adapt and the same work as library calls, alternated (same load, same moment)."""
    library = make_library_adapt(query, url, 3)
    service, local = [], []
    with httpx.Client(base_url=base, timeout=600) as c:
        for _ in range(n):
            t0 = time.perf_counter()
            r = c.post("/adapt", files={"mesh": ("q.ply", query)}, data={"k": "3"})
            r.raise_for_status()
            service.append(time.perf_counter() - t0)
            local.append(library())
    ms, ml = statistics.median(service), statistics.median(local)
    return {"pairs": n, "service_ms": 1e3 * ms, "library_ms": 1e3 * ml,
            "overhead_percent": 100 * (ms - ml) / ml}


def report(out: dict[str, Any], write: bool) -> None:
    m = out["machine"]
    lines = ["| endpoint | concurrency | requests | p50 ms | p95 ms | req/s | statuses |",
             "|---|---|---|---|---|---|---|"]
    for c in out["cells"] + ([out["overload"]] if "overload" in out else []):
        lines.append(f"| {c['endpoint']} | {c['concurrency']} | {c['requests']} | "
                     f"{c['p50_ms']:.1f} | {c['p95_ms']:.1f} | {c['throughput_rps']:.2f} | "
                     f"{c['statuses']} |")
    base = out.get("baseline", {})
    lines += ["", "| baseline (library call, same run) | median ms |", "|---|---|"]
    lines += [f"| {k} | {v:.1f} |" for k, v in base.items()]
    if "adapt_paired" in out:
        p = out["adapt_paired"]
        lines += ["", "| POST /adapt vs the same work as library calls, alternated | median ms |",
                  "|---|---|", f"| POST /adapt (k=3, concurrency 1) | {p['service_ms']:.1f} |",
                  f"| library calls (load, descriptor, query, candidates, adapt) | "
                  f"{p['library_ms']:.1f} |",
                  f"| service overhead ({p['pairs']} pairs) | {p['overhead_percent']:+.1f} % |"]
    table = "\n".join(lines)
    print(table)
    outdir = ROOT / "bench" / "out"
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "service.json").write_text(json.dumps(out, indent=2))
    if write:
        cmd = "/work/venv/bin/python bench/service.py " + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in out["args"].items()
            if k != "write_results") + " --write-results"
        (ROOT / "bench" / "results" / "service.md").write_text(
            "## Service benchmark (bench/service.py)\n\n"
            f"Machine: {m['platform']}, {m['cpu']}, {m['cores']} cores, load average "
            f"{m['loadavg_start']} at start, {m.get('loadavg_end')} at end (shared with other "
            f"jobs). Date {m['date_utc']}.\n\nCommand: `{cmd}`\n\n{table}\n")


if __name__ == "__main__":
    main()
