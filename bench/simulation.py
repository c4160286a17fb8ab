"""Benchmark of physical validation: simulated success of parallel-jaw grasps in MuJoCo.

Issue #16 asks for five arms side by side; this skeleton runs those that need no pipeline
integration yet and says which it skips:

* (a) **demo**: each demo grasp on its own demo object. A demo grasp is a set of 3-4 point
  contacts (``graspcore.datasets.families.demo_grasps``, or height bands on the real meshes as in
  ``bench/adaptation.py``); a parallel jaw takes its most opposed contact pair.
* (d) **antipodal**: no demo. Dex-Net 1.0's planner: antipodal pairs sampled on the mesh (a
  surface point, the opposite surface along its inward normal, both normals inside the friction
  cone of the line between them, mu = 0.5), taken in a seeded random order and kept when the
  gripper solver finds a configuration (width within the stroke, collision-free approach,
  soft-finger epsilon_L1 > 0.01), up to ``--per-object`` of them.
* ``--pipeline`` adds, on the cases of ``bench/adaptation.py`` (a demo object, a new object of
  its category, one demo grasp; every ``--case-step``-th case), for the cases whose demo grasp
  has a parallel-jaw configuration on the demo: (a') that demo configuration on the demo
  object; (b) **adapted**: ``graspcore.pipeline.adapt`` with ``AdaptParams(gripper=...)`` from
  that one demo, the pipeline's gripper grasp (``gripper_in_upload``); (c) **transferred**: the
  same correspondence with ``max_rounds=0`` (no hill climbing) and no epsilon judge, its contacts
  solved with the demo's approach as hint; (e) **rigid demo pose**: the demo configuration moved
  by the upright reference points only and closed there (``bench/grippers.py``'s baseline). A
  case whose arm yields no valid configuration counts as ``--trials`` failed trials (reported
  as ``no_config``). The judging trials are seeded by ``--trial-seed`` (default ``--seed + 1``),
  apart from the seed of the gripper's robust selection and of ``simulate_rank``; the ``@sel``
  arms judge a', b and c again with ``--seed`` (how much a selection fits its own draws).
  ``--sim-rank N`` adds ``b_adapted_simrankN``: the pipeline with
  ``AdaptParams.simulate_rank=N`` over the case's demo and up to 2 other demos of its category.

Contacts -> gripper pose for both arms: ``graspcore.grippers.solve.solve_parallel_jaw`` (closing
axis, width, collision-free approach searched about the axis, pads closed onto the mesh).

Every grasp gets ``--trials`` perturbed trials (``graspcore.simulation.simulate_grasp``) and the
analytic numbers: the solver's soft-finger epsilon_L1, robust epsilon and PFC under the same
draws.
Reported per arm: pooled success rate with its Wilson 95 % interval, mean per-grasp rate,
Pearson/Spearman correlation of epsilon, robust epsilon and PFC with the per-grasp rate, and wall
seconds per trial (one core); and the wall time of 16 trials of one grasp on 2 workers.

    python bench/simulation.py              # generated objects, writes bench/out/simulation.json
    python bench/simulation.py --quick      # 3 objects, 4 trials: a smoke test
    python bench/simulation.py --real       # also the real meshes of ../shared/meshes
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from graspcore.grippers import ParallelJawGripper, get_gripper  # noqa: E402
from graspcore.grippers.result import GripperGrasp  # noqa: E402
from graspcore.grippers.solve import solve_parallel_jaw  # noqa: E402
from graspcore.mesh import Mesh  # noqa: E402
from graspcore.mesh_io import load_mesh  # noqa: E402
from graspcore.simulation import (  # noqa: E402
    SIM_VERSION,
    DecompositionCache,
    object_model,
    simulate_grasp,
    wilson_interval,
)

MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", ROOT.parent / "shared" / "meshes"))


@dataclass
class JawGrasp:
    arm: str
    obj: str
    label: str
    grasp: GripperGrasp


# -- grasps -----------------------------------------------------------------------------------
def antipodal_pairs(mesh: Mesh, rng: np.random.Generator, n: int = 400, mu: float = 0.5
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Dex-Net 1.0 antipodal sampling: surface point, opposite point along -n, cone test."""
    import trimesh

    tm = mesh.trimesh
    pts, faces = trimesh.sample.sample_surface(tm, n, seed=int(rng.integers(1 << 31)))
    nrm = mesh.face_normals[faces]
    cos_cone = np.cos(np.arctan(mu))
    out = []
    for i, q, nq in zip(*mesh.opposite_points(pts, nrm), strict=True):
        d = (q - pts[i]) / np.linalg.norm(q - pts[i])
        if -nrm[i] @ d >= cos_cone and nq @ d >= cos_cone:
            out.append((pts[i], q))
    return out


