"""POST /retrieve through the service with GRASPDB_RETRIEVAL=sh and =combined, side by side.

Run from the repository root:

    /work/venv/bin/python bench/service_retrieval.py [--demos 1000] [--requests 30]
        [--write-results]

The database is filled as bench/service.py fills it (a few seed demos prepared for real,
copied under distinct content hashes up to --demos rows, their retrieval features included);
then, for each mode, a real ``graspdb serve`` process answers --requests POST /retrieve at
concurrency 1. Also measured in this process, at the same size: the query's CPU work
(``compute.query_descriptor`` with and without the retrieval features) and the ranking itself
(``catalog.retrieval.retrieve`` over the in-memory table). Prints a table, writes
bench/out/service_retrieval.json and (with --write-results) bench/results/service_retrieval.md.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import statistics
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
    ap.add_argument("--write-results", action="store_true")
    args = ap.parse_args()
    result: dict = {"machine": machine(), "demos": args.demos, "requests": args.requests,
                    "command": " ".join(sys.argv)}
    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp)
        url = f"sqlite:///{data_dir / 'graspdb.sqlite3'}"
        meshes = fill(url, args.demos, args.real)
        query = meshes[0].read_bytes()
        result["in_process"] = in_process(url, query, 9)
        rows = []
        for mode in ("sh", "combined"):
            port = free_port()
            proc = start_server(data_dir, port, {"GRASPDB_RETRIEVAL": mode,
                                                 "GRASPDB_POOL_SIZE": "1"})
            try:
                base = f"http://127.0.0.1:{port}"

                async def post(c: httpx.AsyncClient) -> httpx.Response:
                    return await c.post("/retrieve", files={"mesh": ("q.ply", query)},
                                        data={"k": "5"})

                asyncio.run(load(base, post, 1, 3))  # warm the worker
                cell = asyncio.run(load(base, post, 1, args.requests))
                body = httpx.post(f"{base}/retrieve", files={"mesh": ("q.ply", query)},
                                  data={"k": "5"}, timeout=120).json()
                cell.update(mode=mode, server_seconds=body["seconds"],
                            novel=body["novelty"]["novel"] if body["novelty"] else None)
                rows.append(cell)
            finally:
                proc.terminate()
                proc.wait(30)
        result["rows"] = rows
    print(f"POST /retrieve, {args.demos} demos, concurrency 1, {args.requests} requests "
          f"({result['machine'].get('cpu', '')}, load {result['machine'].get('loadavg', '')})")
    print(f"{'GRASPDB_RETRIEVAL':<18} {'p50 ms':>8} {'p95 ms':>8} {'req/s':>7}")
    for r in rows:
        print(f"{r['mode']:<18} {r['p50_ms']:8.1f} {r['p95_ms']:8.1f} {r['throughput_rps']:7.2f}")
    print("in this process (median ms): " + ", ".join(
        f"{k} {v:.1f}" for k, v in result["in_process"].items()))
    out = ROOT / "bench" / "out"
    out.mkdir(exist_ok=True)
    (out / "service_retrieval.json").write_text(json.dumps(result, indent=2))
    if args.write_results:
        lines = [
            "# POST /retrieve: combined two-stage ranking vs SH alone, through the service", "",
            f"Command: `{result['command']}`; machine: {json.dumps(result['machine'])}.", "",
            "| GRASPDB_RETRIEVAL | p50 ms | p95 ms | req/s |", "|---|---|---|---|",
            *[f"| {r['mode']} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | "
              f"{r['throughput_rps']:.2f} |" for r in rows], "",
            "In this process, median ms: " + ", ".join(
                f"{k} {v:.1f}" for k, v in result["in_process"].items()) + ".", "",
            "Both modes compute the upload's retrieval features (the novelty is reported in "
            "both), so `query_with_features_ms - query_descriptor_only_ms` is what every "
            "query costs more than before the combined ranking was wired in; the two rows "
            "differ by the ranking itself (`rank_*_ms`) and by the machine's load.", ""]
        (ROOT / "bench" / "results" / "service_retrieval.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
