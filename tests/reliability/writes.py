"""Write bursts against a running server and checks of what the database holds afterwards."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import trimesh

from tests.reliability.corpus import grasp


def demo_mesh(i: int, subdivisions: int = 1) -> bytes:
    """A small icosphere, a different mesh (content hash) for every ``i``."""
    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.05 + 1e-4 * i)
    return bytes(tm.export(file_type="ply"))


def query_mesh(a: int) -> bytes:
    """An /adapt query: 642 vertices (the pipeline samples 170 points of the new mesh)."""
    return demo_mesh(500 + a, subdivisions=3)


def demo_grasps(i: int) -> list[dict[str, Any]]:
    return [grasp(scale=1.0 + 2e-3 * i, n=3)]


@dataclass
class Burst:
    """What the writers saw: acknowledged demos (name -> id, bytes) and every other answer."""

    acked: dict[str, tuple[int, int]] = field(default_factory=dict)
    statuses: Counter[int] = field(default_factory=Counter)
    errors: Counter[str] = field(default_factory=Counter)
    bodies_5xx: list[str] = field(default_factory=list)
    adapt_statuses: Counter[int] = field(default_factory=Counter)
    adapt_refusals: list[str] = field(default_factory=list)
    retries_503: int = 0
    jobs: list[str] = field(default_factory=list)
    seconds: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock)


def post_demo(client: httpx.Client, i: int, name: str) -> httpx.Response:
    return client.post("/demos", files={"mesh": ("m.ply", demo_mesh(i))},
                       data={"grasps": json.dumps(demo_grasps(i)), "name": name,
                             "category": "sphere"})


def write_burst(base: str, *, writers: int, per_writer: int, headers: dict[str, str],
                adapt_clients: int = 0, adapt_demo: int | None = None, adapt_wait: bool = True,
                first_index: int = 1, stop: threading.Event | None = None,
                timeout: float = 120.0, retries: int = 0, adapt_max: int | None = None,
                out: Burst | None = None) -> Burst:
    """``writers`` threads post ``per_writer`` distinct demos each, while ``adapt_clients``
    threads post /adapt (from ``adapt_demo``) until the writers are done. Bounded: each thread
    stops after its quota, on ``stop``, or at its first connection error."""
    out = out if out is not None else Burst()
    done = threading.Event()
    stop = stop or threading.Event()

    def writer(w: int) -> None:
        with httpx.Client(base_url=base, headers=headers, timeout=timeout) as c:
            for j in range(per_writer):
                if stop.is_set():
                    return
                i = first_index + w * per_writer + j
                name = f"w{w}-{j}-{i}"
                for _attempt in range(retries + 1):  # 503 + Retry-After: the client retries
                    try:
                        r = post_demo(c, i, name)
                    except httpx.HTTPError as exc:
                        with out.lock:
                            out.errors[type(exc).__name__] += 1
                        return
                    if r.status_code != 503 or stop.is_set():
                        break
                    with out.lock:
                        out.retries_503 += 1
                    time.sleep(min(float(r.headers.get("retry-after", 1)), 0.5))
                with out.lock:
                    out.statuses[r.status_code] += 1
                    if r.status_code == 201:
                        out.acked[name] = (int(r.json()["id"]), len(demo_mesh(i)))
                    elif r.status_code >= 500:
                        out.bodies_5xx.append(r.text[:300])

    def adapter(a: int) -> None:
        with httpx.Client(base_url=base, headers=headers, timeout=timeout) as c:
            n = 0
            while not done.is_set() and not stop.is_set():
                if adapt_max is not None and n >= adapt_max:
                    done.wait(0.2)
                    continue
                n += 1
                try:
                    r = c.post("/adapt", files={"mesh": ("n.ply", query_mesh(a))},
                               data={"demo_id": str(adapt_demo), "seed": str(n),
                                     "wait": "true" if adapt_wait else "false"})
                except httpx.HTTPError as exc:
                    with out.lock:
                        out.errors["adapt-" + type(exc).__name__] += 1
                    return
                with out.lock:
                    out.adapt_statuses[r.status_code] += 1
                    if r.status_code == 202:
                        out.jobs.append(r.json()["id"])
                    elif r.status_code >= 500 and r.status_code != 503:
                        out.bodies_5xx.append(r.text[:300])
                    elif r.status_code >= 400:
                        out.adapt_refusals.append(r.text[:300])
                if r.status_code == 503:
                    time.sleep(0.2)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(writers + adapt_clients) as ex:
        adapters = [ex.submit(adapter, a) for a in range(adapt_clients if adapt_demo else 0)]
        for f in [ex.submit(writer, w) for w in range(writers)]:
            f.result()
        done.set()
        for f in adapters:
            f.result()
    out.seconds = time.perf_counter() - t0
    return out


def pending_job(base: str, demo_id: int, a: int) -> str:
    """Start an adaptation job (wait=false) and return its id."""
    r = httpx.post(base + "/adapt", files={"mesh": ("q.ply", query_mesh(a))},
                   data={"demo_id": str(demo_id), "wait": "false"}, timeout=60)
    assert r.status_code == 202, r.text
    return str(r.json()["id"])


@dataclass
class Check:
    integrity: str
    missing: list[str]
    incomplete: list[str]
    duplicates: list[str]
    orphans: dict[str, int]
    unfinished_jobs: int
    demos: int


def check_database(path: Path, acked: dict[str, tuple[int, int]]) -> Check:
    """Integrity, and every acknowledged demo present once with mesh, features and grasps."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30)
    try:
        integrity = con.execute("PRAGMA integrity_check").fetchone()[0]
        missing, incomplete, duplicates = [], [], []
        for name, (demo_id, n_bytes) in acked.items():
            rows = con.execute(
                "SELECT d.id, length(m.data), d.n_grasps FROM demos d LEFT JOIN demo_meshes m "
                "ON m.demo_id = d.id WHERE d.name=?", (name,)).fetchall()
            if not rows:
                missing.append(name)
                continue
            if len(rows) > 1:
                duplicates.append(name)
            got_id, got_bytes, n_grasps = rows[0]
            grasps = con.execute("SELECT count(*) FROM grasps WHERE demo_id=?",
                                 (got_id,)).fetchone()[0]
            feats = con.execute(
                "SELECT length(descriptor), length(features) FROM demo_features WHERE demo_id=?",
                (got_id,)).fetchone()
            if (got_id != demo_id or got_bytes != n_bytes or n_grasps != grasps or grasps < 1
                    or feats is None or not feats[0] or not feats[1]):
                incomplete.append(name)
        orphans = {
            "grasps": con.execute("SELECT count(*) FROM grasps WHERE demo_id NOT IN "
                                  "(SELECT id FROM demos)").fetchone()[0],
            "demo_features": con.execute("SELECT count(*) FROM demo_features WHERE demo_id NOT "
                                         "IN (SELECT id FROM demos)").fetchone()[0],
            "demo_meshes": con.execute("SELECT count(*) FROM demo_meshes WHERE demo_id NOT IN "
                                       "(SELECT id FROM demos)").fetchone()[0],
            "demos_without_mesh": con.execute("SELECT count(*) FROM demos WHERE id NOT IN "
                                              "(SELECT demo_id FROM demo_meshes)").fetchone()[0],
            "demos_without_features": con.execute(
                "SELECT count(*) FROM demos WHERE id NOT IN "
                "(SELECT demo_id FROM demo_features)").fetchone()[0],
            "demos_without_grasps": con.execute(
                "SELECT count(*) FROM demos WHERE id NOT IN (SELECT demo_id FROM grasps)"
            ).fetchone()[0],
        }
        unfinished = con.execute("SELECT count(*) FROM adaptations WHERE status IN "
                                 "('queued', 'running')").fetchone()[0]
        demos = con.execute("SELECT count(*) FROM demos").fetchone()[0]
    finally:
        con.close()
    return Check(integrity, missing, incomplete, duplicates, orphans, unfinished, demos)
