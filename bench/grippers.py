"""Benchmark of executable grasps: gripper configurations for adapted grasps (issue #15).

Suite: the cases of ``bench/adaptation.py`` (generated families; the real meshes of
``../shared/meshes`` unless ``--no-real``). For each case the pipeline adapts the demo grasp
(``graspcore.pipeline.adapt``, fallback on, k = 3) and, for each gripper model:

1. **Gripper demo.** The demo grasp is turned into a gripper grasp on the demo object
   (``solve(model, demo mesh, demo contacts)``); a case counts for a model only when that
   succeeds (a *parallel-jaw demo* / *hand demo*, as a demo stored with a gripper grasp would be).
2. **Solver.** ``solve(model, new mesh, adapted contacts, approach_hint = the demo's approach)``.
   With ``fallback``: when it fails, the pipeline's next candidate demo is adapted and solved
   (at most k demos), as the pipeline falls back today for epsilon.
3. **Rigid baseline** (CGDB / GraspIt! database style): the demo's gripper pose moved onto the
   new object by the upright frames only (translation of the reference point ``(c_x, c_y,
   z_min)``, no rotation), then executed: the parallel jaw closes its pads from there
   (``close_gripper``), the hand closes its fingers from the demo's joints (``close_hand``).

Valid = collision-free along the approach/retreat and at the grasp, within the stroke / joint
limits, touching the object with every pad / fingertip, and (parallel jaw) soft-finger
epsilon_L1 above 0.01. Seconds are per solve (wall clock, after the per-mesh collider is built).

    python bench/grippers.py                  # full run, writes bench/out/grippers.json
    python bench/grippers.py --quick --no-real
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from bench.adaptation import (  # noqa: E402
    MESHES,
    Case,
    Demo,
    build_cases,
    generated_demos,
    real_demos,
)
from graspcore.grasp import Grasp  # noqa: E402
from graspcore.grippers import GripperGrasp, get_gripper  # noqa: E402
from graspcore.grippers.approach import DEFAULT_PARAMS, SolveParams  # noqa: E402
from graspcore.grippers.collision import collider  # noqa: E402
from graspcore.grippers.hand_ik import close_hand  # noqa: E402
from graspcore.grippers.solve import close_gripper, solve  # noqa: E402
from graspcore.mesh import Mesh  # noqa: E402
from graspcore.pipeline import AdaptParams, Candidate, adapt  # noqa: E402

MODELS = ("robotiq_2f85", "franka_hand", "three_finger",
          "robotiq_2f85@before", "franka_hand@before")
"""``NAME@before``: the same model solved with ``SolveParams(slide=0)``, the parallel-jaw search
before the pinch could slide along the surface (the figure of the previous run, rerun here
side by side on the same adapted grasps)."""
GOALS = {"robotiq_2f85": (0.90, 0.050), "franka_hand": (0.90, 0.050),
         "three_finger": (0.80, 0.300)}
BEFORE = SolveParams(slide=0.0)


def model_and_params(model: str) -> tuple[str, SolveParams]:
    name, _, arm = model.partition("@")
    return name, BEFORE if arm == "before" else DEFAULT_PARAMS


def pct(x: list[float], q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def upright_reference(mesh: Mesh) -> np.ndarray:
    c = np.asarray(mesh.center_of_mass)
    return np.array([c[0], c[1], mesh.bounds[0, 2]])


def rigid_transfer(pose: np.ndarray, demo: Mesh, new: Mesh) -> np.ndarray:
    """The demo pose moved by the translation between the objects' upright reference points."""
    out = np.array(pose, dtype=np.float64)
    out[:3, 3] += upright_reference(new) - upright_reference(demo)
    return out


def baseline(model: str, demo_cfg: GripperGrasp, demo: Mesh, new: Mesh) -> GripperGrasp:
    gripper = get_gripper(model_and_params(model)[0])
    pose = rigid_transfer(demo_cfg.pose, demo, new)
    if demo_cfg.kind == "parallel_jaw":
        return close_gripper(gripper, new, pose)  # type: ignore[arg-type]
    assert demo_cfg.joints is not None
    return close_hand(gripper, new, pose, demo_cfg.joints)  # type: ignore[arg-type]


