"""Benchmark of physical validation: simulated success of parallel-jaw grasps in MuJoCo.

Issue #16 asks for five arms side by side; this skeleton runs those that need no pipeline
integration yet and says which it skips:

* (a) **demo**: each demo grasp on its own demo object. A demo grasp is a set of 3-4 point
  contacts (``graspcore.families.demo_grasps``, or height bands on the real meshes as in
  ``bench/adaptation.py``); a parallel jaw takes its most opposed contact pair.
* (d) **antipodal**: no demo. Dex-Net 1.0's planner: antipodal pairs sampled on the mesh (a
  surface point, the opposite surface along its inward normal, both normals inside the friction
  cone of the line between them, mu = 0.5, width within the stroke), kept when the soft-finger
  epsilon_L1 > 0.01, up to ``--per-object`` of them at random (seeded).
* (b) adapted, (c) transferred without hill climbing, (e) rigid demo pose: **not run yet**. They
  need the pipeline's gripper output (``graspcore.grippers.solve``, issue #15).

Contacts -> gripper pose (in this bench only, until ``graspcore.grippers.solve`` exists): the
closing axis through the pair, the origin at its midpoint, the width their distance; the
approach is searched about the closing axis in 30-degree steps starting from the direction
towards the centre of mass, keeping the first whose palm and open fingers
(``ParallelJawGripper.boxes``) hold no surface sample at the pre-grasp and along the approach.

Every grasp gets ``--trials`` perturbed trials (``graspcore.simulation.simulate_robust``) and the
analytic numbers: nominal soft-finger epsilon_L1, robust epsilon and PFC under the same draws.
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
from graspcore.grippers.frames import frame_from_axes, translate_along_approach  # noqa: E402
from graspcore.mesh import Mesh  # noqa: E402
from graspcore.mesh_io import load_mesh  # noqa: E402
from graspcore.quality import grasp_quality  # noqa: E402
from graspcore.simulation import (  # noqa: E402
    SIM_VERSION,
    DecompositionCache,
    jaw_contacts,
    object_model,
    simulate_robust,
    wilson_interval,
)

MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", ROOT.parent / "shared" / "meshes"))
STANDOFF = 0.06
TORSION_PATCH = 0.005


@dataclass
class JawGrasp:
    arm: str
    obj: str
    label: str
    pose: np.ndarray
    width: float
    pre_grasp: np.ndarray
    open_width: float


# -- contacts -> parallel-jaw pose (bench-only stand-in for graspcore.grippers.solve) ----------
def surface_samples(mesh: Mesh, n: int = 4000, seed: int = 0) -> np.ndarray:
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh.trimesh, n, seed=seed)
    return np.vstack([np.asarray(pts), mesh.vertices])


def jaw_from_pair(mesh: Mesh, samples: np.ndarray, p1: np.ndarray, p2: np.ndarray,
                  g: ParallelJawGripper) -> tuple[np.ndarray, float, np.ndarray, float] | None:
    """(pose, width, pre_grasp, open_width) closing on p1, p2 with a collision-free approach."""
    d = p2 - p1
    width = float(np.linalg.norm(d))
    if not (g.stroke_min + 0.002 <= width <= g.stroke_max - 0.004):
        return None
    x = d / width
    origin = 0.5 * (p1 + p2)
    z0 = mesh.center_of_mass - origin
    z0 -= (z0 @ x) * x
    if np.linalg.norm(z0) < 1e-6:
        z0 = np.array([0.0, 0.0, -1.0]) - x[2] * x
        if np.linalg.norm(z0) < 1e-6:
            z0 = np.cross(x, [1.0, 0.0, 0.0])
    z0 /= np.linalg.norm(z0)
    open_w = min(g.stroke_max, width + 0.02)
    for k in (0, 1, -1, 2, -2, 3, -3, 4, -4, 5, -5, 6):
        a = np.deg2rad(30.0 * k)
        z = np.cos(a) * z0 + np.sin(a) * np.cross(x, z0)
        pose = frame_from_axes(x, z, origin)
        clear = True
        for t in (0.0, 0.25, 0.5, 0.75, 1.0):
            at = translate_along_approach(pose, -STANDOFF * (1.0 - t))
            if any(b.contains(samples, margin=-0.001).any() for b in g.boxes(open_w, at)):
                clear = False
                break
        if clear:
            return pose, width, translate_along_approach(pose, -STANDOFF), open_w
    return None


def most_opposed_pair(p: np.ndarray, n: np.ndarray) -> tuple[int, int]:
    best, pair = np.inf, (0, 1)
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            d = p[j] - p[i]
            d = d / max(np.linalg.norm(d), 1e-12)
            s = n[i] @ d - n[j] @ d  # -2 when both normals lie on the line, facing out
            if s < best:
                best, pair = s, (i, j)
    return pair


def antipodal_pairs(mesh: Mesh, rng: np.random.Generator, n: int = 400, mu: float = 0.5
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Dex-Net 1.0 antipodal sampling: surface point, opposite point along -n, cone test."""
    import trimesh

    tm = mesh.trimesh
    pts, faces = trimesh.sample.sample_surface(tm, n, seed=int(rng.integers(1 << 31)))
    nrm = mesh.face_normals[faces]
    start = pts - 1e-5 * nrm
    loc, ray, tri = tm.ray.intersects_location(start, -nrm, multiple_hits=True)
    cos_cone = np.cos(np.arctan(mu))
    out = []
    for i in range(n):
        hits = np.flatnonzero(ray == i)
        if len(hits) == 0:
            continue
        s = (loc[hits] - pts[i]) @ (-nrm[i])
        ok = s > 1e-4
        if not ok.any():
            continue
        k = hits[ok][np.argmin(s[ok])]
        q, nq = loc[k], mesh.face_normals[tri[k]]
        d = (q - pts[i]) / np.linalg.norm(q - pts[i])
        if -nrm[i] @ d >= cos_cone and nq @ d >= cos_cone:
            out.append((pts[i], q))
    return out


