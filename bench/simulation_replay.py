"""Replay arm (b) of ``bench/simulation.py --pipeline --real --source real --case-step 8`` on
chosen cases with and without the jaw's region pairs (``graspcore.pipeline.region_pairs``),
each grasp judged exactly as the bench's ``sim()`` does (``simulate_grasp`` on the CoACD model
from ``--cache``) with every (trial seed, trials) of ``--seeds``.

Why: a change that alters only some cases' grasps leaves the others' judgements unchanged (same
grasp, same seeds, deterministic trials), so the pooled figures of an earlier multi-seed run can
be updated by replaying only the changed cases; the ``old`` rows must reproduce the earlier
per-case counts (checked by the reader of the output, e.g. against bench/results/simulation.md).

    python bench/simulation_replay.py --cases ycb_021_bleach,pybullet_mug->mug/ycb_025_mug \
        --seeds 1:8,2:16,3:32,4:32,5:32 --out bench/out/replay.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import graspcore.pipeline as P  # noqa: E402
from bench.adaptation import build_cases, generated_demos, real_demos  # noqa: E402
from graspcore.grippers import get_gripper  # noqa: E402
from graspcore.simulation import DecompositionCache, object_model, simulate_grasp  # noqa: E402

MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", ROOT.parent / "shared" / "meshes"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", required=True, help="comma-separated substrings of demo->new:label")
    ap.add_argument("--seeds", default="1:8,2:16", help="trial_seed:trials,...")
    ap.add_argument("--case-step", type=int, default=8)
    ap.add_argument("--cache", default=str(ROOT / "bench" / "out" / "decompositions"))
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "simulation_replay.json"))
    args = ap.parse_args()
    seeds = [tuple(int(v) for v in x.split(":")) for x in args.seeds.split(",")]
    want = args.cases.split(",")
    cases = [c for c in build_cases(generated_demos(4), real_demos(MESHES), False)[::args.case_step]
             if c.source == "real"]
    cache = DecompositionCache(args.cache)
    g = get_gripper("parallel_jaw")
    real_rp = P.region_pairs
    out = []
    for c in cases:
        key = f"{c.demo.demo_id}->{c.new.demo_id}:{c.label}"
        if not any(w in key for w in want):
            continue
        cand = [P.Candidate(c.demo.demo_id, c.demo.mesh, c.demo.grasps, features=c.demo.features)]
        params = P.AdaptParams(gripper="parallel_jaw", fallback=False, k=1, seed=0, label=c.label)
        grasps = {}
        for arm, rp in (("old", lambda *a, **k: []), ("new", real_rp)):
            P.region_pairs = rp  # "old": no region pairs (the pipeline before the change)
            try:
                res = P.adapt(c.new.mesh, cand, params)
            finally:
                P.region_pairs = real_rp
            grasps[arm] = res.gripper_in_upload() if res.success else None
        model = object_model(c.new.mesh, cache=cache, method="coacd")
        for arm, gg in grasps.items():
            if gg is None:
                continue
            row = {"case": key, "arm": arm, "width": gg.width,
                   "strategy": gg.diagnostics.get("strategy"),
                   "contacts_from": gg.diagnostics.get("contacts_from"),
                   "score": gg.diagnostics.get("score"),
                   "decomposition": model.decomposition.method,
                   "parts": model.decomposition.n_parts, "seeds": {}}
            for s, t in seeds:
                t0 = time.perf_counter()
                r = simulate_grasp(model, gg, gripper=g, mesh=c.new.mesh, trials=t, seed=s)
                row["seeds"][s] = {"k": r.successes, "n": r.n_trials,
                                   "spt": r.seconds_per_trial, "cpu": r.cpu_seconds_per_trial,
                                   "wall": time.perf_counter() - t0,
                                   "fail": r.summary()["failures"]}
            row["k"] = sum(v["k"] for v in row["seeds"].values())
            row["n"] = sum(v["n"] for v in row["seeds"].values())
            print(json.dumps(row), flush=True)
            out.append(row)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
