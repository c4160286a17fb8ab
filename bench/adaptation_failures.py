"""Why real-mesh adaptation cases fail: one line per case and epsilon target (issue 17).

Runs the real-mesh cases of ``bench/adaptation.py --quick`` (the same suite, scored by the
independent part labels of :mod:`bench.parts`) with the default method, fallback and shape
keeping on, and classifies each case that is not scored a success:

* ``eps`` -- no attempt passed the pipeline because no grasp reached the target
  (``epsilon_not_reached`` on every candidate tried, or no fallback has a grasp of the label);
* ``rejected`` -- the own demo's grasp reached the target but was rejected (``off_region``,
  ``drifted``) and no fallback was accepted;
* ``accepted_off_part`` -- the pipeline reported success but a contact is on another part by
  the labels; ``corr`` says whether the correspondence's transferred contact was already off
  its part, ``mask`` whether the part check's matching vertices contain the wrong part's
  vertex the contact ended on (a part-check miss) and what share of the right part they keep;
* ``fallback_off_part`` -- as above, on a fallback demo's grasp.

For every contact of the own demo's attempt it also prints the demo part, the part the
transferred (``init``) and final contact are on, and the share of the new mesh's vertices of
the demo part that the part check (:func:`graspcore.parts.part_mask`) lets the contact use.

    python bench/adaptation_failures.py --targets 0.01,0.03,0.06 [--out bench/out/failures.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from bench.adaptation import MESHES, Case, Demo, build_cases, real_demos, rule_parts  # noqa: E402
from graspcore.parts import part_mask, profile_of  # noqa: E402
from graspcore.pipeline import AdaptParams, Candidate, adapt  # noqa: E402


def parts_of(new: Demo, g) -> list[str]:
    """Part names of the final contacts, as bench/adaptation.py scores them (the rules at the
    contacts' positions)."""
    return list(rule_parts(new.part_rules, g.positions))


def init_parts_of(new: Demo, g) -> list[str]:
    init = np.asarray(g.initial_vertices)
    pos = np.where(init[:, None] >= 0, new.mesh.vertices[np.maximum(init, 0)], g.positions)
    return list(rule_parts(new.part_rules, pos))


def diagnose(case: Case, params: AdaptParams, k: int, new_features) -> dict:
    cands = [case.demo] + case.fallbacks[: k - 1]
    candidates = [Candidate(d.demo_id, d.mesh, d.grasps, features=d.features,
                            vertex_parts=d.parts, part_names=d.part_names) for d in cands]
    res = adapt(case.new.mesh, candidates, replace(params, label=case.label, k=k),
                new_features=new_features)
    by_id = {d.demo_id: d for d in cands}
    row: dict = {"demo": case.demo.demo_id, "new": case.new.demo_id, "label": case.label,
                 "pipeline_success": bool(res.success), "chosen": res.demo_id,
                 "attempts": [(str(a.demo_id), a.reason, round(a.final_epsilon, 4))
                              for a in res.attempts]}
    # the own demo's attempt, contact by contact
    own = next(a for a in res.attempts if str(a.demo_id) == case.demo.demo_id)
    dg = next(g for g in case.demo.grasps if g.label == case.label)
    want_names = list(rule_parts(case.demo.part_rules, dg.positions))
    g = own.grasp
    contacts = []
    if g is not None:
        got, got0 = parts_of(case.new, g), init_parts_of(case.new, g)
        desc = profile_of(case.demo.mesh).descriptor(dg.positions)
        mask = part_mask(profile_of(case.new.mesh), case.new.mesh.vertices, desc)
        for i in range(len(want_names)):
            target_part = (case.new.part_names.index(want_names[i])
                           if want_names[i] in case.new.part_names else -1)
            on_part = case.new.parts == target_part
            keep = float(mask[i][on_part].mean()) if on_part.any() else float("nan")
            wrong = float(mask[i][~on_part].mean()) if (~on_part).any() else float("nan")
            contacts.append({"want": want_names[i], "init": got0[i], "final": got[i],
                             "mask_keeps_part": round(keep, 3),
                             "mask_keeps_other": round(wrong, 3),
                             "in_region": bool(g.in_region[i]) if g.in_region else None})
        row["own"] = {"reason": own.reason, "initial_epsilon": round(own.initial_epsilon, 4),
                      "final_epsilon": round(own.final_epsilon, 4), "rounds": own.rounds,
                      "stop": g.stop_reason, "max_drift": round(g.max_drift, 3),
                      "contacts": contacts}
    # scoring of the reported grasp, as bench/adaptation.py does
    ok, off = False, None
    if res.grasp is not None:
        d = by_id[str(res.demo_id)]
        dgc = next(x for x in d.grasps if x.label == res.grasp.label)
        wn = list(rule_parts(d.part_rules, dgc.positions))
        gn = parts_of(case.new, res.grasp)
        off = [i for i in range(len(wn)) if wn[i] != gn[i]]
        ok = res.grasp.final_epsilon > params.epsilon and not off
        row["reported"] = {"demo": str(res.demo_id), "want": wn, "got": gn,
                           "epsilon": round(res.grasp.final_epsilon, 4)}
    row["success"] = bool(ok)
    if ok:
        row["class"] = "success"
    elif res.success:
        fb = str(res.demo_id) != case.demo.demo_id
        row["class"] = "fallback_off_part" if fb else "accepted_off_part"
    elif all(a.reason.startswith("epsilon_not_reached") or a.reason == "no_matching_grasp"
             for a in res.attempts):
        row["class"] = "eps"
    else:
        row["class"] = "rejected"
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--targets", default="0.01,0.03,0.06")
    ap.add_argument("--k", type=int, default=3)
    ap.add_argument("--meshes", type=Path, default=MESHES)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "failures.json")
    ap.add_argument("--moves", default=None, help="override AdaptParams.moves")
    ap.add_argument("--search", default=None, help="override AdaptParams.search")
    ap.add_argument("--expansions", type=int, default=None,
                    help="override AdaptParams.expansions")
    ap.add_argument("--region-margin", type=float, default=None,
                    help="override AdaptParams.region_margin")
    ap.add_argument("--drift-limit", type=float, default=None,
                    help="override AdaptParams.drift_limit")
    ap.add_argument("--spectral", action="store_true",
                    help="turn on CorrespondenceParams.spectral")
    args = ap.parse_args()
    from graspcore.correspondence import CorrespondenceParams
    from graspcore.features import compute_features

    base = AdaptParams()
    if args.moves:
        base = replace(base, moves=args.moves)
    if args.search:
        base = replace(base, search=args.search)
    if args.expansions is not None:
        base = replace(base, expansions=args.expansions)
    if args.region_margin is not None:
        base = replace(base, region_margin=args.region_margin)
    if args.drift_limit is not None:
        base = replace(base, drift_limit=args.drift_limit)
    if args.spectral:
        base = replace(base, correspondence=CorrespondenceParams(spectral=True))
    info = machine_info()
    print(f"machine: {info['cpu']} x{info['cores']}, load "
          f"{tuple(round(x, 2) for x in info['loadavg'])}")
    real = real_demos(args.meshes)
    cases = build_cases({}, real, quick=True)
    demos = {d.demo_id: d for ds in real.values() for d in ds}
    feats = {}
    for d in demos.values():
        feats[d.demo_id] = compute_features(d.mesh, base.new_samples, seed=base.seed)
        contacts = np.concatenate([g.positions for g in d.grasps])
        d.features = compute_features(d.mesh, base.demo_samples, seed=base.seed,
                                      include_vertices=np.unique(
                                          d.mesh.nearest_vertices(contacts)))
    out = {"machine": info, "targets": {}}
    for t in [float(x) for x in args.targets.split(",")]:
        rows = [diagnose(c, replace(base, epsilon=t), args.k, feats[c.new.demo_id])
                for c in cases]
        out["targets"][f"{t:g}"] = rows
        counts: dict[str, int] = {}
        for r in rows:
            counts[r["class"]] = counts.get(r["class"], 0) + 1
        print(f"\n## target {t:g}: {sum(r['success'] for r in rows)}/{len(rows)} succeed; "
              + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
        for r in rows:
            if r["success"]:
                continue
            own = r.get("own", {})
            cs = "; ".join(f"{c['want']}->{c['init']}->{c['final']} keep {c['mask_keeps_part']}"
                           f"/other {c['mask_keeps_other']}" for c in own.get("contacts", []))
            rep = r.get("reported")
            print(f"- {r['class']}: {r['demo']} -> {r['new']} `{r['label']}`: own "
                  f"{own.get('reason')} eps {own.get('initial_epsilon')}->"
                  f"{own.get('final_epsilon')} ({own.get('rounds')} rounds); [{cs}]"
                  + (f"; reported {rep['demo']} {rep['got']} (want {rep['want']}) eps "
                     f"{rep['epsilon']}" if rep else "")
                  + f"; attempts {r['attempts']}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1, default=float))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
