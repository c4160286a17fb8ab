"""POST /retrieve through the service with GRASPDB_RETRIEVAL=sh and =combined, side by side,
for this tree and a baseline revision (default ``main``) in the same run.

Run from the repository root:

    /work/venv/bin/python bench/service_retrieval.py [--demos 1000] [--requests 30]
        [--baseline-rev main] [--write-results]

The database is filled as bench/service.py fills it (a few seed demos prepared for real,
copied under distinct content hashes up to --demos rows, their retrieval features included);
then, for each mode, a real ``graspdb serve`` process answers --requests POST /retrieve at
concurrency 1. Also measured in this process, at the same size: the query's CPU work
(``compute.query_descriptor`` with and without the retrieval features) and the ranking itself
(``catalog.retrieval.retrieve`` over the in-memory table). Prints a table, writes
bench/out/service_retrieval.json and (with --write-results) bench/results/service_retrieval.md.

The baseline is ``git archive <rev>`` unpacked into a temporary folder; its server and its
in-process query cost run from there (same database, same machine, interleaved with this tree's
runs so that a change of the machine's load hits both). The query's feature cost is also
measured on a real 16k-face mesh of ``../shared/meshes`` when present.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
_spec = importlib.util.spec_from_file_location("bench_service", ROOT / "bench" / "service.py")
assert _spec is not None and _spec.loader is not None
_bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_bench)  # bench/service.py: fill, start_server, load (shared)
fill, free_port, load, machine, start_server = (
    _bench.fill, _bench.free_port, _bench.load, _bench.machine, _bench.start_server)

from graspcore.constants import LIMITS  # noqa: E402
from service.catalog.index import MemoryIndex  # noqa: E402
from service.catalog.retrieval import RetrievalTable, retrieve  # noqa: E402
from service.jobs import compute  # noqa: E402
from service.storage.db import Database  # noqa: E402


def median_ms(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


QUERY_COST = """
import json, statistics, sys, time
from graspcore.constants import LIMITS
from service.jobs import compute
data = open(sys.argv[1], "rb").read()
n = int(sys.argv[2])
def med(**kw):
    wall, cpu = [], []
    compute.query_descriptor(data=data, fmt="ply", limits=LIMITS, **kw)  # warm
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        compute.query_descriptor(data=data, fmt="ply", limits=LIMITS, **kw)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu)
d, f = med(with_features=False), med()
print(json.dumps({"descriptor_only_ms": d[0], "descriptor_only_cpu_ms": d[1],
                  "with_features_ms": f[0], "with_features_cpu_ms": f[1],
                  "features_ms": f[0] - d[0], "features_cpu_ms": f[1] - d[1]}))