def adapted_grasps(case: Case, params: AdaptParams, new_features: dict[str, Any], k: int):
    """Yield (demo, adapted Grasp) for the case's candidates in the pipeline's fallback order."""
    pool = [case.demo] + case.fallbacks[: k - 1]
    tried: set[str] = set()
    while len(tried) < len(pool):
        cands = [Candidate(d.demo_id, d.mesh, d.grasps, features=d.features)
                 for d in pool if d.demo_id not in tried]
        res = adapt(case.new.mesh, cands, replace(params, label=case.label, k=len(cands)),
                    new_features=new_features[case.new.demo_id])
        if res.grasp is None or res.demo_id is None:
            return
        tried.add(str(res.demo_id))
        demo = next(d for d in pool if d.demo_id == str(res.demo_id))
        g = res.grasp
        yield demo, Grasp(np.asarray(g.positions), np.asarray(g.normals), g.label)


def run(cases: list[Case], new_features: dict[str, Any], k: int,
        models: tuple[str, ...] = MODELS) -> list[dict[str, Any]]:
    params = AdaptParams(fallback=True)
    demo_cfg: dict[tuple[str, str, str], GripperGrasp] = {}
    rows = []
    for ci, case in enumerate(cases):
        t_case = time.perf_counter()
        gen = adapted_grasps(case, params, new_features, k)
        first = next(gen, None)
        row: dict[str, Any] = {"category": case.category, "source": case.source,
                               "demo": case.demo.demo_id, "new": case.new.demo_id,
                               "label": case.label, "adapted": first is not None, "models": {}}
        if first is None:
            rows.append(row)
            continue
        collider(case.new.mesh)  # built once per mesh, outside the timed solves
        later: list[tuple[Demo, Grasp]] = []
        for model in models:
            name, sp = model_and_params(model)
            gripper = get_gripper(name)
            demo, grasp = first
            key = (demo.demo_id, grasp.label, model)
            dg = next(x for x in demo.grasps if x.label == grasp.label)
            if key not in demo_cfg:
                collider(demo.mesh)
                demo_cfg[key] = solve(gripper, demo.mesh, dg, params=sp)
            dcfg = demo_cfg[key]
            entry: dict[str, Any] = {"demo_valid": dcfg.valid}
            if dcfg.valid:
                t0 = time.perf_counter()
                c0 = time.process_time()
                r = solve(gripper, case.new.mesh, grasp, approach_hint=dcfg.approach, params=sp)
                entry.update(seconds=time.perf_counter() - t0,
                             cpu_seconds=time.process_time() - c0, valid=r.valid,
                             strategy=r.diagnostics.get("strategy"),
                             slid=r.diagnostics.get("slid"),
                             failure=r.failure, epsilon=r.epsilon, residual=r.residual,
                             approach_dot=float(r.approach @ dcfg.approach) if r.valid else None)
                t0 = time.perf_counter()
                b = baseline(model, dcfg, demo.mesh, case.new.mesh)
                entry.update(baseline_seconds=time.perf_counter() - t0, baseline_valid=b.valid,
                             baseline_failure=b.failure, baseline_epsilon=b.epsilon)
                valid_fb, fell_back = r.valid, False
                if not r.valid:  # the pipeline's fallback: the next candidate demo
                    if not later:
                        later = list(gen)
                    for demo2, grasp2 in later:
                        key2 = (demo2.demo_id, grasp2.label, model)
                        dg2 = next(x for x in demo2.grasps if x.label == grasp2.label)
                        if key2 not in demo_cfg:
                            demo_cfg[key2] = solve(gripper, demo2.mesh, dg2, params=sp)
                        hint = demo_cfg[key2].approach if demo_cfg[key2].valid else None
                        r2 = solve(gripper, case.new.mesh, grasp2, approach_hint=hint,
                                   params=sp)
                        if r2.valid:
                            valid_fb, fell_back = True, True
                            break
                entry.update(valid_with_fallback=valid_fb, fell_back=fell_back)
            row["models"][model] = entry
        row["seconds"] = time.perf_counter() - t_case
        rows.append(row)
        if (ci + 1) % 10 == 0:
            print(f"  {ci + 1}/{len(cases)} cases", flush=True)
    return rows


