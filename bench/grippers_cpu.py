"""CPU time and wall time per parallel-jaw solve, the ray-cast projection cache off and on.

The solves of ``bench/grippers.py`` are timed by wall clock, which on a shared machine measures
the machine's load as much as the solver. Here every solve is timed both ways
(``time.process_time`` and ``time.perf_counter``) on the demo grasps of the generated
families (``--per-category`` instances each), for each parallel-jaw preset, with the collider
built beforehand, in two arms run alternately grasp by grasp: ``before`` (the collider
recomputes the ray projection on every cast, as before the cache) and ``after`` (the
projection kept per closing axis, :class:`graspcore.grippers.collision.MeshCollider`'s
default). The two arms must return the same configurations (checked: failure, width and pose
agree to 1e-9).

    python bench/grippers_cpu.py --per-category 2 --out bench/out/grippers_cpu.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from bench.adaptation import generated_demos  # noqa: E402
from graspcore.grippers import get_gripper  # noqa: E402
from graspcore.grippers.collision import MeshCollider, use_collider  # noqa: E402
from graspcore.grippers.solve import solve  # noqa: E402

MODELS = ("robotiq_2f85", "franka_hand")
GOAL_P50 = 0.050


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-category", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "grippers_cpu.json")
    args = ap.parse_args()
    info = machine_info()
    print(f"machine: {info['cpu']} x{info['cores']}, load "
          f"{tuple(round(x, 2) for x in info['loadavg'])}")
    gen = generated_demos(args.per_category)
    items = [(d, g) for ds in gen.values() for d in ds for g in d.grasps]
    cols = {d.demo_id: (MeshCollider(d.mesh, projections=0), MeshCollider(d.mesh))
            for ds in gen.values() for d in ds}
    times: dict[str, dict[str, dict[str, list[float]]]] = {
        m: {arm: {"cpu": [], "wall": []} for arm in ("before", "after")} for m in MODELS}
    mismatches = 0
    for model in MODELS:
        gripper = get_gripper(model)
        for d, g in items:
            out = {}
            for arm, col in zip(("before", "after"), cols[d.demo_id], strict=True):
                use_collider(d.mesh, col)
                c0, w0 = time.process_time(), time.perf_counter()
                r = solve(gripper, d.mesh, g)
                times[model][arm]["cpu"].append(time.process_time() - c0)
                times[model][arm]["wall"].append(time.perf_counter() - w0)
                out[arm] = r
            a, b = out["before"], out["after"]
            same = a.failure == b.failure and (a.width is None) == (b.width is None) and (
                a.width is None or (abs(a.width - b.width) < 1e-9
                                    and np.allclose(a.pose, b.pose, atol=1e-9)))
            mismatches += not same
    end = machine_info()
    rows = []
    start = tuple(round(x, 2) for x in info["loadavg"])
    stop = tuple(round(x, 2) for x in end["loadavg"])
    print(f"\n{len(items)} demo grasps per model; load {start} at start, {stop} at end; "
          f"configurations differing between the arms: {mismatches}\n")
    print("| model | arm | CPU p50 ms | CPU p95 ms | wall p50 ms | wall p95 ms | wall/CPU p50 "
          "| goal p50 |")
    print("|---|---|---|---|---|---|---|---|")
    for model in MODELS:
        for arm in ("before", "after"):
            t = times[model][arm]
            cpu, wall = (np.percentile(t[k], [50, 95]) * 1e3 for k in ("cpu", "wall"))
            row = {"model": model, "arm": arm, "cpu_p50_ms": cpu[0], "cpu_p95_ms": cpu[1],
                   "wall_p50_ms": wall[0], "wall_p95_ms": wall[1]}
            rows.append(row)
            print(f"| {model} | {arm} | {cpu[0]:.1f} | {cpu[1]:.1f} | {wall[0]:.1f} | "
                  f"{wall[1]:.1f} | {wall[0] / cpu[0]:.1f} | <= {GOAL_P50 * 1e3:.0f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": info, "machine_end": end,
                                    "command": " ".join(sys.argv), "grasps": len(items),
                                    "mismatches": mismatches, "rows": rows,
                                    "times": times}, indent=1, default=float))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
