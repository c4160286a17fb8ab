"""Issue 14's attack families against a real server: answer, seconds, peak RSS, database growth.

Used by ``bench/reliability.py --sections attacks`` (and runnable alone:
``python bench/attacks.py [--fan 6000] [--ngon 2000000] [--garbage 6] ...``). Each family is
generated (tests/reliability/attacks.py), never read from stored files. The server runs with
every process under an address-space limit (``--memory-mb``, RLIMIT_AS, inherited by the pool's
workers), so a runaway request fails in its own process instead of taking the machine; that the
limit is in force is checked from /proc before anything heavy is sent.

A row's *goal* is the issue's ("Done when"); a row reports what happened, whether or not it meets
it (``meets`` is computed, never assumed). Several rows fail until the service side of issue 14
(storage quotas, time limits, hardening, ids) is built: that is expected and shown as such.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.reliability import attacks  # noqa: E402
from tests.reliability.server import Server, proc_stats  # noqa: E402
from tests.reliability.writes import demo_grasps, demo_mesh, post_demo  # noqa: E402

KEY = "bench-key-0123456789abcdef"
AUTH = {"X-API-Key": KEY}
GIB = 1 << 30


@dataclass
class Row:
    """One attack's outcome."""

    family: str
    request: str
    answer: str
    seconds: float
    peak_rss_mb: float
    db_growth_mib: float
    goal: str
    meets: bool
    note: str = ""


def db_bytes(server: Server) -> int:
    """The SQLite file with its WAL and journal."""
    total = 0
    for suffix in ("", "-wal", "-journal", "-shm"):
        p = Path(str(server.database) + suffix)
        if p.exists():
            total += p.stat().st_size
    return total


def group_limits(server: Server) -> dict[int, int]:
    """pid -> RLIMIT_AS soft limit (bytes; -1 unlimited) of every process in the server's group."""
    out = {}
    assert server.proc is not None
    for pid, fields in proc_stats():
        if int(fields[2]) != server.proc.pid:
            continue
        try:
            for line in Path(f"/proc/{pid}/limits").read_text().splitlines():
                if line.startswith("Max address space"):
                    soft = line.split()[3]
                    out[pid] = -1 if soft == "unlimited" else int(soft)
        except OSError:
            continue
    return out


class Bench:
    """Runs attacks one at a time against ``server``, sampling its group's RSS for each."""

    def __init__(self, server: Server) -> None:
        self.server = server
        self.rows: list[Row] = []

    def run(self, family: str, request: str, goal: str,
            fn: Callable[[], tuple[str, bool, str]],
            check: Callable[[Row], bool] | None = None) -> Row:
        """Run ``fn`` (answer, meets, note); ``check`` may then judge the measured row too."""
        s = self.server
        s.stop_sampling()
        s.peak_rss = 0
        s.start_sampling(0.1)
        before = db_bytes(s)
        t0 = time.perf_counter()
        try:
            answer, meets, note = fn()
        except Exception as exc:  # the bench reports; it does not stop at the first failure
            answer, meets, note = f"bench error: {type(exc).__name__}: {exc}"[:160], False, ""
        seconds = time.perf_counter() - t0
        time.sleep(0.3)
        peak = s.stop_sampling()
        row = Row(family, request, answer, seconds, peak / 1e6,
                  (db_bytes(s) - before) / (1 << 20), goal, meets, note)
        if check is not None:
            row.meets = row.meets and check(row)
        self.rows.append(row)
        print(f"[{time.strftime('%H:%M:%S')}] {family}: {answer} in {seconds:.1f} s, "
              f"{row.peak_rss_mb:.0f} MB, db {row.db_growth_mib:+.2f} MiB"
              f"{' (meets goal)' if row.meets else ' (FAILS goal)'}", file=sys.stderr, flush=True)
        return row


def _status(r: httpx.Response) -> str:
    kind = ""
    if r.headers.get("content-type", "").startswith("application/problem+json"):
        kind = " " + r.json().get("type", "").rsplit("/", 1)[-1]
    return f"{r.status_code}{kind}"


def _fine(r: httpx.Response) -> bool:
    return r.status_code < 500


def send_mesh(base: str, path: str, data: bytes, name: str, form: dict[str, str] | None = None,
              timeout: float = 300) -> httpx.Response:
    return httpx.post(base + path, files={"mesh": (name, data)}, data=form or {},
                      timeout=timeout, headers=AUTH)