def summarise(rows: list[dict[str, Any]], models: tuple[str, ...] = MODELS) -> dict[str, Any]:
    out: dict[str, Any] = {"cases": len(rows), "adapted": sum(r["adapted"] for r in rows)}
    for model in models:
        es = [r["models"][model] for r in rows if model in r.get("models", {})]
        ok = [e for e in es if e["demo_valid"]]
        s: dict[str, Any] = {"adapted_cases": len(es), "gripper_demos": len(ok)}
        if ok:
            s.update(
                valid=float(np.mean([e["valid"] for e in ok])),
                valid_with_fallback=float(np.mean([e["valid_with_fallback"] for e in ok])),
                needed_fallback=float(np.mean([e["fell_back"] for e in ok])),
                baseline_valid=float(np.mean([e["baseline_valid"] for e in ok])),
                good=float(np.mean([e["valid"] and e["epsilon"] > 0.01 for e in ok])),
                baseline_good=float(np.mean([e["baseline_valid"] and e["baseline_epsilon"] > 0.01
                                             for e in ok])),
                seconds_p50=pct([e["seconds"] for e in ok], 50),
                seconds_p95=pct([e["seconds"] for e in ok], 95),
                cpu_seconds_p50=pct([e["cpu_seconds"] for e in ok], 50),
                cpu_seconds_p95=pct([e["cpu_seconds"] for e in ok], 95),
                slid=sum(1 for e in ok if e["valid"] and e.get("slid") is not None),
                slid_mm_max=1e3 * max([e["slid"] for e in ok if e["valid"]
                                       and e.get("slid") is not None] or [0.0]),
                residual_mm_p50=1e3 * pct([e["residual"] for e in ok if e["valid"]], 50),
                baseline_seconds_p50=pct([e["baseline_seconds"] for e in ok], 50),
                baseline_seconds_p95=pct([e["baseline_seconds"] for e in ok], 95),
                approach_dot_median=float(np.median(
                    [e["approach_dot"] for e in ok if e["approach_dot"] is not None]
                    or [np.nan])),
                failures=dict(Counter(e["failure"] for e in ok if e["failure"])),
                baseline_failures=dict(Counter(e["baseline_failure"] for e in ok
                                               if e["baseline_failure"])),
            )
        out[model] = s
    return out


