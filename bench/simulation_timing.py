"""Speed goals of physical validation (issue #16): wall seconds per trial on one core, and 16
trials of one grasp with both cores.

For each object (real meshes of ``../shared/meshes`` with their CoACD decomposition from the
bench's cache, and the same object as its single convex hull): the demo band grasp closest to
mid-height is solved for the parallel jaw (the pipeline's robust selection); then, ``--repeats``
times, 16 trials in this process (wall and CPU seconds per trial) and 16 trials on a warm pool
of 2 worker processes (wall seconds). Medians are reported with the load average; on a shared
machine the wall figures are inflated by the load, the CPU seconds are what an idle core takes.

    python bench/simulation_timing.py                 # writes bench/out/simulation_timing.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from bench.simulation import MESHES, _warm  # noqa: E402

OBJECTS = ("mug/graspit_mug", "cup/ycb_065a_cups", "bottle/ycb_006_mustard_bottle")


def main() -> None:
    from bench.adaptation import real_demos
    from graspcore.grippers import get_gripper
    from graspcore.grippers.solve import solve
    from graspcore.pipeline import GRIPPER_SOLVE
    from graspcore.simulation import DecompositionCache, object_model, simulate_grasp

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cache", default=str(ROOT / "bench" / "out" / "decompositions"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "simulation_timing.json"))
    args = ap.parse_args()
    g = get_gripper("parallel_jaw")
    cache = DecompositionCache(args.cache)
    demos = {d.demo_id: d for ds in real_demos(MESHES).values() for d in ds}
    rows: list[dict[str, Any]] = []
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as ex:
        list(ex.map(_warm, range(2)))  # start-up and imports are not part of a trial
        for name in OBJECTS:
            d = demos[name]
            grasp = min(d.grasps, key=lambda x: abs(float(x.positions[:, 2].mean())
                                                   - float(d.mesh.center_of_mass[2])))
            cfg = solve(g, d.mesh, grasp, params=replace(GRIPPER_SOLVE, seed=0))
            if not cfg.valid:
                print(f"{name}: no valid configuration ({cfg.failure})", flush=True)
                continue
            for method in ("coacd", "convex_hull"):
                obj = object_model(d.mesh, cache=cache, method=method)
                serial, cpu, pool = [], [], []
                for _ in range(args.repeats):
                    r = simulate_grasp(obj, cfg, gripper=g, trials=16, seed=1)
                    serial.append(r.seconds_per_trial)
                    cpu.append(r.cpu_seconds_per_trial)
                    t0 = time.perf_counter()
                    simulate_grasp(obj, cfg, gripper=g, trials=16, seed=1, executor=ex)
                    pool.append(time.perf_counter() - t0)
                row = {"object": name, "method": obj.decomposition.method,
                       "reason": obj.decomposition.reason, "parts": obj.decomposition.n_parts,
                       "rate": r.rate, "wall_s_per_trial_one_core": statistics.median(serial),
                       "cpu_s_per_trial": statistics.median(cpu),
                       "wall_s_16_trials_2_workers": statistics.median(pool),
                       "loadavg": os.getloadavg()[0]}
                rows.append(row)
                print(json.dumps(row), flush=True)
    result = {"machine": machine_info(), "repeats": args.repeats, "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(markdown(result))


def markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    lines = [f"`python bench/simulation_timing.py` — {m['date']}, {m['cpu']}, {m['cores']} "
             f"cores, load {m['loadavg'][0]:.1f}; medians of {r['repeats']} repeats, "
             "16 trials each.", "",
             "| object | geometry (parts) | wall s/trial, one core (goal ≤ 0.5) | "
             "CPU s/trial | 16 trials, 2 workers, wall s (goal ≤ 5) | load |",
             "|---|---|---|---|---|---|"]
    for x in r["rows"]:
        lines.append(f"| {x['object']} | {x['method']} ({x['parts']}) | "
                     f"{x['wall_s_per_trial_one_core']:.3f} | {x['cpu_s_per_trial']:.3f} | "
                     f"{x['wall_s_16_trials_2_workers']:.2f} | {x['loadavg']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