def soft_epsilon(mesh: Mesh, pose: np.ndarray, open_w: float, mu: float = 0.75) -> float:
    hit = jaw_contacts(mesh, pose, open_w)
    if hit is None:
        return 0.0
    p, n = hit
    q = grasp_quality(p, n, mesh.center_of_mass, 1.0 / mesh.rho, friction=mu, linf=False,
                      contact_model="soft", torsion=2 / 3 * mu * TORSION_PATCH)
    return q.epsilon_l1


# -- objects ----------------------------------------------------------------------------------
def generated_objects(quick: bool) -> list[tuple[str, Mesh, list[Any]]]:
    from graspcore import families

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
    samples = surface_samples(mesh)
    out: list[JawGrasp] = []
    stats = {"demo_grasps": len(demo_grasps), "demo_no_pose": 0, "antipodal_pairs": 0,
             "antipodal_kept": 0}
    for dg in demo_grasps:
        gr = dg.with_mesh_normals(mesh)
        i, j = most_opposed_pair(gr.positions, gr.normals)
        jaw = jaw_from_pair(mesh, samples, gr.positions[i], gr.positions[j], g)
        if jaw is None:
            stats["demo_no_pose"] += 1
            continue
        out.append(JawGrasp("a_demo", name, gr.label, *jaw))
    pairs = antipodal_pairs(mesh, rng)
    stats["antipodal_pairs"] = len(pairs)
    order = rng.permutation(len(pairs))
    for k in order:
        if stats["antipodal_kept"] >= per_object:
            break
        jaw = jaw_from_pair(mesh, samples, *pairs[k], g)
        if jaw is None or soft_epsilon(mesh, jaw[0], jaw[3]) <= 0.01:
            continue
        stats["antipodal_kept"] += 1
        out.append(JawGrasp("d_antipodal", name, f"pair{k}", *jaw))
    return out, stats