# -- the families ------------------------------------------------------------------------------
def memory_attacks(b: Bench, fan: list[int], ngon: int, demo_id: int) -> None:
    base = b.server.base
    bound = 1.5 * GIB / 1e6
    for n in fan:
        data = attacks.fan_ply(n)
        for path in ("/retrieve", "/adapt"):
            form = {"demo_id": str(demo_id)} if path == "/adapt" else {}

            def go(path=path, form=form, data=data) -> tuple[str, bool, str]:
                r = send_mesh(base, path, data, "fan.ply", form)
                return _status(r), _fine(r), f"{len(data) / 1e6:.2f} MB upload"

            b.run(f"one-edge fan, {n:,} triangles", f"POST {path}",
                  "2xx/4xx, < 1.5 GiB, < 30 s", go,
                  lambda row: row.peak_rss_mb < bound and row.seconds < 30)
    for fmt, make in (("obj", lambda: attacks.ngon_obj(ngon)),
                      ("ply", lambda: attacks.ngon_ply(ngon))):
        data = make()

        def go_ngon(data=data, fmt=fmt) -> tuple[str, bool, str]:
            r = send_mesh(base, "/retrieve", data, f"ngon.{fmt}")
            return _status(r), 400 <= r.status_code < 500, f"{len(data) / 1e6:.1f} MB upload"

        b.run(f"n-gon {fmt.upper()} face, {ngon:,} corners", "POST /retrieve",
              "422 mesh-too-many-faces, fast, low memory", go_ngon,
              lambda row: row.peak_rss_mb < bound and row.seconds < 30)


def disk_attack(b: Bench, uploads: int, size: int) -> None:
    base = b.server.base

    def go() -> tuple[str, bool, str]:
        codes: dict[int, int] = {}
        for i in range(uploads):
            r = httpx.post(base + "/adapt", files={"mesh": ("g.ply", attacks.garbage(size, i))},
                           data={"wait": "false"}, timeout=120)  # anonymous
            codes[r.status_code] = codes.get(r.status_code, 0) + 1
        time.sleep(2.0)  # the jobs fail to parse; their status updates land
        return json.dumps(codes), True, f"{uploads} x {size / 1e6:.1f} MB anonymous"

    b.run(f"garbage uploads ({uploads} x {size / 1e6:.1f} MB)", "POST /adapt wait=false",
          "db growth <= 1 MiB per 100 uploads", go,
          lambda row: row.db_growth_mib <= 1.0 * uploads / 100)


def _still_open(socks: list[socket.socket], byte: bytes) -> tuple[int, dict[str, int]]:
    """Send ``byte`` on each socket and read it to the end, then close it: how many are still
    open (no EOF within 0.5 s: waiting for more, or answered and kept), and the answers of the
    others by status (``reset`` where the server had dropped the connection)."""
    alive = 0
    answers: dict[str, int] = {}
    for s in socks:
        try:
            s.sendall(byte)
            s.settimeout(0.5)
            got = b""
            try:  # read to the end: an answer then EOF means the server dropped us
                while chunk := s.recv(65536):
                    got += chunk
            except TimeoutError:
                alive += 1
            status = got.split(b" ", 2)[1].decode() if got.startswith(b"HTTP/") else "-"
            answers[status] = answers.get(status, 0) + 1
        except OSError:
            answers["reset"] = answers.get("reset", 0) + 1
        s.close()
    return alive, answers


def _open_trickling(host: str, port: int, clients: int, head: bytes) -> list[socket.socket]:
    """``clients`` connections, each having sent ``head`` (a request it will never finish)."""
    socks = []
    for _ in range(clients):
        s = socket.create_connection((host, port), timeout=5)
        s.sendall(head)
        socks.append(s)
    return socks


def slow_clients(b: Bench, clients: int, hold: float) -> None:
    host, port = "127.0.0.1", b.server.port

    def go() -> tuple[str, bool, str]:
        head = b"POST /demos HTTP/1.1\r\nHost: x\r\nContent-Length: 1000000\r\n\r\n"
        socks = _open_trickling(host, port, clients, head)
        t0 = time.monotonic()
        while time.monotonic() - t0 < hold:
            time.sleep(2.0)
            for s in socks:
                try:
                    s.sendall(b"x")
                except OSError:
                    pass
        alive, answers = _still_open(socks, b"x")
        return (f"{alive} of {clients} still open after {hold:.0f} s (answers {answers})",
                alive == 0,
                "a byte every 2 s")

    b.run(f"slow clients ({clients})", "POST /demos, 1 byte / 2 s",
          "dropped after a read timeout", go)