# -- objects ----------------------------------------------------------------------------------
def generated_objects(quick: bool) -> list[tuple[str, Mesh, list[Any]]]:
    from graspcore.datasets import families

    cats = families.CATEGORIES[:3] if quick else families.CATEGORIES
    out = []
    for cat in cats:
        o = families.family_instances(cat, 1, seed=7)[0]
        out.append((f"gen/{cat}", o.mesh(), list(families.demo_grasps(o))))
    return out


def real_objects() -> list[tuple[str, Mesh, list[Any]]]:
    if not MESHES.is_dir():
        print(f"{MESHES} absent: real meshes skipped")
        return []
    from bench.adaptation import band_grasps

    out = []
    for sub in sorted(MESHES.iterdir()):
        if not sub.is_dir() or sub.name == "distractor":
            continue
        for f in sorted(sub.glob("*.ply")):
            m = load_mesh(f.read_bytes(), "ply")
            out.append((f"real/{sub.name}/{f.stem}", m, band_grasps(m)))
    return out


def grasps_for(name: str, mesh: Mesh, demo_grasps: list[Any], g: ParallelJawGripper,
               per_object: int, rng: np.random.Generator) -> tuple[list[JawGrasp], dict]:
    out: list[JawGrasp] = []
    stats: dict[str, Any] = {"demo_grasps": len(demo_grasps), "demo_no_pose": 0,
                             "antipodal_pairs": 0, "antipodal_kept": 0, "solve_failures": {}}

    def solved(p: np.ndarray, n: np.ndarray) -> GripperGrasp | None:
        gg = solve_parallel_jaw(g, mesh, p, n)
        if gg.failure is not None:
            stats["solve_failures"][gg.failure] = stats["solve_failures"].get(gg.failure, 0) + 1
            return None
        return gg

    for dg in demo_grasps:
        gr = dg.with_mesh_normals(mesh)
        gg = solved(gr.positions, gr.normals)
        if gg is None:
            stats["demo_no_pose"] += 1
            continue
        out.append(JawGrasp("a_demo", name, gr.label, gg))
    pairs = antipodal_pairs(mesh, rng)
    stats["antipodal_pairs"] = len(pairs)
    for k in rng.permutation(len(pairs)):
        if stats["antipodal_kept"] >= per_object:
            break
        p = np.array(pairs[k])
        n = mesh.closest_points(p).normal
        gg = solved(p, n)  # soft-finger epsilon > 0.01 is the solver's own filter
        if gg is None:
            continue
        stats["antipodal_kept"] += 1
        out.append(JawGrasp("d_antipodal", name, f"pair{k}", gg))
    return out, stats


# -- run --------------------------------------------------------------------------------------
def _warm(_: int) -> bool:
    import mujoco  # noqa: F401

    import graspcore.simulation  # noqa: F401

    return True