# -- run --------------------------------------------------------------------------------------
def _warm(_: int) -> bool:
    import mujoco  # noqa: F401

    import graspcore.simulation  # noqa: F401

    return True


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
    spt = [r["seconds_per_trial"] for r in rows]
    cpt = [r["cpu_seconds_per_trial"] for r in rows]
    return {
        "grasps": len(rows), "trials": n, "successes": k,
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
    args = ap.parse_args()
    trials = args.trials or (4 if args.quick else 16)
    g = get_gripper(args.gripper)
    assert isinstance(g, ParallelJawGripper)
    cache = DecompositionCache(args.cache)
    rng = np.random.default_rng(args.seed)
    objects = generated_objects(args.quick) + (real_objects() if args.real else [])
    rows: list[dict[str, Any]] = []
    per_obj: dict[str, Any] = {}
    t_all = time.perf_counter()
    one_grasp: tuple[Any, JawGrasp] | None = None
    for name, mesh, demo_grasps in objects:
        t0 = time.perf_counter()
        obj = object_model(mesh, cache=cache)
        d = obj.decomposition
        grasps, stats = grasps_for(name, mesh, demo_grasps, g, args.per_object, rng)
        per_obj[name] = {**stats, "parts": d.n_parts, "decomposition": d.method,
                         "decomposition_reason": d.reason, "decomposition_s": d.seconds,
                         "from_cache": d.from_cache, "notes": list(obj.notes),
                         "vertices": mesh.n_vertices}
        for jg in grasps:
            r = simulate_robust(obj, g, jg.pose, jg.width, mesh=mesh, pre_grasp=jg.pre_grasp,
                                open_width=jg.open_width, trials=trials, seed=args.seed)
            assert r.quality is not None
            rows.append({
                "arm": jg.arm, "object": name, "label": jg.label, "width": jg.width,
                "successes": r.successes, "n_trials": r.n_trials, "rate": r.rate,
                "interval": list(r.interval),
                "epsilon": soft_epsilon(mesh, jg.pose, jg.open_width),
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
            simulate_robust(obj, g, jg.pose, jg.width, pre_grasp=jg.pre_grasp,
                            open_width=jg.open_width, trials=16, seed=args.seed, executor=ex)
            pool = {"object": jg.obj, "trials": 16, "workers": 2,
                    "wall_s": time.perf_counter() - t0}
    arms = {arm: summarise([r for r in rows if r["arm"] == arm])
            for arm in ("a_demo", "d_antipodal")}
    result = {
        "machine": machine_info(), "sim_version": SIM_VERSION, "gripper": args.gripper,
        "trials_per_grasp": trials, "seed": args.seed, "quick": args.quick, "real": args.real,
        "arms": arms, "not_run": {
            "b_adapted": "needs the pipeline's gripper output (graspcore.grippers.solve, #15)",
            "c_transferred": "same", "e_rigid_demo_pose": "same"},
        "pool_16_trials": pool, "objects": per_obj, "rows": rows,
        "wall_s": time.perf_counter() - t_all,
    }
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "simulation.json").write_text(json.dumps(result, indent=1))
    print(markdown(result))


def _c(d: dict[str, float | None]) -> str:
    p, s = d["pearson"], d["spearman"]
    return "n/a" if p is None or s is None else f"{p:+.2f} / {s:+.2f}"


def markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    lines = [
        "## simulation",
        "",
        f"`python bench/simulation.py{' --quick' if r['quick'] else ''}"
        f"{' --real' if r['real'] else ''}` — {m['date']}, {m['cpu']}, {m['cores']} cores, "
        f"load {m['loadavg'][0]:.1f}; protocol {r['sim_version']}, gripper {r['gripper']}, "
        f"{r['trials_per_grasp']} perturbed trials per grasp, seed {r['seed']}.",
        "",
        "| arm | grasps | trials | success (pooled, Wilson 95 %) | mean per grasp | "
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
            f"| {arm} | {s['grasps']} | {s['trials']} | {100 * s['pooled_rate']:.1f} % "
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
                  "antipodal pairs (kept) |", "|---|---|---|---|---|---|"]
    for name, o in r["objects"].items():
        lines.append(f"| {name} | {o['vertices']} | {o['parts']} | {o['decomposition']} "
                     f"({o['decomposition_reason']}, {o['decomposition_s']:.1f} s) | "
                     f"{o['demo_grasps']} ({o['demo_no_pose']}) | "
                     f"{o['antipodal_pairs']} ({o['antipodal_kept']}) |")
    lines += ["", f"Total wall time {r['wall_s']:.0f} s."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