def slow_headers(b: Bench, clients: int, hold: float) -> None:
    """Slowloris on the request line and headers: each connection sends a request line and a
    header byte every second (each resets uvicorn's keep-alive timer) and never ends them;
    meanwhile an ordinary client asks /livez. Counted like slow_clients: open or dropped."""
    host, port = "127.0.0.1", b.server.port

    def go() -> tuple[str, bool, str]:
        socks = _open_trickling(host, port, clients, b"POST /demos HTTP/1.1\r\nHost: x\r\nX-Slow: ")
        t0 = time.monotonic()
        served: dict[int, int] = {}
        with httpx.Client(base_url=b.server.base, timeout=30) as c:
            while time.monotonic() - t0 < hold:
                time.sleep(1.0)
                for s in socks:
                    try:
                        s.sendall(b"a")
                    except OSError:
                        pass
                code = c.get("/livez").status_code
                served[code] = served.get(code, 0) + 1
        alive, answers = _still_open(socks, b"a")
        return (f"{alive} of {clients} still open after {hold:.0f} s (answers {answers}); "
                f"/livez meanwhile {served}", alive == 0 and set(served) == {200},
                "a header byte every 1 s")

    b.run(f"slow headers ({clients})", "request line + 1 header byte / s, never ended",
          "dropped after a header timeout; others served", go)