"""
REAL_QUERY = ROOT.parent / "shared" / "meshes" / "mug" / "ycb_025_mug.ply"


def query_cost(tree: Path, mesh: Path, n: int) -> dict[str, float]:
    """compute.query_descriptor's median cost with and without the retrieval features, run by
    the code of ``tree`` in a fresh process (single-threaded BLAS, like the service's pool)."""
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", QUERY_COST, str(mesh), str(n)], cwd=tree,
                         env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def baseline_tree(rev: str, into: Path) -> Path:
    """``git archive rev`` unpacked into ``into``."""
    archive = subprocess.run(["git", "archive", rev], cwd=ROOT, check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def in_process(url: str, query: bytes, n: int) -> dict[str, float]:
    db = Database(url)
    index, table = MemoryIndex.load(db), RetrievalTable.load(db)
    q = compute.query_descriptor(data=query, fmt="ply", limits=LIMITS)
    out = {
        "query_descriptor_only_ms": median_ms(lambda: compute.query_descriptor(
            data=query, fmt="ply", limits=LIMITS, with_features=False), n),
        "query_with_features_ms": median_ms(lambda: compute.query_descriptor(
            data=query, fmt="ply", limits=LIMITS), n),
    }
    for mode in ("sh", "combined"):
        out[f"rank_{mode}_ms"] = median_ms(lambda mode=mode: retrieve(
            db, index, table, descriptor=q.descriptor, features=q.features, k=5, mode=mode), n)
    db.dispose()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demos", type=int, default=1000)
    ap.add_argument("--real", type=int, default=9, help="seed demos prepared for real")
    ap.add_argument("--requests", type=int, default=30)
    ap.add_argument("--baseline-rev", default="main",
                    help="git revision compared with this tree in the same run ('' = none)")
    ap.add_argument("--cost-repeats", type=int, default=15)
    ap.add_argument("--write-results", action="store_true")
    args = ap.parse_args()
    result: dict = {"machine": machine(), "demos": args.demos, "requests": args.requests,
                    "command": " ".join(sys.argv)}
    with tempfile.TemporaryDirectory() as tmp, tempfile.TemporaryDirectory() as btmp:
        data_dir = Path(tmp)
        trees = {"this tree": ROOT}
        if args.baseline_rev:
            trees[f"baseline {args.baseline_rev}"] = baseline_tree(args.baseline_rev,
                                                                   Path(btmp))
        url = f"sqlite:///{data_dir / 'graspdb.sqlite3'}"
        meshes = fill(url, args.demos, args.real)
        query = meshes[0].read_bytes()
        result["in_process"] = in_process(url, query, 9)
        queries = {"seed query": meshes[0]}
        if REAL_QUERY.exists():
            queries["real ycb_025_mug (16k faces)"] = REAL_QUERY
        cost: dict[str, dict[str, list]] = {q: {t: [] for t in trees} for q in queries}
        for _ in range(2):  # interleaved: the load changes for both trees alike
            for qname, qpath in queries.items():
                for tname, tree in trees.items():
                    cost[qname][tname].append(query_cost(tree, qpath, args.cost_repeats))
        result["query_cost"] = {q: {t: {k: statistics.median(r[k] for r in runs)
                                        for k in runs[0]} for t, runs in per.items()}
                                for q, per in cost.items()}
        rows = []
        for tname, tree in trees.items():
            for mode in ("sh", "combined"):
                port = free_port()
                proc = start_server(data_dir, port, {"GRASPDB_RETRIEVAL": mode,
                                                     "GRASPDB_POOL_SIZE": "1",
                                                     "PYTHONPATH": str(tree)}, cwd=tree)
                try:
                    base = f"http://127.0.0.1:{port}"

                    async def post(c: httpx.AsyncClient) -> httpx.Response:
                        return await c.post("/retrieve", files={"mesh": ("q.ply", query)},
                                            data={"k": "5"})

                    asyncio.run(load(base, post, 1, 3))  # warm the worker
                    cell = asyncio.run(load(base, post, 1, args.requests))
                    body = httpx.post(f"{base}/retrieve", files={"mesh": ("q.ply", query)},
                                      data={"k": "5"}, timeout=120).json()
                    cell.update(tree=tname, mode=mode, server_seconds=body["seconds"],
                                novel=body["novelty"]["novel"] if body["novelty"] else None)
                    rows.append(cell)
                finally:
                    proc.terminate()
                    proc.wait(30)
        result["rows"] = rows
    result["machine"]["loadavg_end"] = list(os.getloadavg())
    print(f"POST /retrieve, {args.demos} demos, concurrency 1, {args.requests} requests "
          f"({result['machine'].get('cpu', '')}, load {result['machine'].get('loadavg', '')})")
    print(f"{'tree':<14} {'GRASPDB_RETRIEVAL':<18} {'p50 ms':>8} {'p95 ms':>8} {'req/s':>7}")
    for r in rows:
        print(f"{r['tree']:<14} {r['mode']:<18} {r['p50_ms']:8.1f} {r['p95_ms']:8.1f} "
              f"{r['throughput_rps']:7.2f}")
    for q, per in result["query_cost"].items():
        for t, c in per.items():
            print(f"{q}, {t}: " + ", ".join(f"{k} {v:.1f}" for k, v in c.items()))
    print("in this process (median ms): " + ", ".join(
        f"{k} {v:.1f}" for k, v in result["in_process"].items()))
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "service_retrieval.json").write_text(json.dumps(result, indent=2))
    if args.write_results:
        lines = [
            "# POST /retrieve: combined two-stage ranking vs SH alone, through the service", "",
            f"Command: `{result['command']}`; machine: {json.dumps(result['machine'])}.", "",
            "| code | GRASPDB_RETRIEVAL | p50 ms | p95 ms | req/s |", "|---|---|---|---|---|",
            *[f"| {r['tree']} | {r['mode']} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | "
              f"{r['throughput_rps']:.2f} |" for r in rows], "",
            "The query's cost (`compute.query_descriptor`, median of "
            f"{args.cost_repeats} calls in a fresh process, two interleaved rounds; wall ms, CPU "
            "ms in brackets; features = with - without the retrieval features):", "",
            "| query | code | descriptor only | with features | features |",
            "|---|---|---|---|---|",
            *[f"| {q} | {t} | {c['descriptor_only_ms']:.1f} ({c['descriptor_only_cpu_ms']:.1f})"
              f" | {c['with_features_ms']:.1f} ({c['with_features_cpu_ms']:.1f}) | "
              f"{c['features_ms']:.1f} ({c['features_cpu_ms']:.1f}) |"
              for q, per in result["query_cost"].items() for t, c in per.items()], "",
            "In this process (this tree), median ms: " + ", ".join(
                f"{k} {v:.1f}" for k, v in result["in_process"].items()) + ".", "",
            "Both modes compute the upload's retrieval features (the novelty is reported in "
            "both), so the features column is what every query costs more than before the "
            "combined ranking was wired in; the two modes differ by the ranking itself "
            "(`rank_*_ms`) and by the machine's load.", ""]
        (ROOT / "bench" / "results" / "service_retrieval.md").write_text("\n".join(lines))

if __name__ == "__main__":
    main()
