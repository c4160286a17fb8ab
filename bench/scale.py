"""Scale-out benchmark: pgvector HNSW against exact search, and /adapt throughput per worker count.

Run from the repository root (PostgreSQL with pgvector and Redis at 127.0.0.1):

    /work/venv/bin/python bench/scale.py [--sizes 10000 100000] [--queries 200] [--jobs 16]
        [--write-results]

Retrieval. Real descriptors of the meshes in seed_data/library and ../shared/meshes are the
seeds; the database is filled with N synthetic descriptors around them (a random seed mixed
with a second one by up to 50 %, plus Gaussian noise of 0.3x the real descriptors' spread, then
unit-normalised like graspcore's), in a database of its own (``graspdb_bench``), migrated like
the service, with the HNSW index of migration 0002 built after the load. Queries are fresh
descriptors from the same process. For each N: the latency of the service's query
(:class:`service.storage.pgvector.PgVectorIndex`, HNSW at several ``ef_search``), of PostgreSQL's
exact scan, and of the in-memory exact index the SQLite default uses (graspcore's DemoIndex),
and recall@10 of HNSW against the exact top 10.

Throughput. An API (the FastAPI app in this process) with GRASPDB_BROKER_URL queues --jobs
adaptations (wait=false) on an SQLite database seeded with two demos; 1 then 2 ``graspdb
worker`` processes (one pool process each) run them; jobs/s from the first submit to the last
finish (seen by a COUNT on the jobs table every 50 ms). Prints tables, writes
bench/out/scale.json and (--write-results) bench/results/scale.md.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sqlalchemy import create_engine, text  # noqa: E402

from graspcore.descriptor import DESCRIPTOR_VERSION, compute_descriptor  # noqa: E402
from graspcore.mesh_io import load_mesh  # noqa: E402
from graspcore.retrieval import DemoIndex  # noqa: E402
from service.storage import migrate  # noqa: E402
from service.storage import pgvector as vector_index  # noqa: E402
from service.storage.db import Database  # noqa: E402

PG = "postgresql+psycopg://postgres@127.0.0.1:5432"
BENCH_DB = "graspdb_bench"
REDIS = "redis://127.0.0.1:6379/14"
EF_SEARCH = (40, 100, 200)


def machine() -> dict[str, Any]:
    cpu = "unknown"
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cores": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
            "date_utc": datetime.now(UTC).isoformat(timespec="seconds")}


def seed_descriptors() -> np.ndarray:
    paths = sorted((ROOT / "seed_data" / "library").glob("*/*.ply"))
    shared = ROOT.parent.parent / "shared" / "meshes"
    shared = shared if shared.is_dir() else Path("/work/shared/meshes")
    paths += sorted(shared.glob("*/*.ply"))
    out = []
    for p in paths:
        try:
            out.append(compute_descriptor(load_mesh(p.read_bytes(), "ply")).vector)
        except Exception as exc:  # a mesh the descriptor refuses is left out, and said so
            print(f"  skipped {p.name}: {exc}", file=sys.stderr)
    return np.asarray(out, dtype=np.float32)


def synthetic(seeds: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    diffs = seeds[:, None, :] - seeds[None, :, :]
    spread = float(np.median(np.linalg.norm(diffs, axis=2)[np.triu_indices(len(seeds), 1)]))
    sigma = 0.3 * spread / np.sqrt(seeds.shape[1])
    a, b = rng.integers(0, len(seeds), n), rng.integers(0, len(seeds), n)
    t = rng.uniform(0, 0.5, (n, 1))
    v = (1 - t) * seeds[a] + t * seeds[b] + sigma * rng.normal(size=(n, seeds.shape[1]))
    return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


def fresh_database() -> str:
    admin = create_engine(f"{PG}/test", isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f"DROP DATABASE IF EXISTS {BENCH_DB} WITH (FORCE)"))
        c.execute(text(f"CREATE DATABASE {BENCH_DB}"))
    admin.dispose()
    return f"{PG}/{BENCH_DB}"


def load(url: str, vectors: np.ndarray) -> dict[str, float]:
    """COPY demos + descriptors (trigger converts), then build the HNSW index; timings."""
    db = Database(url)
    migrate.upgrade(db.engine)
    raw = db.engine.raw_connection()
    t0 = time.perf_counter()
    try:
        cur = raw.cursor()
        cur.execute(f"DROP INDEX {vector_index.HNSW_INDEX}")
        now = datetime.now(UTC)
        with cur.copy("COPY demos (id, name, category, mesh_format, mesh_bytes, content_hash, "
                      "n_vertices, n_faces, n_grasps, watertight, created_at) FROM STDIN") as cp:
            for i in range(len(vectors)):
                cp.write_row((i + 1, f"d{i}", f"c{i % 20}", "ply", b"", f"h{i}", 3, 1, 0,
                              False, now))
        with cur.copy("COPY demo_features (demo_id, descriptor, descriptor_version, "
                      "feature_version, computed_at) FROM STDIN") as cp:
            for i, v in enumerate(vectors):
                cp.write_row((i + 1, v.astype("<f4").tobytes(), DESCRIPTOR_VERSION, "", now))
        raw.commit()
        t1 = time.perf_counter()
        cur.execute("SET maintenance_work_mem = '2GB'")
        cur.execute("SET max_parallel_maintenance_workers = 1")
        cur.execute(f"CREATE INDEX {vector_index.HNSW_INDEX} ON demo_features USING hnsw "
                    f"(embedding vector_l2_ops) WITH (m = {vector_index.HNSW_M}, "
                    f"ef_construction = {vector_index.HNSW_EF_CONSTRUCTION})")
        raw.commit()
        t2 = time.perf_counter()
    finally:
        raw.close()
    with db.engine.connect().execution_options(isolation_level="AUTOCOMMIT") as c:
        c.execute(text("VACUUM ANALYZE demo_features"))
    db.dispose()
    return {"load_s": t1 - t0, "index_build_s": t2 - t1}


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q))


def retrieval(sizes: list[int], n_queries: int, seed: int) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    seeds = seed_descriptors()
    print(f"{len(seeds)} real seed descriptors")
    rows = []
    for n in sizes:
        vectors = synthetic(seeds, n, rng)
        queries = synthetic(seeds, n_queries, rng)
        url = fresh_database()
        timings = load(url, vectors)
        print(f"N={n}: loaded in {timings['load_s']:.1f} s, HNSW built in "
              f"{timings['index_build_s']:.1f} s")
        memory = DemoIndex()
        memory.add_many(list(range(1, n + 1)), vectors)
        truth, mem_ms = [], []
        for q in queries:
            t = time.perf_counter()
            truth.append([i for i, _ in memory.query(q, 10)])
            mem_ms.append(1000 * (time.perf_counter() - t))
        db = Database(url)
        variants: list[tuple[str, vector_index.PgVectorIndex]] = [
            (f"pgvector HNSW ef_search={ef}",
             vector_index.PgVectorIndex(db, DESCRIPTOR_VERSION, ef_search=ef))
            for ef in EF_SEARCH]
        variants.append(("PostgreSQL exact scan", vector_index.PgVectorIndex(
            db, DESCRIPTOR_VERSION, exact=True)))
        for _, index in variants:  # warm the connection pool and the buffer cache (untimed)
            for q in queries[:50]:
                index.query(q.tobytes(), 10)
        rows.append({"n": n, "method": "in-memory exact (DemoIndex, SQLite default)",
                     "p50_ms": pct(mem_ms, 50), "p95_ms": pct(mem_ms, 95), "recall10": 1.0,
                     **timings})
        for name, index in variants:
            lat, hits = [], 0
            for q, want in zip(queries, truth, strict=True):
                t = time.perf_counter()
                got = index.query(q.tobytes(), 10)
                lat.append(1000 * (time.perf_counter() - t))
                hits += len({i for i, _ in got} & set(want))
            rows.append({"n": n, "method": name, "p50_ms": pct(lat, 50), "p95_ms": pct(lat, 95),
                         "recall10": hits / (10 * len(queries))})
            print(f"  {name}: p50 {rows[-1]['p50_ms']:.2f} ms, p95 {rows[-1]['p95_ms']:.2f} ms, "
                  f"recall@10 {rows[-1]['recall10']:.4f}")
        db.dispose()
    return rows


def throughput(n_jobs: int, worker_counts: list[int], subdivisions: int = 3
               ) -> list[dict[str, Any]]:
    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.settings import Settings
    from tests.service.conftest import post_demo, sphere_grasp, sphere_ply

    rows = []
    for n_workers in worker_counts:
        tmp = Path(tempfile.mkdtemp(prefix="graspdb-scale-"))
        queue = f"graspdb-bench-{uuid.uuid4().hex[:8]}"
        url = f"sqlite:///{(tmp / 'jobs.sqlite3').as_posix()}"
        settings = Settings(data_dir=tmp, database_url=url, seed_dir=None, pool_size=1,
                            broker_url=REDIS, broker_queue=queue)
        env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPDB_")}
        env.update({"PYTHONPATH": str(ROOT), "GRASPDB_DATABASE_URL": url, "GRASPDB_SEED_DIR": "",
                    "GRASPDB_BROKER_URL": REDIS, "GRASPDB_BROKER_QUEUE": queue})
        procs = []
        try:
            with TestClient(create_app(settings)) as client:
                for r in (0.05, 0.08):
                    assert post_demo(client, mesh=sphere_ply(r, 3), grasps=[sphere_grasp(r)],
                                     name=f"s{r}", category="ball").status_code == 201
                for w in range(n_workers):
                    log = (tmp / f"w{w}.log").open("w")
                    procs.append(subprocess.Popen(
                        [sys.executable, "-m", "service.cli", "worker", "--concurrency", "1",
                         "--hostname", f"b{w}@%h"], env=env, cwd=ROOT, stdout=log,
                        stderr=subprocess.STDOUT, start_new_session=True))
                for w in range(n_workers):
                    end = time.monotonic() + 60
                    while " ready." not in (tmp / f"w{w}.log").read_text():
                        if time.monotonic() > end:
                            raise RuntimeError(f"worker {w} did not start")
                        time.sleep(0.1)
                # one warm-up job per worker (imports, caches), not timed
                warm = [client.post("/adapt", files={"mesh": ("n.ply", sphere_ply(0.055, 3))},
                                    data={"wait": "false"}).json()["id"]
                        for _ in range(n_workers)]
                wait_all(client, warm)
                t0 = time.perf_counter()
                jobs = [client.post("/adapt", files={"mesh": ("n.ply", sphere_ply(
                    0.05 + 0.002 * i, subdivisions))}, data={"wait": "false"}).json()["id"]
                    for i in range(n_jobs)]
                statuses = wait_all(client, jobs)
                elapsed = time.perf_counter() - t0
                job_s = [client.get(f"/adaptations/{j}").json()["seconds"] or 0.0 for j in jobs]
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
            shutil.rmtree(tmp, ignore_errors=True)
        rows.append({"workers": n_workers, "jobs": n_jobs, "subdivisions": subdivisions,
                     "seconds": elapsed,
                     "jobs_per_s": n_jobs / elapsed, "job_seconds_median": float(np.median(job_s)),
                     "statuses": {s: statuses.count(s) for s in sorted(set(statuses))},
                     "loadavg": list(os.getloadavg())})
        print(f"{n_workers} worker(s): {n_jobs} jobs in {elapsed:.1f} s = "
              f"{n_jobs / elapsed:.2f} jobs/s {rows[-1]['statuses']}")
    return rows


def wait_all(client: Any, jobs: list[str], timeout: float = 600) -> list[str]:
    """Wait for every job, then their statuses (GET /jobs/{id} once each).

    While waiting, one COUNT query on the database every 50 ms instead of polling each job over
    HTTP: the API shares the two cores with the workers, and per-job polling took CPU from them.
    """
    from sqlalchemy import func, select

    from service.storage.models import Adaptation

    runtime = client.app.state.graspdb
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with runtime.db.read_session() as s:
            left = s.scalar(select(func.count()).select_from(Adaptation).where(
                Adaptation.id.in_(jobs), Adaptation.status.in_(("queued", "running"))))
        if not left:
            break
        time.sleep(0.05)
    return [client.get(f"/jobs/{j}").json()["status"] for j in jobs]


def report(out: dict[str, Any], write: bool) -> None:
    m = out["machine"]
    lines = ["| descriptors | method | p50 ms | p95 ms | recall@10 |", "|---|---|---|---|---|"]
    for r in out["retrieval"]:
        lines.append(f"| {r['n']} | {r['method']} | {r['p50_ms']:.2f} | {r['p95_ms']:.2f} | "
                     f"{r['recall10']:.4f} |")
    lines += ["", "| descriptors | COPY + trigger s | HNSW build s |", "|---|---|---|"]
    lines += [f"| {r['n']} | {r['load_s']:.1f} | {r['index_build_s']:.1f} |"
              for r in out["retrieval"] if "load_s" in r]
    lines += ["", "| workers | jobs (mesh subdivisions) | seconds | jobs/s | speed-up | "
              "median s in a job | statuses | load avg after |",
              "|---|---|---|---|---|---|---|---|"]
    base = next((r["jobs_per_s"] for r in out["throughput"] if r["workers"] == 1), None)
    for r in out["throughput"]:
        up = f"{r['jobs_per_s'] / base:.2f}x" if base else "-"
        lines.append(f"| {r['workers']} | {r['jobs']} ({r.get('subdivisions', 3)}) | "
                     f"{r['seconds']:.1f} | "
                     f"{r['jobs_per_s']:.2f} | {up} | {r.get('job_seconds_median', 0):.2f} | "
                     f"{r['statuses']} | "
                     f"{[round(x, 1) for x in r['loadavg']]} |")
    table = "\n".join(lines)
    print(table)
    outdir = ROOT / "bench" / "out"
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "scale.json").write_text(json.dumps(out, indent=2))
    if write:
        a = out["args"]
        cmd = (f"/work/venv/bin/python bench/scale.py --sizes {' '.join(map(str, a['sizes']))} "
               f"--queries {a['queries']} --jobs {a['jobs']} --write-results")
        buf = io.StringIO()
        buf.write("## Scale-out benchmark (bench/scale.py)\n\n")
        buf.write(f"Machine: {m['platform']}, {m['cpu']}, {m['cores']} cores, load average "
                  f"{m['loadavg_start']} at start, {m.get('loadavg_end')} at end (the cores are "
                  f"shared with other jobs). Date {m['date_utc']}.\n\nCommand: `{cmd}`\n\n")
        buf.write(f"Data: {out['data']}\n\n{table}\n")
        (ROOT / "bench" / "results").mkdir(exist_ok=True)
        (ROOT / "bench" / "results" / "scale.md").write_text(buf.getvalue())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=16)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--job-subdivisions", type=int, default=3,
                    help="icosphere subdivisions of the adapted meshes (3: 642 vertices)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-retrieval", action="store_true")
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--write-results", action="store_true")
    args = ap.parse_args()
    out: dict[str, Any] = {"machine": machine(), "args": vars(args),
                           "data": "synthetic descriptors around real ones (module docstring)",
                           "retrieval": [], "throughput": []}
    if not args.skip_retrieval:
        out["retrieval"] = retrieval(args.sizes, args.queries, args.seed)
    if not args.skip_throughput:
        out["throughput"] = throughput(args.jobs, args.workers, args.job_subdivisions)
    out["machine"]["loadavg_end"] = list(os.getloadavg())
    report(out, args.write_results)


if __name__ == "__main__":
    main()