def failure_phases(r: Any) -> dict[str, int]:
    """Failed trials counted by ``failure@phase`` (which criterion, at the end of which phase)."""
    out: dict[str, int] = {}
    for t in r.trials:
        if not t.success:
            k = f"{t.failure}@{t.phase}"
            out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def correlation(x: list[float], y: list[float]) -> dict[str, float | None]:
    from scipy import stats

    if len(x) < 3 or np.std(x) == 0 or np.std(y) == 0:
        return {"pearson": None, "spearman": None}
    return {"pearson": float(stats.pearsonr(x, y)[0]),
            "spearman": float(stats.spearmanr(x, y)[0])}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    k = sum(r["successes"] for r in rows)
    n = sum(r["n_trials"] for r in rows)
    rates = [r["rate"] for r in rows]
    timed = [r for r in rows if not r.get("no_config")]  # no trial ran for a missing config
    spt = [r["seconds_per_trial"] for r in timed] or [float("nan")]
    cpt = [r["cpu_seconds_per_trial"] for r in timed] or [float("nan")]
    return {
        "grasps": len(rows), "trials": n, "successes": k,
        "unstable_trials": sum(r["failures"].get("unstable", 0) for r in rows),
        "no_config": sum(bool(r.get("no_config")) for r in rows),
        "pooled_rate": k / n if n else None, "interval": list(wilson_interval(k, n)),
        "mean_grasp_rate": float(np.mean(rates)) if rows else None,
        "corr_epsilon": correlation([r["epsilon"] for r in rows], rates),
        "corr_robust_epsilon": correlation([r["robust_epsilon"] for r in rows], rates),
        "corr_pfc": correlation([r["p_force_closure"] for r in rows], rates),
        "seconds_per_trial_mean": float(np.mean(spt)) if rows else None,
        "seconds_per_trial_p95": float(np.percentile(spt, 95)) if rows else None,
        "cpu_seconds_per_trial_mean": float(np.mean(cpt)) if rows else None,
        "cpu_seconds_per_trial_p95": float(np.percentile(cpt, 95)) if rows else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--real", action="store_true", help="also ../shared/meshes")
    ap.add_argument("--trials", type=int, default=None)
    ap.add_argument("--per-object", type=int, default=3)
    ap.add_argument("--gripper", default="parallel_jaw")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=str(ROOT / "bench" / "out" / "decompositions"))
    ap.add_argument("--method", choices=("coacd", "convex_hull"), default="coacd",
                    help="collision geometry (convex_hull: no CoACD, for reduced runs)")
    ap.add_argument("--pipeline", action="store_true", help="arms b, c, e on adaptation cases")
    ap.add_argument("--case-step", type=int, default=8, help="every n-th adaptation case")
    ap.add_argument("--no-ad", action="store_true", help="skip the a/d arms on the objects")
    ap.add_argument("--ad-source", choices=("all", "generated", "real"), default="all",
                    help="a/d arms only on these objects (real needs --real)")
    ap.add_argument("--ad-objects", default="",
                    help="comma-separated substrings: a/d arms only on the objects whose name "
                         "(gen/<category>, real/<category>/<stem>) contains one")
    ap.add_argument("--source", choices=("all", "generated", "real"), default="all",
                    help="pipeline arms only on these cases of the --case-step subset (the "
                         "same cases as a run over all)")
    ap.add_argument("--cases", default="",
                    help="comma-separated substrings: pipeline arms only on the cases of the "
                         "--case-step subset whose 'demo->new:label' contains one")
    ap.add_argument("--trial-seed", type=int, default=None,
                    help="seed of the judging trials (default: --seed + 1, disjoint from the "
                         "seed of the gripper's robust selection and of simulate_rank)")
    ap.add_argument("--sim-rank", type=int, default=0, metavar="N",
                    help="also arm b_adapted_simrankN: AdaptParams.simulate_rank=N over the "
                         "case's demo and up to 2 other demos of its category")
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "simulation.json"))
    ap.add_argument("--first", action="store_true",
                    help="also the _first arms (the solver's first valid configuration)")
    args = ap.parse_args()
    trials = args.trials or (4 if args.quick else 16)
    if args.trial_seed is None:
        args.trial_seed = args.seed + 1
    g = get_gripper(args.gripper)
    assert isinstance(g, ParallelJawGripper)
    cache = DecompositionCache(args.cache)
    rng = np.random.default_rng(args.seed)
    objects = [] if args.no_ad else (
        (generated_objects(args.quick) if args.ad_source != "real" else [])
        + (real_objects() if args.real and args.ad_source != "generated" else []))
    if args.ad_objects:
        keep = args.ad_objects.split(",")
        objects = [o for o in objects if any(k in o[0] for k in keep)]
    rows: list[dict[str, Any]] = []
    per_obj: dict[str, Any] = {}
    t_all = time.perf_counter()
    one_grasp: tuple[Any, JawGrasp] | None = None
    for name, mesh, demo_grasps in objects:
        t0 = time.perf_counter()
        obj = object_model(mesh, cache=cache, method=args.method)
        d = obj.decomposition
        grasps, stats = grasps_for(name, mesh, demo_grasps, g, args.per_object, rng)
        per_obj[name] = {**stats, "parts": d.n_parts, "decomposition": d.method,
                         "decomposition_reason": d.reason, "decomposition_s": d.seconds,
                         "from_cache": d.from_cache, "notes": list(obj.notes),
                         "vertices": mesh.n_vertices}
        for jg in grasps:
            r = simulate_grasp(obj, jg.grasp, gripper=g, mesh=mesh, trials=trials,
                               seed=args.trial_seed)
            assert r.quality is not None
            rows.append({
                "arm": jg.arm, "object": name, "label": jg.label,
                "width": jg.grasp.width,
                "successes": r.successes, "n_trials": r.n_trials, "rate": r.rate,
                "interval": list(r.interval),
                "epsilon": jg.grasp.epsilon,
                "robust_epsilon": r.quality.robust_epsilon,
                "p_force_closure": r.quality.p_force_closure,
                "seconds_per_trial": r.seconds_per_trial,
                "cpu_seconds_per_trial": r.cpu_seconds_per_trial,
                "failures": r.summary()["failures"],
            })
            if one_grasp is None and r.rate > 0:
                one_grasp = (obj, jg)
        print(f"{name:32s} parts {d.n_parts:2d} ({d.method}{', cached' if d.from_cache else ''})"
              f"  grasps {len(grasps):2d}  {time.perf_counter() - t0:6.1f} s", flush=True)
    pool = None
    if one_grasp is not None:
        obj, jg = one_grasp
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as ex:
            list(ex.map(_warm, range(2)))  # start-up and imports are not part of a trial
            t0 = time.perf_counter()
            simulate_grasp(obj, jg.grasp, gripper=g, trials=16, seed=args.seed, executor=ex)
            pool = {"object": jg.obj, "trials": 16, "workers": 2,
                    "wall_s": time.perf_counter() - t0}
    arm_names = [] if args.no_ad else ["a_demo", "d_antipodal"]
    not_run: dict[str, str] = {}
    cases_info: dict[str, Any] = {}
    if args.pipeline:
        prow, cases_info = pipeline_arms(args, g, trials, cache)
        rows += prow
        arm_names += ["a_case_demo", "b_adapted", "c_transferred", "e_rigid_demo_pose"]
        if args.sim_rank:
            arm_names.append(f"b_adapted_simrank{args.sim_rank}")
        arm_names += ["a_case_demo@sel", "b_adapted@sel", "c_transferred@sel"]
        if args.first:
            arm_names += ["a_case_demo_first", "b_adapted_first", "c_transferred_first"]
    else:
        not_run = {"b_adapted": "run with --pipeline", "c_transferred": "run with --pipeline",
                   "e_rigid_demo_pose": "run with --pipeline"}
    arms = {arm: summarise([r for r in rows if r["arm"] == arm]) for arm in arm_names}
    result = {
        "machine": machine_info(), "sim_version": SIM_VERSION, "gripper": args.gripper,
        "trials_per_grasp": trials, "seed": args.seed, "trial_seed": args.trial_seed,
        "sim_rank": args.sim_rank, "quick": args.quick, "real": args.real,
        "argv": sys.argv[1:], "method": args.method, "pipeline": args.pipeline,
        "case_step": args.case_step, "source": args.source,
        "cases": cases_info,
        "arms": arms, "not_run": not_run,
        "pool_16_trials": pool, "objects": per_obj, "rows": rows,
        "wall_s": time.perf_counter() - t_all,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(markdown(result))


def pipeline_arms(args: Any, g: ParallelJawGripper, trials: int, cache: Any
                  ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Arms a', b, c, e on every ``case_step``-th case of ``bench/adaptation.py`` (docstring)."""
    from dataclasses import replace

    from bench.adaptation import build_cases, generated_demos, real_demos
    from bench.grippers import baseline
    from graspcore.grippers.solve import solve
    from graspcore.pipeline import AdaptParams, Candidate, adapt

    gen = generated_demos(4 if not args.quick else 2)
    real = real_demos(MESHES) if args.real else {}
    cases = build_cases(gen, real, args.quick)[:: max(1, args.case_step)]
    if args.source != "all":
        cases = [c for c in cases if c.source == args.source]
    if args.cases:
        want = args.cases.split(",")
        cases = [c for c in cases if any(w in f"{c.demo.demo_id}->{c.new.demo_id}:{c.label}"
                                         for w in want)]
    family = {**gen, **real}
    models: dict[int, Any] = {}

    def model_of(mesh: Mesh) -> Any:
        if id(mesh) not in models:
            models[id(mesh)] = object_model(mesh, cache=cache, method=args.method)
        return models[id(mesh)]

    rows: list[dict[str, Any]] = []
    info = {"suite": len(build_cases(gen, real, args.quick)), "run": len(cases),
            "demo_no_config": 0, "no_config": {}}

    def sim(arm: str, case: Any, mesh: Mesh, gg: GripperGrasp | None,
            seed: int | None = None, **extra: Any) -> None:
        seed = args.trial_seed if seed is None else seed
        label = f"{case.demo.demo_id}->{case.new.demo_id}:{case.label}"
        if gg is None or not gg.valid:
            info["no_config"][arm] = info["no_config"].get(arm, 0) + 1
            rows.append({"arm": arm, "object": case.new.demo_id, "label": label, "width": None,
                         "successes": 0, "n_trials": trials, "rate": 0.0,
                         "interval": list(wilson_interval(0, trials)), "epsilon": 0.0,
                         "robust_epsilon": 0.0, "p_force_closure": 0.0,
                         "seconds_per_trial": float("nan"),
                         "cpu_seconds_per_trial": float("nan"),
                         "failures": {"no_config": trials}, "no_config": True,
                         "failure_phases": {"no_config": trials}, **extra})
            return
        r = simulate_grasp(model_of(mesh), gg, gripper=g, mesh=mesh, trials=trials,
                           seed=seed)
        assert r.quality is not None
        rows.append({"arm": arm, "object": case.new.demo_id, "label": label,
                     "width": gg.width, "successes": r.successes, "n_trials": r.n_trials,
                     "rate": r.rate, "interval": list(r.interval), "epsilon": gg.epsilon,
                     "robust_epsilon": r.quality.robust_epsilon,
                     "p_force_closure": r.quality.p_force_closure,
                     "seconds_per_trial": r.seconds_per_trial,
                     "cpu_seconds_per_trial": r.cpu_seconds_per_trial,
                     "failures": r.summary()["failures"], "no_config": False,
                     "failure_phases": failure_phases(r), "strategy":
                     gg.diagnostics.get("strategy"),
                     "contacts_from": gg.diagnostics.get("contacts_from"),
                     "residual": gg.residual,
                     "detail": gg.detail, **extra})

    from graspcore.grasp import Grasp
    from graspcore.grippers.solve import SolveParams
    from graspcore.pipeline import GRIPPER_SOLVE

    # the gripper configuration: the pipeline's default (select="robust") for every arm, and,
    # side by side, the solver's first valid configuration (select="first", the earlier runs)
    selects = {"": replace(GRIPPER_SOLVE, seed=args.seed),
               "_first": SolveParams(select="first", seed=args.seed)}
    if not args.first:
        del selects["_first"]
    first = SolveParams(select="first", seed=args.seed)
    b_params = AdaptParams(gripper=args.gripper, fallback=False, k=1, seed=args.seed)
    c_params = AdaptParams(max_rounds=0, epsilon=1e-12, fallback=False, k=1, seed=args.seed)
    for ci, case in enumerate(cases):
        t0 = time.perf_counter()
        dg = next(x for x in case.demo.grasps if x.label == case.label)
        dcfg = solve(g, case.demo.mesh, dg, params=first)
        if not dcfg.valid:
            info["demo_no_config"] += 1
            continue
        cand = [Candidate(case.demo.demo_id, case.demo.mesh, case.demo.grasps,
                          features=case.demo.features)]
        res_c = adapt(case.new.mesh, cand, replace(c_params, label=case.label))
        for suffix, sp in selects.items():
            d_sel = dcfg if suffix else solve(g, case.demo.mesh, dg, params=sp)
            sim("a_case_demo" + suffix, case, case.demo.mesh, d_sel)
            if not suffix:  # judged with the selection's own seed: how much it fits its draws
                sim("a_case_demo@sel", case, case.demo.mesh, d_sel, seed=args.seed)
            # "_first" is the pipeline before this change: the first configuration and no
            # demo-configuration hint
            res = adapt(case.new.mesh, cand, replace(b_params, label=case.label,
                                                     gripper_solve=sp,
                                                     gripper_demo_hint=not suffix))
            sim("b_adapted" + suffix, case, case.new.mesh,
                res.gripper_in_upload() if res.success else None)
            if not suffix:
                sim("b_adapted@sel", case, case.new.mesh,
                    res.gripper_in_upload() if res.success else None, seed=args.seed)
            c_cfg = None
            if res_c.grasp is not None:
                gc = res_c.grasp
                c_cfg = solve(g, case.new.mesh, Grasp(np.asarray(gc.positions),
                                                      np.asarray(gc.normals), gc.label),
                              approach_hint=dcfg.approach, params=sp)
            sim("c_transferred" + suffix, case, case.new.mesh, c_cfg)
            if not suffix:
                sim("c_transferred@sel", case, case.new.mesh, c_cfg, seed=args.seed)
        sim("e_rigid_demo_pose", case, case.new.mesh,
            baseline(args.gripper, dcfg, case.demo.mesh, case.new.mesh))
        if args.sim_rank:
            # the pipeline ranking by simulation: the case's demo first, then up to 2 other
            # demos of the category (the real cases' other meshes; for generated cases the
            # other instances of the family), each adapted and its grasp simulated with
            # simulate_rank trials seeded by --seed (the judging trials use --trial-seed)
            fb = case.fallbacks or [d for d in family[case.category]
                                    if d.demo_id not in (case.demo.demo_id, case.new.demo_id)]
            sr_cands = cand + [Candidate(d.demo_id, d.mesh, d.grasps, features=d.features)
                               for d in fb[:2] if any(x.label == case.label for x in d.grasps)]
            res_s = adapt(case.new.mesh, sr_cands,
                          replace(b_params, label=case.label, k=len(sr_cands), fallback=True,
                                  simulate_rank=args.sim_rank,
                                  simulate_geometry=args.method),
                          simulation_model=model_of)
            rk = res_s.simulation_ranking or {}
            ch = rk.get("chosen")
            sim(f"b_adapted_simrank{args.sim_rank}", case, case.new.mesh,
                res_s.gripper_in_upload() if res_s.success else None,
                ranking={"candidates": len(sr_cands), "simulated": len(rk.get("grasps", [])),
                         "chosen": None if ch is None else rk["grasps"][ch],
                         "reached_threshold": rk.get("reached_threshold")})
        print(f"case {ci + 1}/{len(cases)} {case.demo.demo_id} -> {case.new.demo_id} "
              f"{case.label}: {time.perf_counter() - t0:.1f} s", flush=True)
    return rows, info


def failure_table(r: dict[str, Any]) -> list[str]:
    """Failed trials of each pipeline arm by ``failure@phase``, and what simulate_rank chose."""
    arms = [a for a in r["arms"] if any("failure_phases" in x for x in r["rows"]
                                         if x["arm"] == a)]
    if not arms:
        return []
    counts = {a: {} for a in arms}
    for x in r["rows"]:
        if x["arm"] in counts:
            for k, v in x.get("failure_phases", {}).items():
                counts[x["arm"]][k] = counts[x["arm"]].get(k, 0) + v
    kinds = sorted({k for c in counts.values() for k in c},
                   key=lambda k: -sum(c.get(k, 0) for c in counts.values()))
    out = ["", "Failed trials by outcome (`failure@phase`):", "",
           "| arm | " + " | ".join(kinds) + " |", "|---" * (len(kinds) + 1) + "|"]
    for a in arms:
        out.append(f"| {a} | " + " | ".join(str(counts[a].get(k, 0)) for k in kinds) + " |")
    ranked = [x for x in r["rows"] if x.get("ranking")]
    if ranked:
        other = sum(1 for x in ranked if x["ranking"]["chosen"]
                    and not x["label"].startswith(x["ranking"]["chosen"]["demo_id"] + "->"))
        sims = sum(x["ranking"]["simulated"] for x in ranked)
        out += ["", f"simulate_rank: {len(ranked)} cases, {sims} grasps simulated for the "
                    f"ranking, the chosen grasp adapted from another demo than the case's in "
                    f"{other}; threshold reached in "
                    f"{sum(bool(x['ranking']['reached_threshold']) for x in ranked)}."]
    return out


def _c(d: dict[str, float | None]) -> str:
    p, s = d["pearson"], d["spearman"]
    return "n/a" if p is None or s is None else f"{p:+.2f} / {s:+.2f}"


def markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    lines = [
        "## simulation",
        "",
        f"`python bench/simulation.py {' '.join(r.get('argv', []))}` — {m['date']}, "
        f"{m['cpu']}, {m['cores']} cores, "
        f"load {m['loadavg'][0]:.1f}; protocol {r['sim_version']}, gripper {r['gripper']}, "
        f"{r['trials_per_grasp']} perturbed trials per grasp, seed {r['seed']}, collision "
        f"geometry {r.get('method', 'coacd')}"
        + (f", pipeline arms on every {r['case_step']}-th of {r['cases']['suite']} cases "
           f"({r['cases']['run']} run, {r['cases']['demo_no_config']} without a demo "
           f"configuration; no valid configuration counts as failed trials: "
           f"{r['cases']['no_config']})" if r.get("pipeline") else "") + ".",
        "",
        "| arm | grasps | trials (unstable) | success (pooled, Wilson 95 %) | mean per grasp | "
        "r(eps) P/S | r(robust eps) P/S | r(PFC) P/S | wall s/trial mean (p95) | "
        "CPU s/trial mean (p95) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for arm, s in r["arms"].items():
        if not s["grasps"]:
            lines.append(f"| {arm} | 0 | | | | | | | | |")
            continue
        lo, hi = s["interval"]
        lines.append(
            f"| {arm} | {s['grasps']} | {s['trials']} ({s['unstable_trials']}) | "
            f"{100 * s['pooled_rate']:.1f} % "
            f"[{100 * lo:.1f}, {100 * hi:.1f}] | {100 * s['mean_grasp_rate']:.1f} % | "
            f"{_c(s['corr_epsilon'])} | {_c(s['corr_robust_epsilon'])} | {_c(s['corr_pfc'])} | "
            f"{s['seconds_per_trial_mean']:.3f} ({s['seconds_per_trial_p95']:.3f}) | "
            f"{s['cpu_seconds_per_trial_mean']:.3f} ({s['cpu_seconds_per_trial_p95']:.3f}) |")
    for arm, why in r["not_run"].items():
        lines.append(f"| {arm} | not run: {why} | | | | | | | | |")
    if r["pool_16_trials"]:
        p = r["pool_16_trials"]
        lines += ["", f"16 trials of one grasp ({p['object']}) on {p['workers']} worker "
                      f"processes (a warm pool): {p['wall_s']:.2f} s wall."]
    lines += ["", "| object | vertices | parts | decomposition | demo grasps (no pose) | "
                  "antipodal pairs (kept) | solver failures |", "|---|---|---|---|---|---|---|"]
    for name, o in r["objects"].items():
        lines.append(f"| {name} | {o['vertices']} | {o['parts']} | {o['decomposition']} "
                     f"({o['decomposition_reason']}, {o['decomposition_s']:.1f} s) | "
                     f"{o['demo_grasps']} ({o['demo_no_pose']}) | "
                     f"{o['antipodal_pairs']} ({o['antipodal_kept']}) | "
                     f"{', '.join(f'{k} {v}' for k, v in sorted(o['solve_failures'].items()))} |")
    lines += failure_table(r)
    lines += ["", f"Total wall time {r['wall_s']:.0f} s."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
