"""Benchmark of grasp adaptation: success over (demo, new object) pairs, and end-to-end latency.

Suite (issue "adaptation", item 5):

* generated families (``graspcore.datasets.families``): per category, instance 0 is the
  demo (its ``demo_grasps``: rim, handle, body ... on named parts), instances 1..3 are the new
  objects, instances 4..5 are further demos for the fallback. Scored with part labels.
* real meshes (``../shared/meshes``, when present): ordered pairs within a category, only the
  meshes with independent part labels (``bench/parts/rules.json``: hand-set planes and
  cylinders per mesh, :mod:`bench.parts`; mugs, bottles, glasses, cups). Demo grasps: height
  bands (three contacts 120 degrees apart at 85 %, 50 % and 30 % of the height, cast
  horizontally onto the outer surface) and one grasp per labelled part (``part:handle``,
  ``part:cap`` ...: the best of 300 seeded vertex triples on the part), kept when force
  closure on the demo. Real meshes without labels (bowls, chess pieces) are left out.

A case succeeds when epsilon_L1 > 0.01 and every contact lies on the same part as its demo
contact (construction labels on generated objects, the independent labels on real ones: the
rules of ``bench/parts/rules.json`` evaluated at the demo's and the adapted contacts'
positions, compared by part name, as ``bench/parts`` scores them); the
height rule is no longer part of scoring (``max_height_error`` is still reported). Run with
fallback off/on and shape keeping off/on. Demos carry their part labels into the pipeline
(``Candidate.vertex_parts``), so each contact's demonstrated region is its part
(:mod:`graspcore.regions`); the new mesh's labels are used for scoring only.
The ``in region`` column is the share of cases the pipeline reported successful whose contacts
are all inside their region's correspondence image, the ``succ&out`` column counts cases the
pipeline reported successful with a contact on another part than its demo contact (``real
ok&off``: the real ones among them; until 2026-12-24 ``succ&out`` counted cases *scored*
successful with one, which cannot happen, so it was always 0). ``real (demo > target)``: real
success among the cases whose demonstrated grasp itself exceeds the target on its demo.

Targets (``--targets``, default 0.01,0.03,0.06) and methods (``--methods``, default
default,thesis): a second table runs the suite with fallback and shape keeping on at each
epsilon target and method, success meaning epsilon_L1 above the target with the same part and
height scoring, with the mean hill-climbing rounds; ``--method-cases N`` limits it to the first
N cases of each source (the thesis's MRF over all labels and its full neighbourhood are slow).

Latency: 50 stored demos (generated, features and descriptors cached as the service stores
them); for each ~20k-vertex new mesh the clock runs from the PLY bytes to the adapted grasp:
load_mesh -> compute_descriptor -> rank the 50 -> adapt (k = 5, fallback).

    python bench/adaptation.py            # full run, writes bench/out/adaptation.json
    python bench/adaptation.py --quick    # fewer cases, for a smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from graspcore.correspondence import CorrespondenceParams  # noqa: E402
from graspcore.grasp import Grasp  # noqa: E402
from graspcore.mesh import Mesh  # noqa: E402
from graspcore.mesh_io import export_mesh, load_mesh  # noqa: E402
from graspcore.pipeline import AdaptParams, Candidate, adapt  # noqa: E402
from graspcore.quality import evaluate_grasp  # noqa: E402

MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", ROOT.parent / "shared" / "meshes"))
HEIGHT_TOL = 0.15


def machine() -> dict:
    return machine_info()


@dataclass
class Demo:
    demo_id: str
    mesh: Mesh
    grasps: list[Grasp]
    category: str
    parts: np.ndarray | None = None  # (n,) part index of each vertex (generated only)
    part_names: tuple[str, ...] = ()
    features: Any = None
    descriptor: Any = None
    part_rules: dict | None = None  # real meshes: the bench/parts rules.json entry


@dataclass
class Case:
    category: str
    source: str  # "generated" | "real"
    demo: Demo
    new: Demo
    label: str
    fallbacks: list[Demo]


def heights(mesh: Mesh, p: np.ndarray) -> np.ndarray:
    lo, hi = mesh.bounds[0, 2], mesh.bounds[1, 2]
    return (np.asarray(p)[:, 2] - lo) / (hi - lo)


# -- suite ---------------------------------------------------------------------------------------
def generated_demos(per_category: int, seed: int = 7) -> dict[str, list[Demo]]:
    from graspcore.datasets import families

    out: dict[str, list[Demo]] = {}
    for cat in families.CATEGORIES:
        objs = families.family_instances(cat, per_category, seed=seed)
        out[cat] = [Demo(o.name, o.mesh(), list(families.demo_grasps(o)), cat,
                         np.asarray(o.vertex_part), tuple(o.part_names)) for o in objs]
    return out


def band_grasps(mesh: Mesh) -> list[Grasp]:
    """Heuristic demo grasps on a real mesh: 3 contacts cast onto the outer surface per band."""
    tm = mesh.trimesh
    lo, hi = mesh.bounds[0, 2], mesh.bounds[1, 2]
    c = mesh.center_of_mass
    out = []
    for label, frac in (("rim", 0.85), ("body", 0.5), ("low", 0.3)):
        z = lo + frac * (hi - lo)
        pts, nrm = [], []
        for a in np.radians([90, 210, 330]):  # x is where handles usually are: avoid it
            d = np.array([np.cos(a), np.sin(a), 0.0])
            o = np.array([c[0], c[1], z]) + 2 * mesh.rho * d
            loc, _, fi = tm.ray.intersects_location([o], [-d], multiple_hits=True)
            if len(loc) == 0:
                break
            k = int(np.argmin(np.linalg.norm(loc - o, axis=1)))
            pts.append(loc[k])
            nrm.append(mesh.face_normals[fi[k]])
        if len(pts) < 3:
            continue
        g = Grasp(np.array(pts), np.array(nrm), label)
        if evaluate_grasp(mesh, g.positions, g.normals, linf=False).epsilon_l1 > 0.01:
            out.append(g)
    return out


def real_demos(meshes: Path) -> dict[str, list[Demo]]:
    from bench.parts import labels_for, part_grasps, rules

    if not meshes.is_dir():
        print(f"{meshes} absent: real-mesh part of the suite skipped")
        return {}
    out: dict[str, list[Demo]] = {}
    for sub in sorted(meshes.iterdir()):
        if not sub.is_dir() or sub.name == "distractor":
            continue
        demos = []
        for f in sorted(sub.glob("*.ply")):
            m = load_mesh(f.read_bytes(), "ply")
            lab = labels_for(f"{sub.name}/{f.stem}", m.vertices)
            if lab is None:  # no independent part truth: not scored
                continue
            demos.append(Demo(f"{sub.name}/{f.stem}", m, band_grasps(m) + part_grasps(m, lab),
                              sub.name, lab.vertex_part, lab.part_names,
                              part_rules=rules()[f"{sub.name}/{f.stem}"]))
        if len(demos) >= 2:
            out[sub.name] = demos
    return out


def build_cases(gen: dict[str, list[Demo]], real: dict[str, list[Demo]], quick: bool) -> list[Case]:
    cases = []
    for cat, demos in gen.items():
        demo, news, extra = demos[0], demos[1:4], demos[4:]
        for new in news[: 1 if quick else 3]:
            for g in demo.grasps:
                cases.append(Case(cat, "generated", demo, new, g.label, extra))
    for cat, demos in real.items():
        for i, demo in enumerate(demos):
            for j, new in enumerate(demos):
                if i == j or (quick and j != (i + 1) % len(demos)):
                    continue
                others = [d for k, d in enumerate(demos) if k not in (i, j)]
                for g in demo.grasps:
                    cases.append(Case(cat, "real", demo, new, g.label, others))
    return cases


# -- scoring -------------------------------------------------------------------------------------
def parts_on_surface(mesh: Mesh, parts: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Part of surface points: that of the nearest corner of the face each point lies on.

    Not the nearest vertex in space: across a thin wall (a hat's crown, a cup's side) the
    nearest vertex of a coarse mesh can be on the other side, another part.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = mesh.faces[mesh.closest_points(p).face]
    corner = np.linalg.norm(mesh.vertices[tri] - p[:, None, :], axis=2).argmin(axis=1)
    return np.asarray(parts)[tri[np.arange(len(tri)), corner]]


def rule_parts(entry: dict, points: np.ndarray) -> np.ndarray:
    """Part names of points under a bench/parts rules.json entry."""
    from bench.parts import label_points

    idx, names = label_points(entry, points)
    return np.array(names, dtype=object)[idx]


def score(case: Case, result: Any, demos_by_id: dict[str, Demo],
          target: float = 0.01) -> dict[str, Any]:
    row: dict[str, Any] = {"category": case.category, "source": case.source,
                           "demo": case.demo.demo_id, "new": case.new.demo_id,
                           "label": case.label, "pipeline_success": bool(result.success),
                           "attempts": len(result.attempts), "target": target}
    # the demonstrated grasp's own quality on its demo (a target above it asks the climb for a
    # better grasp than the demonstration)
    own = next((x for x in case.demo.grasps if x.label == case.label), None)
    if own is not None:
        row["demo_epsilon"] = evaluate_grasp(case.demo.mesh, own.positions, own.normals,
                                             linf=False).epsilon_l1
    g = result.grasp
    if g is None:
        return {**row, "success": False, "epsilon": 0.0}
    demo = demos_by_id[str(result.demo_id)]
    dg = next(x for x in demo.grasps if x.label == g.label)
    eps_demo = evaluate_grasp(demo.mesh, dg.positions, dg.normals, linf=False).epsilon_l1
    dh = np.abs(heights(case.new.mesh, g.positions) - heights(demo.mesh, dg.positions))
    row.update(epsilon=g.final_epsilon, initial_epsilon=g.initial_epsilon,
               ratio=g.final_epsilon / eps_demo, rounds=g.rounds, evaluations=g.evaluations,
               max_height_error=float(dh.max()), max_drift=g.max_drift,
               chosen_demo=str(result.demo_id))
    ok = g.final_epsilon > target
    row["heights_within"] = bool((dh <= HEIGHT_TOL).all())  # reported, not scored
    row["in_region"] = bool(all(g.in_region)) if g.in_region else None
    if demo.part_rules is not None and case.new.part_rules is not None:
        # real meshes: the independent labels are rules on coordinates (bench/parts), applied
        # to the contacts' positions as bench/parts scores them (a low-poly mesh's nearest
        # vertex can lie across a part plane from the contact: the metaworld cup's wall
        # contacts are nearest to vertices of its lip ring)
        init = np.asarray(g.initial_vertices)
        init_pos = np.where(init[:, None] >= 0,
                            case.new.mesh.vertices[np.maximum(init, 0)], g.positions)
        want, got, got0 = (rule_parts(d.part_rules, x) for d, x in (
            (demo, dg.positions), (case.new, g.positions), (case.new, init_pos)))
    elif demo.parts is not None and case.new.parts is not None:
        want = demo.parts[demo.mesh.nearest_vertices(dg.positions)]
        # a contact at a vertex the pipeline added (refining a coarse mesh) lies on a face of
        # the given mesh: scored by that face
        on_face = parts_on_surface(case.new.mesh, case.new.parts, g.positions)
        got = np.where(g.vertices >= 0, case.new.parts[np.maximum(g.vertices, 0)], on_face)
        # an initial contact at an added vertex is scored like the final contact
        got0 = np.where(g.initial_vertices >= 0,
                        case.new.parts[np.maximum(g.initial_vertices, 0)], on_face)
        # parts are compared by name: two meshes may list their parts in different orders
        # (the parisian goblet's labels are bowl, foot; the other glasses' stem, foot, bowl)
        want, got, got0 = (np.array(d.part_names, dtype=object)[idx]
                           for d, idx in ((demo, want), (case.new, got), (case.new, got0)))
    else:  # every case of the suite has part labels now; a case without them cannot succeed
        want = None
    if want is not None:
        row.update(part_accuracy=float((want == got).mean()),
                   initial_part_accuracy=float((want == got0).mean()))
        row["off_part"] = not bool((want == got).all())
        ok = ok and not row["off_part"]
    else:
        ok = False
    row["success"] = ok
    return row


def run_suite(cases: list[Case], params: AdaptParams, new_features: dict[str, Any],
              demos_by_id: dict[str, Demo], k: int) -> list[dict[str, Any]]:
    rows = []
    for case in cases:
        cands = [case.demo] + (case.fallbacks[: k - 1] if params.fallback else [])
        candidates = [Candidate(d.demo_id, d.mesh, d.grasps, features=d.features,
                                vertex_parts=d.parts, part_names=d.part_names)
                      for d in cands]
        p = replace(params, label=case.label, k=k)
        res = adapt(case.new.mesh, candidates, p, new_features=new_features[case.new.demo_id])
        row = score(case, res, demos_by_id, params.epsilon)
        row["seconds"] = {
            "correspond": sum(a.seconds.get("correspond", 0.0) for a in res.attempts),
            "adapt": sum(a.seconds.get("adapt", 0.0) for a in res.attempts),
            "total": res.seconds["total"],
        }
        rows.append(row)
    return rows


def pct(x: list[float], q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r["success"] for r in rows]
    parts = [r["part_accuracy"] for r in rows if "part_accuracy" in r]
    parts0 = [r["initial_part_accuracy"] for r in rows if "initial_part_accuracy" in r]
    ratio = [r["ratio"] for r in rows if "ratio" in r]
    out = {
        "cases": len(rows),
        "success_rate": float(np.mean(ok)) if ok else float("nan"),
        "success_generated": float(np.mean([r["success"] for r in rows
                                            if r["source"] == "generated"] or [np.nan])),
        "success_real": float(np.mean([r["success"] for r in rows
                                       if r["source"] == "real"] or [np.nan])),
        "pipeline_success_rate": float(np.mean([r["pipeline_success"] for r in rows])),
        "part_accuracy": float(np.mean(parts)) if parts else float("nan"),
        "part_accuracy_real": float(np.mean([r["part_accuracy"] for r in rows
                                             if r["source"] == "real" and "part_accuracy" in r]
                                            or [np.nan])),
        "initial_part_accuracy": float(np.mean(parts0)) if parts0 else float("nan"),
        "eps_ratio_median": float(np.median(ratio)) if ratio else float("nan"),
        "rounds_mean": float(np.mean([r.get("rounds", 0) for r in rows])),
        "evaluations_mean": float(np.mean([r.get("evaluations", 0) for r in rows])),
        "attempts_mean": float(np.mean([r["attempts"] for r in rows])),
        "in_region": float(np.mean([r["in_region"] for r in rows if r["pipeline_success"]
                                    and r.get("in_region") is not None] or [np.nan])),
        # reported successful by the pipeline with a contact on another part (a case scored
        # successful never has one: ``success`` requires every contact on its part)
        "success_off_part": int(sum(bool(r["pipeline_success"] and r.get("off_part"))
                                    for r in rows)),
        "pipeline_off_part_real": int(sum(bool(r["pipeline_success"] and r.get("off_part"))
                                          for r in rows if r["source"] == "real")),
        # real cases whose demonstrated grasp itself exceeds the target (reported beside the
        # goal's figure, which counts every case)
        "real_demo_above": int(sum(r.get("demo_epsilon", 0.0) > r.get("target", 0.0)
                                   for r in rows if r["source"] == "real")),
        "success_real_demo_above": float(np.mean(
            [r["success"] for r in rows if r["source"] == "real"
             and r.get("demo_epsilon", 0.0) > r.get("target", 0.0)] or [np.nan])),
    }
    for stage in ("correspond", "adapt", "total"):
        xs = [r["seconds"][stage] for r in rows]
        out[f"{stage}_p50"], out[f"{stage}_p95"] = pct(xs, 50), pct(xs, 95)
    return out


# -- latency -------------------------------------------------------------------------------------
def latency(gen: dict[str, list[Demo]], n_new: int, params: AdaptParams) -> dict[str, Any]:
    from graspcore.datasets import families
    from graspcore.descriptor import compute_descriptor
    from graspcore.features import compute_features

    stored = [d for demos in gen.values() for d in demos]
    extra_seed = 11
    while len(stored) < 50:
        for cat in families.CATEGORIES:
            o = families.family_instances(cat, 1, seed=extra_seed)[0]
            stored.append(Demo(o.name, o.mesh(), list(families.demo_grasps(o)), cat))
        extra_seed += 1
    stored = [d for d in stored if d.grasps][:50]
    for d in stored:  # what the service caches when a demo is added
        if d.features is None:
            contacts = np.concatenate([g.positions for g in d.grasps])
            d.features = compute_features(d.mesh, params.demo_samples,
                                          include_vertices=np.unique(
                                              d.mesh.nearest_vertices(contacts)),
                                          seed=params.seed)
        if d.descriptor is None:
            d.descriptor = compute_descriptor(d.mesh)
    matrix = np.stack([d.descriptor.vector for d in stored]).astype(np.float32)
    rows = []
    cats = list(families.CATEGORIES)
    for i in range(n_new):
        cat = cats[i % len(cats)]
        obj = families.family_instances(cat, 1, seed=100 + i)[0]
        res = 1.0
        for _ in range(6):  # find a resolution giving ~20k vertices
            nv = len(families.generate(cat, params=obj.params, resolution=res).vertices)
            res *= np.sqrt(20000 / nv)
        obj = families.generate(cat, params=obj.params, resolution=res)
        data = export_mesh(obj.mesh(), "ply")
        t0 = time.perf_counter()
        mesh = load_mesh(data, "ply")
        t1 = time.perf_counter()
        desc = compute_descriptor(mesh)
        t2 = time.perf_counter()
        dist = np.linalg.norm(matrix - desc.vector[None], axis=1)
        order = np.argsort(dist)[: params.k]
        cands = [Candidate(stored[j].demo_id, stored[j].mesh, stored[j].grasps,
                           distance=float(dist[j]), features=stored[j].features) for j in order]
        t3 = time.perf_counter()
        result = adapt(mesh, cands, params)
        t4 = time.perf_counter()
        rows.append({"category": cat, "vertices": mesh.n_vertices, "load": t1 - t0,
                     "descriptor": t2 - t1, "rank": t3 - t2, "adapt": t4 - t3,
                     "new_features": result.seconds["new_features"],
                     "correspond": result.seconds["correspond"],
                     "hill_climb": result.seconds["adapt"], "total": t4 - t0,
                     "success": result.success,
                     "top_category": stored[order[0]].category})
    out: dict[str, Any] = {"n": len(rows), "stored_demos": len(stored),
                           "vertices_median": float(np.median([r["vertices"] for r in rows])),
                           "success_rate": float(np.mean([r["success"] for r in rows])),
                           "top1_same_category": float(np.mean(
                               [r["top_category"] == r["category"] for r in rows]))}
    for key in ("load", "descriptor", "rank", "new_features", "correspond", "hill_climb",
                "total"):
        xs = [r[key] for r in rows]
        out[f"{key}_p50"], out[f"{key}_p95"] = pct(xs, 50), pct(xs, 95)
    out["rows"] = rows
    return out


# -- methods and targets -------------------------------------------------------------------------
def variant(base: AdaptParams, name: str, target: float) -> AdaptParams:
    """``method[+pairs|+all][+tiebreak][+greedy|+best_first][+margin=M][+core=M][+spectral]``:
    a method, its neighbourhood, the shape tie-break, the search (``+greedy``: no best-first
    continuation, as before), the region margin or cores and the correspondence's spectral
    refinement."""
    method, *extra = name.split("+")
    p = replace(base, method=method, epsilon=target)
    for x in extra:
        if x in ("single", "pairs", "all"):
            p = replace(p, moves=x)
        elif x == "tiebreak":
            p = replace(p, shape_tie_break=True)
        elif x in ("greedy", "best_first"):
            p = replace(p, search=x)
        elif x.startswith("margin="):
            p = replace(p, region_margin=float(x.split("=", 1)[1]))
        elif x.startswith("core="):
            p = replace(p, core_margin=float(x.split("=", 1)[1]))
        elif x == "spectral":  # the correspondence's spectral refinement (graspcore.spectral)
            p = replace(p, correspondence=replace(p.correspondence or CorrespondenceParams(),
                                                  spectral=True))
        else:
            raise SystemExit(f"unknown method option {x!r} in {name!r}")
    return p


def method_table(args: Any, cases: list[Case], base: AdaptParams, new_features: dict[str, Any],
                 demos_by_id: dict[str, Demo]) -> dict[str, Any]:
    """Success and rounds at each epsilon target for each method (fallback and shape on)."""
    targets = [float(x) for x in args.targets.split(",") if x.strip()]
    methods = [x.strip() for x in args.methods.split(",") if x.strip()]
    if not targets or not methods:
        return {}
    chosen = cases
    if args.method_cases:
        by_source: dict[str, list[Case]] = {}
        for c in cases:
            by_source.setdefault(c.source, []).append(c)
        chosen = [c for cs in by_source.values() for c in cs[: args.method_cases]]
    out: dict[str, Any] = {}
    print(f"\nmethods x epsilon targets over {len(chosen)} cases (fallback on, shape on; "
          "success = epsilon above the target, every contact on its demo contact's part):")
    print("| method | target | success | gen | real | parts | parts real | pipeline ok | rounds | "
          "evals | in region | succ&out | real ok&off | real (demo > target) | total p50 | "
          "total p95 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for method in methods:
        for target in targets:
            t0 = time.perf_counter()
            rows = run_suite(chosen, variant(base, method, target), new_features, demos_by_id,
                             args.k)
            s = summarise(rows)
            out[f"{method}@{target:g}"] = {"summary": s, "rows": rows,
                                           "seconds": time.perf_counter() - t0}
            print(f"| {method} | {target:g} | {s['success_rate']:.3f} | "
                  f"{s['success_generated']:.3f} | {s['success_real']:.3f} | "
                  f"{s['part_accuracy']:.3f} | {s['part_accuracy_real']:.3f} | "
                  f"{s['pipeline_success_rate']:.3f} | {s['rounds_mean']:.2f} | "
                  f"{s['evaluations_mean']:.1f} | {s['in_region']:.3f} | "
                  f"{s['success_off_part']} | {s['pipeline_off_part_real']} | "
                  f"{s['success_real_demo_above']:.3f} of {s['real_demo_above']} | "
                  f"{s['total_p50']:.3f} | {s['total_p95']:.3f} |",
                  flush=True)
    return out


# -- main ----------------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--k", type=int, default=3)
    ap.add_argument("--latency-meshes", type=int, default=10)
    ap.add_argument("--meshes", type=Path, default=MESHES,
                    help="real meshes folder (default ../shared/meshes)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "adaptation.json")
    ap.add_argument("--family-seed", type=int, default=7,
                    help="seed of the generated family instances (7 = the suite; others: held out)")
    ap.add_argument("--targets", type=str, default="0.01,0.03,0.06",
                    help="comma-separated epsilon targets of the method table ('' skips it)")
    ap.add_argument("--methods", type=str, default="default,default+pairs+tiebreak,thesis",
                    help="comma-separated AdaptParams.method values of the method table, each "
                    "optionally with +single/+pairs/+all (moves), +tiebreak "
                    "(shape_tie_break), +greedy/+best_first (search), +margin=M "
                    "(region_margin), +core=M (core_margin) and +spectral "
                    "(CorrespondenceParams.spectral)")
    ap.add_argument("--method-cases", type=int, default=0,
                    help="method table: only the first N cases of each source (0 = all)")
    ap.add_argument("--no-configs", action="store_true",
                    help="skip the fallback/keep_shape table and the latency (method table only)")
    ap.add_argument("--snap-sweep", type=str, default="",
                    help="comma-separated snap radii: run only the defaults at each (no latency)")
    args = ap.parse_args()
    from graspcore.features import compute_features

    base = AdaptParams()
    info = machine()
    print(f"machine: {info['cpu']} x{info['cores']}, {info['platform']}, "
          f"load {tuple(round(x, 2) for x in info['loadavg'])}")
    t = time.perf_counter()
    gen = generated_demos(4 if args.quick else 6, seed=args.family_seed)
    real = real_demos(args.meshes)
    demos_by_id = {d.demo_id: d for ds in (*gen.values(), *real.values()) for d in ds}
    cases = build_cases(gen, real, args.quick)
    feat_seconds = {"demo": [], "new": []}
    new_features: dict[str, Any] = {}
    for d in demos_by_id.values():
        t0 = time.perf_counter()
        new_features[d.demo_id] = compute_features(d.mesh, base.new_samples, seed=base.seed)
        feat_seconds["new"].append(time.perf_counter() - t0)
        if d.grasps:
            t0 = time.perf_counter()
            contacts = np.concatenate([g.positions for g in d.grasps])
            d.features = compute_features(
                d.mesh, base.demo_samples, seed=base.seed,
                include_vertices=np.unique(d.mesh.nearest_vertices(contacts)))
            feat_seconds["demo"].append(time.perf_counter() - t0)
    cats = sorted({c.category for c in cases})
    pairs = len({(c.demo.demo_id, c.new.demo_id) for c in cases})
    print(f"suite: {len(cases)} cases ({pairs} (demo, new) pairs) over {len(cats)} categories "
          f"({', '.join(cats)}); setup {time.perf_counter() - t:.1f} s")

    configs = {}
    snap0, hlim0 = base.snap_radius, base.height_limit
    if args.no_configs:
        variants = []
    elif args.snap_sweep:
        variants = [(True, True, float(r), hlim0) for r in args.snap_sweep.split(",")]
    else:
        variants = [(f, k, snap0, hlim0) for f in (False, True) for k in (False, True)]
        variants += [(True, True, 0.0, hlim0), (True, True, snap0, None)]  # ablations
    for fallback, keep, snap, hlim in variants:
        name = (f"fallback={'on' if fallback else 'off'} keep_shape={'on' if keep else 'off'}"
                + ("" if snap == snap0 else f" snap={snap:g}" if snap else " snap=off")
                + ("" if hlim else " height_limit=off"))
        t0 = time.perf_counter()
        rows = run_suite(cases, replace(base, fallback=fallback, keep_shape=keep,
                                        snap_radius=snap, height_limit=hlim),
                         new_features, demos_by_id, args.k)
        configs[name] = {"summary": summarise(rows), "rows": rows,
                         "seconds": time.perf_counter() - t0}
        s = configs[name]["summary"]
        print(f"  {name}: success {s['success_rate']:.3f} ({time.perf_counter() - t0:.0f} s)")

    cols = [("success_rate", "success", ".3f"), ("success_generated", "gen", ".3f"),
            ("success_real", "real", ".3f"), ("pipeline_success_rate", "pipeline ok", ".3f"),
            ("part_accuracy", "parts", ".3f"), ("part_accuracy_real", "parts real", ".3f"),
            ("initial_part_accuracy", "parts@init", ".3f"),
            ("eps_ratio_median", "eps/eps_demo", ".2f"), ("rounds_mean", "rounds", ".2f"),
            ("evaluations_mean", "evals", ".1f"), ("attempts_mean", "attempts", ".2f"),
            ("in_region", "in region", ".3f"), ("success_off_part", "succ&out", "d"),
            ("correspond_p50", "corr p50", ".3f"), ("correspond_p95", "corr p95", ".3f"),
            ("adapt_p50", "climb p50", ".4f"), ("adapt_p95", "climb p95", ".4f"),
            ("total_p50", "total p50", ".3f"), ("total_p95", "total p95", ".3f")]
    print("\n| config | " + " | ".join(c[1] for c in cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, cfg in configs.items():
        s = cfg["summary"]
        print(f"| {name} | " + " | ".join(format(s[c[0]], c[2]) for c in cols) + " |")
    for kind, xs in feat_seconds.items():
        print(f"features ({kind} mesh): p50 {pct(xs, 50):.3f} s, p95 {pct(xs, 95):.3f} s "
              f"over {len(xs)} meshes")
    per_cat: dict[str, list[bool]] = {}
    if configs:
        best = configs.get("fallback=on keep_shape=on", next(iter(configs.values())))["rows"]
        for r in best:
            per_cat.setdefault(f"{r['source']}:{r['category']}", []).append(r["success"])
        print("per category (fallback on, keep_shape on): " + ", ".join(
            f"{k} {sum(v)}/{len(v)}" for k, v in sorted(per_cat.items())))
    methods = method_table(args, cases, base, new_features, demos_by_id)

    if args.snap_sweep or args.no_configs:
        lat: dict[str, Any] = {"skipped": "--snap-sweep or --no-configs"}
    elif gen:
        lat = latency(gen, 3 if args.quick else args.latency_meshes, replace(base, k=5))
    else:
        lat = {"skipped": "no generated demos"}
    if "skipped" in lat:
        print(f"latency: skipped ({lat['skipped']})")
    else:
        print(f"\nend to end, {lat['n']} new meshes of ~{lat['vertices_median']:.0f} vertices "
              f"against {lat['stored_demos']} stored demos (k = 5, fallback on):")
        print("| stage | p50 s | p95 s |\n|---|---|---|")
        for key in ("load", "descriptor", "rank", "new_features", "correspond", "hill_climb",
                    "total"):
            print(f"| {key} | {lat[f'{key}_p50']:.3f} | {lat[f'{key}_p95']:.3f} |")
        print(f"success {lat['success_rate']:.2f}; top-1 retrieved demo of the same category "
              f"{lat['top1_same_category']:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": info, "family_seed": args.family_seed,
                                    "cases": len(cases), "pairs": pairs,
                                    "categories": cats, "configs": configs,
                                    "methods": methods,
                                    "feature_seconds": feat_seconds, "latency": lat},
                                   indent=1, default=float))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