def table(summary: dict[str, Any], models: tuple[str, ...] = MODELS) -> list[str]:
    lines = ["| model | gripper demos | valid | valid w/ fallback | needed fallback "
             "| baseline valid | good (eps>0.01) | baseline good | solve p50 ms | solve p95 ms "
             "| CPU p50 ms | CPU p95 ms | baseline p50 ms | slid | goal (valid, p50) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for model in models:
        s = summary[model]
        if not s.get("gripper_demos"):
            lines.append(f"| {model} | 0 | - | - | - | - | - | - | - | - | - | - | - | - | - |")
            continue
        goal = GOALS[model_and_params(model)[0]]
        lines.append(
            f"| {model} | {s['gripper_demos']}/{s['adapted_cases']} | {s['valid']:.3f} | "
            f"{s['valid_with_fallback']:.3f} | {s['needed_fallback']:.3f} | "
            f"{s['baseline_valid']:.3f} | {s['good']:.3f} | {s['baseline_good']:.3f} | "
            f"{1e3 * s['seconds_p50']:.1f} | {1e3 * s['seconds_p95']:.1f} | "
            f"{1e3 * s['cpu_seconds_p50']:.1f} | {1e3 * s['cpu_seconds_p95']:.1f} | "
            f"{1e3 * s['baseline_seconds_p50']:.1f} | {s['slid']} | "
            f">= {goal[0]:.2f}, <= {1e3 * goal[1]:.0f} |")
    lines.append("")
    for model in models:
        s = summary[model]
        if s.get("gripper_demos"):
            lines.append(f"- {model}: failures {s['failures']}; baseline failures "
                         f"{s['baseline_failures']}; median approach . demo approach "
                         f"{s['approach_dot_median']:.2f}; valid grasps' residual p50 "
                         f"{s['residual_mm_p50']:.1f} mm; slid at most {s['slid_mm_max']:.1f} mm")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer generated cases")
    ap.add_argument("--no-real", action="store_true", help="skip ../shared/meshes")
    ap.add_argument("--k", type=int, default=3)
    ap.add_argument("--models", default=",".join(MODELS),
                    help=f"comma-separated subset of {', '.join(MODELS)} (default: all)")
    ap.add_argument("--meshes", type=Path, default=MESHES)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "grippers.json")
    ap.add_argument("--markdown", type=Path, default=None,
                    help="also write the tables as a bench/results section")
    args = ap.parse_args()
    models = tuple(m for m in args.models.split(",") if m)
    unknown = [m for m in models if m not in MODELS]
    if unknown or not models:
        ap.error(f"unknown model(s) {', '.join(unknown) or '(none)'}; choose from "
                 f"{', '.join(MODELS)}")
    from graspcore.features import compute_features

    info = machine_info()
    print(f"machine: {info['cpu']} x{info['cores']}, {info['platform']}, "
          f"load {tuple(round(x, 2) for x in info['loadavg'])}")
    t = time.perf_counter()
    base = AdaptParams()
    gen = generated_demos(4 if args.quick else 6)
    real = {} if args.no_real else real_demos(args.meshes)
    cases = build_cases(gen, real, args.quick)
    demos = {d.demo_id: d for ds in (*gen.values(), *real.values()) for d in ds}
    new_features: dict[str, Any] = {}
    for d in demos.values():
        new_features[d.demo_id] = compute_features(d.mesh, base.new_samples, seed=base.seed)
        if d.grasps:
            contacts = np.concatenate([g.positions for g in d.grasps])
            d.features = compute_features(
                d.mesh, base.demo_samples, seed=base.seed,
                include_vertices=np.unique(d.mesh.nearest_vertices(contacts)))
    print(f"suite: {len(cases)} cases; setup {time.perf_counter() - t:.1f} s")
    rows = run(cases, new_features, args.k, models)
    summary = summarise(rows, models)
    print(f"\n{summary['adapted']} of {summary['cases']} cases adapted by the pipeline")
    lines = table(summary, models)
    print("\n" + "\n".join(lines))
    if args.markdown:
        end = machine_info()
        head = [
            "# Gripper configurations benchmark (bench/grippers.py)", "",
            f"Date {end['date']}; command `{' '.join(sys.argv)}`.",
            f"Machine: {info['cpu']}, {info['cores']} cores shared with other jobs, "
            f"{info['platform']}; load average {tuple(round(x, 2) for x in info['loadavg'])} "
            f"at start, {tuple(round(x, 2) for x in end['loadavg'])} at end.", "",
            f"{summary['adapted']} of {summary['cases']} cases of the adaptation suite adapted "
            "by the pipeline (fallback on, k = 3). A case counts for a model when the demo grasp "
            "has a valid configuration of that model on the demo object (a gripper demo). "
            "Valid = collision-free approach, grasp and retreat, within the stroke / joint "
            "limits, every pad / fingertip touching (parallel jaw: soft-finger eps_L1 > 0.01). "
            "Baseline = the demo's gripper pose moved by the upright frames only, then closed "
            "on the new object. Seconds per solve, wall clock.", "",
        ]
        args.markdown.write_text("\n".join(head + lines) + "\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine_info(), "command": " ".join(sys.argv),
                                    "summary": summary, "rows": rows}, indent=1, default=float))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
