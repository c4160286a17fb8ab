"""The pipeline's attempts per success with the SH ranking and with the combined ranking (issue 20).

Every real mesh of ``../shared/meshes`` whose category the seed library has (19 meshes: the
distractors and the can are left out) is adapted against the seed library
(``seed_data/library``: 30 generated household demos with their grasps) exactly as
``graspdb adapt NEW --library seed_data/library`` does (:func:`service.cli._library.
library_candidates`, then :func:`graspcore.pipeline.adapt` with the default parameters, k = 5
candidates, fallback on), once with ``GRASPDB_RETRIEVAL=sh`` and once with ``combined``. The
pipeline's own success is counted (its epsilon target and checks), with the attempts it made
(one per candidate tried) and whether the demo it succeeded from is of the query's category.

    python bench/retrieval_attempts.py [--limit N] [--write-results]

Writes bench/out/retrieval_attempts.json and (with --write-results)
bench/results/retrieval_attempts.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402

MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", ROOT.parent / "shared" / "meshes"))
LIBRARY = ROOT / "seed_data" / "library"
MODES = ("sh", "combined")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=int, default=0, help="first N queries only (0: all)")
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--write-results", action="store_true")
    args = ap.parse_args()
    from graspcore.grippers.demo import grasps_on_mesh
    from graspcore.mesh_io import load_mesh
    from graspcore.pipeline import AdaptParams, adapt
    from service.cli._library import library_candidates

    info = machine_info()
    cats = {p.name for p in LIBRARY.iterdir() if p.is_dir()}
    queries = [(sub.name, f) for sub in sorted(p for p in MESHES.iterdir() if p.is_dir())
               if sub.name in cats for f in sorted(sub.glob("*.ply"))]
    if args.limit:
        queries = queries[: args.limit]
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        for cat, path in queries:
            target = load_mesh(path.read_bytes(), "ply")
            for mode in MODES:
                t = time.perf_counter()
                ranked = library_candidates(
                    LIBRARY, target, k=args.k, demo_samples=AdaptParams().demo_samples,
                    cache_dir=Path(cache), mode=mode,
                    read_mesh=lambda p: load_mesh(p.read_bytes(), p.suffix[1:]),
                    read_grasps=lambda p, m: grasps_on_mesh(json.loads(p.read_text()), m,
                                                            where=p.name))
                res = adapt(target, ranked.candidates, AdaptParams(k=args.k))
                demo = str(res.demo_id) if res.demo_id is not None else None
                rows.append({"query": f"{cat}/{path.name}", "category": cat, "mode": mode,
                             "success": bool(res.success), "attempts": len(res.attempts),
                             "first": ranked.candidates[0].demo_id,
                             "first_same_category": ranked.candidates[0].demo_id.split("/")[0]
                             == cat,
                             "demo": demo,
                             "demo_same_category": demo is not None and demo.split("/")[0] == cat,
                             "candidates_tried": len(dict.fromkeys(
                                 str(a.demo_id) for a in res.attempts)),
                             "seconds": time.perf_counter() - t})
                r = rows[-1]
                print(f"{r['query']:48s} {mode:8s} success {r['success']!s:5s} attempts "
                      f"{r['attempts']} first {r['first']} demo {demo} {r['seconds']:.1f}s",
                      flush=True)
    info["loadavg_end"] = list(os.getloadavg())
    summary = {}
    for mode in MODES:
        rs = [r for r in rows if r["mode"] == mode]
        ok = [r for r in rs if r["success"]]
        summary[mode] = {
            "queries": len(rs), "successes": len(ok),
            "attempts": sum(r["attempts"] for r in rs),
            "attempts_per_success": (sum(r["attempts"] for r in rs) / len(ok)) if ok else None,
            "attempts_mean_successful": (sum(r["attempts"] for r in ok) / len(ok)) if ok
            else None,
            "candidates_per_success": (sum(r["candidates_tried"] for r in rs) / len(ok)) if ok
            else None,
            "first_same_category": sum(r["first_same_category"] for r in rs),
            "success_same_category": sum(r["demo_same_category"] for r in ok)}
    out = {"machine": info, "k": args.k, "rows": rows, "summary": summary}
    (ROOT / "bench" / "out").mkdir(parents=True, exist_ok=True)
    (ROOT / "bench" / "out" / "retrieval_attempts.json").write_text(json.dumps(out, indent=2))
    cmd = "/work/venv/bin/python bench/retrieval_attempts.py" + (
        f" --limit {args.limit}" if args.limit else "") + " --write-results"
    md = ["## The pipeline's attempts per success: SH ranking vs combined "
          "(bench/retrieval_attempts.py)",
          "", f"Run {info['date_utc']}; {info['cpu']}, {info['cores']} cores shared (load "
          f"{info['loadavg_start']} at start, {info['loadavg_end']} at end); command `{cmd}`.",
          "", f"{len(queries)} real meshes of ../shared/meshes (categories the seed library has) "
          f"adapted against seed_data/library (30 generated household demos) as `graspdb adapt "
          f"NEW --library seed_data/library` does: default AdaptParams, k = {args.k}, fallback "
          "on. attempts per success = all attempts / successful adaptations.", "",
          "| ranking | successes | attempts | attempts per success | candidates tried per "
          "success | attempts of a successful adaptation (mean) | first candidate of the "
          "query's category | succeeded from a demo of the query's category |",
          "|---|---|---|---|---|---|---|---|"]
    for mode in MODES:
        s = summary[mode]
        aps = "-" if s["attempts_per_success"] is None else f"{s['attempts_per_success']:.2f}"
        ams = "-" if s["attempts_mean_successful"] is None else \
            f"{s['attempts_mean_successful']:.2f}"
        cps = "-" if s["candidates_per_success"] is None else \
            f"{s['candidates_per_success']:.2f}"
        md.append(f"| {mode} | {s['successes']}/{s['queries']} | {s['attempts']} | {aps} | "
                  f"{cps} | {ams} | {s['first_same_category']}/{s['queries']} | "
                  f"{s['success_same_category']}/{s['successes']} |")
    md += ["", "| query | ranking | success | attempts | candidates tried | first candidate | "
           "adapted from |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['query']} | {r['mode']} | {r['success']} | {r['attempts']} | "
                  f"{r['candidates_tried']} | "
                  f"{r['first']} | {r['demo'] or '-'} |")
    text = "\n".join(md) + "\n"
    print(text)
    if args.write_results:
        (ROOT / "bench" / "results" / "retrieval_attempts.md").write_text(text)


if __name__ == "__main__":
    main()
