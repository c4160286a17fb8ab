"""POST /adapt with ``gripper=parallel_jaw`` against the same request without (issue #15 goal:
p50 <= 1.5 x).

An in-process service (FastAPI TestClient, SQLite in a temporary folder, one worker process)
holds the seed library's objects (``seed_data/library``, with their grasp JSON) but the queries:
every other object (sorted by path), so a query never adapts from itself but has stored objects
of its category. Each query is sent as alternating pairs, without a gripper and with it, so that
load drift on a shared machine hits both sides alike. Reported: wall-clock p50/p95 of the
request and of the pipeline (``result.seconds.total``), the ratio of the medians, and the
gripper step's own seconds (``result.seconds.gripper``).

Then (unless ``--no-in-process``) the same queries against the same demos in process
(``graspcore.library.rank`` + ``graspcore.pipeline.adapt``, k = 3, no HTTP), in rounds that
alternate four arms: no gripper; ``gripper`` with the pipeline's default solve (robust
selection, demo-side configurations cached in process as in a long-lived worker); the same with
the demo-side cache emptied before each request (``cold``); and the old selection
(``gripper_solve=SolveParams()``: the first valid configuration, nearest the hint).

    python bench/grippers_adapt.py                 # writes bench/out/grippers_adapt.json
    python bench/grippers_adapt.py --pairs 4 --queries 3
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._machine import machine_info  # noqa: E402

LIBRARY = ROOT / "seed_data" / "library"


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=6, help="alternated pairs per query")
    ap.add_argument("--queries", type=int, default=4, help="query meshes (library objects)")
    ap.add_argument("--gripper", default="parallel_jaw")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "grippers_adapt.json")
    ap.add_argument("--upright", choices=("auto", "as_is", "pca"), default=None,
                    help="upright field of every request (default: the service's, auto); the "
                         "alignment is paid by both arms, so it dilutes the ratio")
    ap.add_argument("--no-in-process", action="store_true",
                    help="skip the in-process arms (old selection, cold demo cache)")
    args = ap.parse_args()

    from fastapi.testclient import TestClient

    from service.api.app import create_app
    from service.settings import Settings

    meshes = sorted(LIBRARY.glob("*/*.ply"))
    demos = [m for m in meshes if (m.parent / (m.stem + ".grasp.json")).exists()]
    # queries: the odd-numbered objects; demos: the rest (a query never adapts from itself)
    queries = demos[1::2][: args.queries]
    stored = [m for m in demos if m not in queries]
    rows: dict[str, dict[str, list[float]]] = {
        side: {"wall": [], "pipeline": [], "gripper": []} for side in ("none", args.gripper)}
    outcomes: dict[str, list[Any]] = {"none": [], args.gripper: []}
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), database_url=f"sqlite:///{tmp}/b.sqlite3",
                            seed_dir=None, pool_size=1, queue_size=4, cpu_timeout=120.0)
        with TestClient(create_app(settings)) as client:
            for m in stored:
                grasps = (m.parent / (m.stem + ".grasp.json")).read_text()
                r = client.post("/demos", files={"mesh": (m.name, m.read_bytes())},
                                data={"grasps": grasps, "name": m.stem,
                                      "category": m.parent.name})
                if r.status_code != 201:
                    print(f"skip demo {m.name}: {r.status_code}", file=sys.stderr)
            for q in queries:
                data = q.read_bytes()
                client.post("/adapt", files={"mesh": (q.name, data)}, data={"k": "3"})  # warm
                for _ in range(args.pairs):
                    for side in ("none", args.gripper):
                        form = {"k": "3", **({} if side == "none" else {"gripper": side}),
                                **({} if args.upright is None else {"upright": args.upright})}
                        t = time.perf_counter()
                        r = client.post("/adapt", files={"mesh": (q.name, data)}, data=form)
                        wall = time.perf_counter() - t
                        out = r.json()["result"]
                        rows[side]["wall"].append(wall)
                        rows[side]["pipeline"].append(out["seconds"]["total"])
                        rows[side]["gripper"].append(out["seconds"].get("gripper", 0.0))
                        g = out.get("gripper")
                        outcomes[side].append({"query": q.stem, "success": out["success"],
                                               "gripper_valid": None if g is None
                                               else g["valid"],
                                               "attempts": len(out["attempts"])})
    summary = {side: {f"{k}_p{p}": _pct(v, p) for k, v in cols.items() for p in (50, 95)}
               for side, cols in rows.items()}
    ratio = summary[args.gripper]["wall_p50"] / summary["none"]["wall_p50"]
    valid = [o["gripper_valid"] for o in outcomes[args.gripper]]
    report = {"machine": machine_info(), "pairs": args.pairs, "upright": args.upright,
              "queries": [q.stem for q in queries], "demos": len(stored), "summary": summary,
              "ratio_wall_p50": ratio,
              "ratio_pipeline_p50": summary[args.gripper]["pipeline_p50"]
              / summary["none"]["pipeline_p50"],
              "gripper_valid_share": float(np.mean([bool(v) for v in valid])) if valid else None,
              "outcomes": outcomes, "raw": rows}
    if not args.no_in_process:
        report["in_process"] = in_process(queries, stored, args.gripper, args.pairs)
    report["machine_end_loadavg"] = list(machine_info()["loadavg"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    m = report["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, load {m['loadavg']}, {m['date']}")
    print(f"{len(queries)} queries x {args.pairs} pairs, {len(stored)} demos, k = 3, "
          f"upright {args.upright or 'the default'}")
    print(f"{'gripper':14s} {'wall p50':>9s} {'wall p95':>9s} {'pipe p50':>9s} "
          f"{'grip p50':>9s}")
    for side in ("none", args.gripper):
        s = summary[side]
        print(f"{side:14s} {s['wall_p50']:9.3f} {s['wall_p95']:9.3f} {s['pipeline_p50']:9.3f} "
              f"{s['gripper_p50']:9.3f}")
    print(f"ratio of wall p50: {ratio:.2f} (goal <= 1.5); pipeline p50 ratio "
          f"{report['ratio_pipeline_p50']:.2f}; valid gripper grasp in "
          f"{report['gripper_valid_share']:.0%} of the gripper requests")
    if "in_process" in report:
        ip = report["in_process"]
        print(f"in process ({len(queries)} queries x {args.pairs} rounds, arms alternated):")
        print(f"{'arm':22s} {'p50 s':>7s} {'p95 s':>7s} {'grip p50':>9s} {'ratio p50':>9s} "
              f"{'valid':>6s}")
        for arm, row in ip["arms"].items():
            print(f"{arm:22s} {row['p50']:7.3f} {row['p95']:7.3f} {row['gripper_p50']:9.3f} "
                  f"{row['ratio_p50']:9.2f} {row['valid_share']:6.0%}")
    print(f"wrote {args.out}")


def in_process(queries: list[Path], stored: list[Path], gripper: str, rounds: int
               ) -> dict[str, Any]:
    """The in-process arms (module docstring): wall seconds of ``adapt`` per arm."""
    from dataclasses import replace

    import graspcore.pipeline as pipeline
    from graspcore.grippers.solve import SolveParams
    from graspcore.library import prepare_demo, rank, read_mesh

    lib = [prepare_demo(m, m.parent / (m.stem + ".grasp.json"), m.stem) for m in stored]
    qs = [(q.stem, read_mesh(q)) for q in queries]
    cands = {name: rank(mesh, lib)[:3] for name, mesh in qs}
    base = pipeline.AdaptParams(k=3)
    arms = {"none": base,
            f"{gripper} (robust)": replace(base, gripper=gripper),
            f"{gripper} (robust, cold)": replace(base, gripper=gripper),
            f"{gripper} (first)": replace(base, gripper=gripper,
                                          gripper_solve=SolveParams())}
    cols: dict[str, dict[str, list[Any]]] = {a: {"wall": [], "gripper": [], "valid": []}
                                             for a in arms}
    for name, mesh in qs:
        pipeline.adapt(mesh, cands[name], base)  # warm
    pipeline.clear_demo_configurations()
    for _ in range(rounds):
        for name, mesh in qs:
            for arm, params in arms.items():
                if arm.endswith("cold)"):
                    pipeline.clear_demo_configurations()
                t = time.perf_counter()
                res = pipeline.adapt(mesh, cands[name], params)
                cols[arm]["wall"].append(time.perf_counter() - t)
                cols[arm]["gripper"].append(res.seconds.get("gripper", 0.0))
                cols[arm]["valid"].append(None if params.gripper is None
                                          else bool(res.gripper is not None
                                                    and res.gripper.valid))
    none_p50 = _pct(cols["none"]["wall"], 50)
    out = {}
    for arm, c in cols.items():
        valid = [v for v in c["valid"] if v is not None]
        out[arm] = {"p50": _pct(c["wall"], 50), "p95": _pct(c["wall"], 95),
                    "gripper_p50": _pct(c["gripper"], 50),
                    "ratio_p50": _pct(c["wall"], 50) / none_p50,
                    "valid_share": float(np.mean(valid)) if valid else 1.0}
    return {"rounds": rounds, "arms": out, "raw": cols,
            "note": "first round after clear_demo_configurations(): the robust arm's cache is "
                    "cold for each demo's first use"}


if __name__ == "__main__":
    main()