def writers_during_flood(b: Bench, demo_id: int, demos: int, clients: int,
                         lane: str = "the writes' own lane") -> None:
    """POST /demos (with the key, one after another, retrying 503s as Retry-After says) while
    ``clients`` anonymous clients flood POST /adapt wait=false; the latency of each write counts
    from its first try to its 201."""
    from tests.reliability.writes import query_mesh

    base = b.server.base

    def go() -> tuple[str, bool, str]:
        stop = threading.Event()
        adapts: dict[int, int] = {}
        refusals = {"no Retry-After": 0, "undeclared 5xx": 0}
        lock = threading.Lock()

        def flood(a: int) -> None:
            with httpx.Client(base_url=base, timeout=120) as c:  # anonymous: the caps apply
                n = 0
                while not stop.is_set():
                    n += 1
                    try:
                        r = c.post("/adapt", files={"mesh": ("q.ply", query_mesh(a))},
                                   data={"demo_id": str(demo_id), "seed": str(n),
                                         "wait": "false"})
                    except httpx.HTTPError:
                        return
                    with lock:
                        adapts[r.status_code] = adapts.get(r.status_code, 0) + 1
                        if r.status_code in (429, 503) and "retry-after" not in r.headers:
                            refusals["no Retry-After"] += 1
                        if r.status_code >= 500 and r.status_code != 503:
                            refusals["undeclared 5xx"] += 1
                    if r.status_code in (429, 503):
                        time.sleep(0.2)

        threads = [threading.Thread(target=flood, args=(a,)) for a in range(clients)]
        for t in threads:
            t.start()
        lat: list[float] = []
        codes: dict[int, int] = {}
        retries = 0
        try:
            time.sleep(2.0 if clients else 0.0)  # the flood is on
            with httpx.Client(base_url=base, headers=AUTH, timeout=300) as c:
                for i in range(demos):
                    t0 = time.perf_counter()
                    while True:
                        r = post_demo(c, 10_000 + i + (0 if clients else 5_000), f"flood-{i}")
                        if r.status_code != 503:
                            break
                        retries += 1
                        time.sleep(float(r.headers.get("retry-after", 1)))
                    codes[r.status_code] = codes.get(r.status_code, 0) + 1
                    if r.status_code == 201:
                        lat.append(time.perf_counter() - t0)
        finally:
            stop.set()
            for t in threads:
                t.join(180)
        lat.sort()
        p50 = lat[len(lat) // 2] if lat else float("nan")
        p95 = lat[min(len(lat) - 1, int(0.95 * len(lat)))] if lat else float("nan")
        ok = (codes.get(201, 0) == demos and (p95 <= 2.0 or not clients)
              and not any(refusals.values()))
        return (f"/demos {codes} p50 {p50:.1f} s p95 {p95:.1f} s ({retries} retries after "
                f"503); /adapt flood {dict(sorted(adapts.items()))}, refusals without "
                f"Retry-After {refusals['no Retry-After']}, other 5xx "
                f"{refusals['undeclared 5xx']}", ok,
                f"{demos} writes, {clients} flooding clients")

    b.run(f"writers during an /adapt flood ({clients} clients, {lane})" if clients else
          f"writers without a flood ({lane})",
          "POST /demos while anonymous POST /adapt wait=false floods" if clients else
          "POST /demos, nothing else", "every write acknowledged (201), p95 <= 2 s; /adapt "
          "2xx, or 429/503 with Retry-After", go)


def queue_time(b: Bench, server: Server, demo_id: int, slow_mesh: bytes) -> None:
    """Tiny requests (10 s CPU limit) sent while a long /adapt (120 s limit) holds the worker."""
    base = server.base
    mesh = demo_mesh(3)
    box: dict[str, Any] = {}

    def slow() -> None:
        t0 = time.perf_counter()
        box["slow"] = send_mesh(base, "/adapt", slow_mesh, "fan.ply", {"demo_id": str(demo_id)})
        box["slow_s"] = time.perf_counter() - t0

    def go() -> tuple[str, bool, str]:
        t = threading.Thread(target=slow)
        t.start()
        time.sleep(1.5)  # the slow one holds the only worker
        tiny: dict[str, tuple[httpx.Response, float]] = {}

        def one(path: str) -> None:
            t0 = time.perf_counter()
            form = {"grasp": json.dumps(demo_grasps(3)[0])} if path == "/quality" else {}
            r = httpx.post(base + path, files={"mesh": ("s.ply", mesh)}, data=form, timeout=120)
            tiny[path] = (r, time.perf_counter() - t0)

        threads = [threading.Thread(target=one, args=(p,)) for p in ("/retrieve", "/quality")]
        for th in threads:
            th.start()
        for th in threads:
            th.join(timeout=300)
        t.join(timeout=300)
        s = box.get("slow")
        slow_answer = f"{_status(s)} after {box['slow_s']:.1f} s" if s is not None else "?"
        parts = [f"{p} {_status(r)} after {sec:.1f} s" for p, (r, sec) in sorted(tiny.items())]
        ok = all(r.status_code in (200, 409) for r, _ in tiny.values()) and len(tiny) == 2
        return ("tiny: " + ", ".join(parts) + f"; the long adapt: {slow_answer}",
                ok and s is not None and s.status_code == 200,
                "1 worker, CPU_TIMEOUT=10, ADAPT_TIMEOUT=120")

    b.run("queue time vs time limit", "tiny POST /retrieve, /quality behind a long /adapt",
          "tiny 200 (queue wait is not compute time); the long job not killed", go)


def integrity(b: Bench) -> None:
    base = b.server.base
    with httpx.Client(base_url=base, headers=AUTH, timeout=300) as c:
        def reuse() -> tuple[str, bool, str]:
            a = post_demo(c, 9001, "first").json()["id"]
            c.delete(f"/demos/{a}")
            again = post_demo(c, 9002, "second").json()["id"]
            return f"deleted {a}, next new demo got {again}", again != a, ""

        b.run("id reuse after delete", "POST, DELETE, POST /demos", "0 ids reused", reuse)

        def delete_during() -> tuple[str, bool, str]:
            d = post_demo(c, 9003, "victim").json()["id"]
            box: dict[str, httpx.Response] = {}

            def adapt() -> None:
                box["r"] = c.post("/adapt", files={"mesh": ("q.ply", demo_mesh(9100, 3))},
                                  data={"demo_id": str(d)})

            t = threading.Thread(target=adapt)
            t.start()
            time.sleep(0.5)
            dr = c.delete(f"/demos/{d}")
            t.join(timeout=300)
            r = box.get("r")
            ans = f"DELETE {dr.status_code}; /adapt {_status(r) if r is not None else '?'}"
            return ans, r is not None and r.status_code in (200, 409), ""

        b.run("delete during a synchronous adapt", "POST /adapt + DELETE /demos/{id}",
              "stored result or 409, never 500", delete_during)

        def relabel() -> tuple[str, bool, str]:
            d = post_demo(c, 9004, "original").json()["id"]
            r = c.post("/adapt", files={"mesh": ("q.ply", demo_mesh(9101, 3))},
                       data={"demo_id": str(d), "wait": "false"})
            job = r.headers.get("location", "")
            time.sleep(1.0)  # the job has read the demo and is computing
            c.delete(f"/demos/{d}")
            new = post_demo(c, 9005, "replacement").json()["id"]
            deadline = time.monotonic() + 120
            body: dict[str, Any] = {}
            while time.monotonic() < deadline:
                body = c.get(job).json()
                if body.get("status") in ("succeeded", "failed", "error"):
                    break
                time.sleep(0.5)
            if body.get("adaptation"):
                body = c.get(body["adaptation"]).json()  # the stored result, with demo_id
            got = body.get("demo_id")
            relabelled = got is not None and got == new  # the id now names the replacement
            err = json.dumps(body.get("error"))[:80] if body.get("error") else ""
            internal = "problems/internal" in err
            return (f"demo {d} deleted; result {body.get('status')} with demo_id {got}; the "
                    f"replacement is demo {new}"
                    + (f" ({err})" if err else ""), not relabelled and not internal, "")

        b.run("delete + recreate during adapt", "POST /adapt wait=false, DELETE, POST /demos",
              "0 relabelled results, no internal error", relabel)


def hygiene(b: Bench) -> None:
    base = b.server.base
    with httpx.Client(base_url=base, headers=AUTH, timeout=300) as c:
        sphere = demo_mesh(9200)

        def big_int() -> tuple[str, bool, str]:
            r = c.post("/quality", files={"mesh": ("s.ply", sphere)},
                       data={"grasp": attacks.big_int_grasp(309)})
            return _status(r), r.status_code == 422, ""

        b.run("309-digit integer", "POST /quality", "422", big_int)

        def surrogate() -> tuple[str, bool, str]:
            g = dict(demo_grasps(201)[0], label=attacks.LABELS["surrogate"])
            r = c.post("/demos", files={"mesh": ("s.ply", demo_mesh(201))},
                       data={"grasps": json.dumps([g]), "name": "s", "category": "x"})
            return _status(r), r.status_code == 422, ""

        b.run("lone surrogate label", "POST /demos", "422 before any work", surrogate)

        for k, key in enumerate(("math-caret", "math-left", "markup")):
            text = attacks.LABELS[key]

            def views(text=text, k=k) -> tuple[str, bool, str]:
                g = dict(demo_grasps(210 + k)[0], label=text)
                r = c.post("/demos", files={"mesh": ("s.ply", demo_mesh(210 + k))},
                           data={"grasps": json.dumps([g]), "name": text, "category": "x"})
                if r.status_code != 201:
                    return _status(r), False, ""
                i = r.json()["id"]
                html = c.get(f"/demos/{i}/view")
                png = c.get(f"/demos/{i}/image.png")
                link = "<a href" in html.text
                ok = html.status_code == 200 and png.status_code == 200 and not link
                return (f"201; view {html.status_code}{' LIVE LINK' if link else ''}, "
                        f"png {_status(png)}", ok, "")

            b.run(f"label/name {text!r}", "POST /demos, GET view + image.png",
                  "201, views 200, text only", views)


def hardening(b: Bench) -> None:
    base = b.server.base

    def host() -> tuple[str, bool, str]:
        seen = []
        for method, path in (("GET", "/demos/"), ("GET", "/docs/")):
            r = httpx.request(method, base + path, headers={"Host": "evil.example", **AUTH},
                              timeout=30, follow_redirects=False)
            seen.append(f"{path} {r.status_code} {r.headers.get('location', '-')}")
        reflected = any("evil.example" in s for s in seen)
        return "; ".join(seen), not reflected, ""

    b.run("Host header reflection", "GET with Host: evil.example", "Location never evil",
          host)

    def head() -> tuple[str, bool, str]:
        out = {p: httpx.head(base + p, timeout=30).status_code for p in ("/livez", "/demos")}
        return json.dumps(out), all(v == 200 for v in out.values()), ""

    b.run("HEAD", "HEAD /livez, /demos", "200", head)


def readyz_with_read_key(b: Bench) -> None:
    def go() -> tuple[str, bool, str]:
        r = httpx.get(b.server.base + "/readyz", timeout=30)
        body = r.json()
        leaked = [k for k in ("demos", "revision") if body.get(k) is not None]
        return (f"{r.status_code}, shows {', '.join(leaked) or 'nothing'}", not leaked,
                "GRASPDB_REQUIRE_KEY_FOR_READS=true, no key")

    b.run("readyz without the read key", "GET /readyz", "no details without the key", go)


def sigterm_during_job(b: Bench, demo_id: int, slow_mesh: bytes) -> None:
    s = b.server

    def go() -> tuple[str, bool, str]:
        r = httpx.post(s.base + "/adapt", files={"mesh": ("fan.ply", slow_mesh)},
                       data={"demo_id": str(demo_id), "wait": "false"}, timeout=60, headers=AUTH)
        time.sleep(2.0)  # into the computation
        assert s.proc is not None
        t0 = time.perf_counter()
        os.kill(s.proc.pid, signal.SIGTERM)
        try:
            s.proc.wait(timeout=150)
            took = time.perf_counter() - t0
            return (f"job {r.status_code}; exited {s.proc.returncode} after {took:.1f} s",
                    took < 30, "")
        except Exception:
            return "still running after 150 s", False, ""

    b.run("SIGTERM during a job", "kill -TERM the server", "exit within a bound (30 s)", go)


# -- all ---------------------------------------------------------------------------------------
def check_memory_limit(server: Server, limit: int) -> str:
    """Raise unless every process of the server's group (workers included) has RLIMIT_AS set."""
    deadline = time.monotonic() + 30
    limits: dict[int, int] = {}
    while time.monotonic() < deadline:
        limits = group_limits(server)
        if len(limits) >= 2:  # uvicorn and at least the pool's forkserver or worker
            break
        time.sleep(0.5)
    bad = {p: v for p, v in limits.items() if v == -1 or v > limit}
    if not limits or bad:
        raise RuntimeError(f"RLIMIT_AS not in force on the server group: {limits}")
    return f"{len(limits)} processes, RLIMIT_AS {limit >> 20} MiB each"


def run_all(tmp: Path, *, fan: list[int], ngon: int, garbage: int, garbage_size: int,
            slow: int, slow_hold: float, memory_mb: int, flood: int = 20,
            flood_clients: int = 4, only_flood: bool = False,
            only_phase3: bool = False, only_memory: bool = False,
            only_admission: bool = False) -> dict[str, Any]:
    limit = memory_mb << 20
    env = {"GRASPDB_API_KEYS": KEY, "GRASPDB_SEED_DIR": "", "GRASPDB_POOL_SIZE": "1",
           "GRASPDB_CPU_TIMEOUT": "10", "GRASPDB_ADAPT_TIMEOUT": "120",
           # the body deadline within the (reduced) hold of the slow clients; the queue bound
           # longer than the long /adapt that the tiny requests of queue_time wait behind
           "GRASPDB_BODY_TIMEOUT": f"{max(1.0, slow_hold / 2):g}", "GRASPDB_QUEUE_TIMEOUT": "60",
           "GRASPDB_HEADER_TIMEOUT": f"{max(1.0, slow_hold / 2):g}"}
    out: dict[str, Any] = {"memory_limit_mib": memory_mb}
    b = Bench(None)  # type: ignore[arg-type]
    # the baseline (phase 2: demo writes in the compute pool, behind the flood's jobs), then the
    # writes' own lane with the pool at the server's priority; the defaults (lane + niced pool)
    # follow on the main server below
    variants = [("baseline: writes share the compute pool",
                 {"GRASPDB_WRITE_POOL_SIZE": "0", "GRASPDB_POOL_NICE": "0"}),
                ("own lane, pool not niced", {"GRASPDB_POOL_NICE": "0"})]
    for i, (label, extra) in enumerate(
            variants if flood and not (only_memory or only_admission) else []):
        other = Server(tmp / f"variant{i}", {**env, **extra}, memory_limit=limit).start()
        try:
            b.server = other
            with httpx.Client(base_url=other.base, headers=AUTH, timeout=120) as c:
                base_demo = post_demo(c, 1, "base").json()["id"]
            writers_during_flood(b, base_demo, flood, flood_clients, label)
        finally:
            other.stop()
    server = Server(tmp / "attacks", env, memory_limit=limit).start()
    b.server = server
    try:
        out["limit_check"] = check_memory_limit(server, limit)
        print(f"memory limit verified: {out['limit_check']}", file=sys.stderr, flush=True)
        with httpx.Client(base_url=server.base, headers=AUTH, timeout=120) as c:
            demo_id = post_demo(c, 1, "base").json()["id"]
        if only_admission:
            # enough clients to hold more than the compute pool's 1 + GRASPDB_QUEUE_SIZE
            # reservations (each /adapt validates its upload in the pool before it is queued)
            writers_during_flood(b, demo_id, flood, flood_clients,
                                 "the defaults; clients enough to fill the queue")
            out["server_alive"] = server.alive()
            out["rows"] = [asdict(r) for r in b.rows]
            return out
        if flood and not only_memory:
            writers_during_flood(b, demo_id, flood, 0, "no flood: the reference")
            writers_during_flood(b, demo_id, flood, flood_clients,
                                 "own lane, pool niced (the defaults)")
        if only_flood or only_phase3:
            if only_phase3:
                slow_clients(b, slow, slow_hold)
                slow_headers(b, slow, slow_hold)
            out["rows"] = [asdict(r) for r in b.rows]
            return out
        if only_memory:
            memory_attacks(b, fan, ngon, demo_id)
            out["server_alive"] = server.alive()
            out["rows"] = [asdict(r) for r in b.rows]
            return out
        slow_mesh = attacks.fan_ply(200_000)  # 20-30 s of /adapt on this machine
        queue_time(b, server, demo_id, slow_mesh)
        memory_attacks(b, fan, ngon, demo_id)
        disk_attack(b, garbage, garbage_size)
        slow_clients(b, slow, slow_hold)
        slow_headers(b, slow, slow_hold)
        integrity(b)
        hygiene(b)
        hardening(b)
        out["server_alive"] = server.alive()
        sigterm_during_job(b, demo_id, slow_mesh)
    finally:
        server.stop()
    reads = Server(tmp / "reads", {**env, "GRASPDB_REQUIRE_KEY_FOR_READS": "true"},
                   memory_limit=limit).start()
    try:
        b.server = reads
        readyz_with_read_key(b)
    finally:
        reads.stop()
    out["rows"] = [asdict(r) for r in b.rows]
    return out


def table(res: dict[str, Any]) -> str:
    lines = ["| attack | request | answer | s | peak RSS MB | db growth MiB | goal | meets |",
             "|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['family']} | {r['request']} | {r['answer']} | {r['seconds']:.1f} | "
                     f"{r['peak_rss_mb']:.0f} | {r['db_growth_mib']:+.2f} | {r['goal']} | "
                     f"{'yes' if r['meets'] else '**no**'} |")
    return "\n".join(lines)


def main() -> None:
    import tempfile

    from bench._machine import machine_info

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="graspdb-attacks-") as d:
        res = run_all(Path(d), **from_args(args))
    res["machine"] = machine_info()
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "attacks.json").write_text(json.dumps(res, indent=2, default=str))
    print(table(res))


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--fan", type=int, nargs="*", default=[6000, 200_000])
    ap.add_argument("--ngon", type=int, default=26_000_000)
    ap.add_argument("--garbage", type=int, default=100)
    ap.add_argument("--garbage-size", type=int, default=4_000_000)
    ap.add_argument("--slow", type=int, default=100)
    ap.add_argument("--slow-hold", type=float, default=30.0)
    ap.add_argument("--flood", type=int, default=20,
                    help="POST /demos measured during an /adapt flood (0: skip)")
    ap.add_argument("--flood-clients", type=int, default=4)
    ap.add_argument("--only-flood", action="store_true", help="run only the flood row")
    ap.add_argument("--only-phase3", action="store_true",
                    help="run only the flood rows (baseline and lane), slow bodies, slow headers")
    ap.add_argument("--only-admission", action="store_true",
                    help="run only one flood row on the defaults (with --flood-clients 32 "
                         "it fills the queue: /adapt admission)")
    ap.add_argument("--only-memory", action="store_true",
                    help="run only the memory rows (one-edge fans, n-gon faces)")
    ap.add_argument("--memory-mb", type=int, default=3000,
                    help="RLIMIT_AS of every server process (MiB)")


def from_args(args: argparse.Namespace) -> dict[str, Any]:
    return {"fan": args.fan, "ngon": args.ngon, "garbage": args.garbage,
            "garbage_size": args.garbage_size, "slow": args.slow, "slow_hold": args.slow_hold,
            "memory_mb": args.memory_mb, "flood": args.flood,
            "flood_clients": args.flood_clients, "only_flood": args.only_flood,
            "only_phase3": args.only_phase3, "only_memory": args.only_memory,
            "only_admission": args.only_admission}


if __name__ == "__main__":
    main()
