"""Part fidelity on real meshes: how often transferred contacts land on the demonstrated part.

Truth: the independent part labels of ``bench/parts/rules.json`` (hand-set planes and cylinders
per mesh, :mod:`bench.parts`), never the pipeline's own regions. Cases: every ordered pair of
labelled meshes in one category of ``../shared/meshes`` and every demo grasp of the demo mesh:
the height-band grasps of ``bench/adaptation.py`` (rim / body / low, three contacts cast
horizontally) and one grasp per labelled part (the best of 300 seeded random vertex triples on
the part, e.g. a mug's handle, a bottle's cap, a goblet's stem). One demo per case (no
fallback); every demo grasp is attempted in one adaptation per (demo mesh, new mesh, row) and
each attempt is scored.

Rows (side by side, same cases): ``default+parts`` (the default method, the demo carrying its
part labels, so each contact's region is its part), ``default+parts+best_first`` (the same
with ``search="best_first"``), ``default`` (no part labels: geodesic patches), ``thesis``
(``method="thesis"``: no regions). Columns: contacts on the demonstrated part (final;
``initial``: the transferred contacts before the climb, where the pipeline kept a vertex of
the given mesh), cases with every contact on its part, success at epsilon > 0.01 with
every contact on its part, and ``succ&off`` (cases the pipeline reported successful with a
contact on another part).

    python -m bench.parts                 # the bench (writes bench/out/parts.json)
    python -m bench.parts --profile       # radius profile per labelled mesh (to set rules)
    python -m bench.parts --views DIR     # one PNG per mesh, vertices coloured by part
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from bench.parts import label_points, labels_for, part_grasps, rules  # noqa: E402
from graspcore.mesh_io import load_mesh  # noqa: E402
from graspcore.pipeline import AdaptParams, Candidate, adapt  # noqa: E402

MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", ROOT.parent / "shared" / "meshes"))


def load_labelled(meshes: Path) -> dict[str, list[dict]]:
    from bench.adaptation import band_grasps

    by_cat: dict[str, list[dict]] = {}
    for key in sorted(rules()):
        path = meshes / f"{key}.ply"
        if not path.exists():
            continue
        m = load_mesh(path.read_bytes(), "ply")
        lab = labels_for(key, m.vertices)
        assert lab is not None
        grasps = band_grasps(m) + part_grasps(m, lab)
        by_cat.setdefault(key.split("/")[0], []).append(
            {"key": key, "mesh": m, "labels": lab, "grasps": grasps})
    return by_cat


def profile(meshes: Path) -> None:
    for key, entry in sorted(rules().items()):
        path = meshes / f"{key}.ply"
        if not path.exists():
            continue
        v = load_mesh(path.read_bytes(), "ply").vertices
        r = np.linalg.norm(v[:, :2] - np.asarray(entry["axis"]), axis=1)
        lo, hi = v[:, 2].min(), v[:, 2].max()
        print(f"{key}: z {lo * 1e3:.1f} .. {hi * 1e3:.1f} mm, axis {entry['axis']}")
        cells = []
        for a in np.arange(0, 1, 0.05):
            b = (v[:, 2] >= lo + a * (hi - lo)) & (v[:, 2] < lo + (a + 0.05) * (hi - lo))
            cells.append(f"{lo * 1e3 + a * (hi - lo) * 1e3:.0f}mm:"
                         + (f"{np.median(r[b]) * 1e3:.0f}/{r[b].max() * 1e3:.0f}" if b.any()
                            else "-"))
        print("   median/max radius by height:", " ".join(cells))


def views(meshes: Path, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    colours = np.array(["#4363d8", "#e6194b", "#3cb44b", "#f58231", "#911eb4"])
    for items in load_labelled(meshes).values():
        for it in items:
            v, lab = it["mesh"].vertices, it["labels"]
            fig = plt.figure(figsize=(9, 4.5))
            for i, (el, az) in enumerate(((10, -90), (10, 0))):
                ax = fig.add_subplot(1, 2, i + 1, projection="3d")
                ax.scatter(v[:, 0], v[:, 1], v[:, 2], s=0.5, c=colours[lab.vertex_part % 5])
                ax.view_init(el, az)
                ax.set_box_aspect(np.ptp(v, axis=0))
                ax.set_axis_off()
            fig.suptitle(f"{it['key']}: " + ", ".join(
                f"{n} ({colours[k % 5]}, {int((lab.vertex_part == k).sum())} v)"
                for k, n in enumerate(lab.part_names)), fontsize=8)
            name = it["key"].replace("/", "__") + ".png"
            fig.savefig(out / name, dpi=90)
            plt.close(fig)
            print(f"wrote {out / name}")


ROWS = {
    "default+parts": (AdaptParams(), True),
    "default+parts+best_first": (AdaptParams(search="best_first"), True),
    "default+parts+margin": (AdaptParams(region_margin=0.5), True),
    "default": (AdaptParams(), False),
    "thesis": (AdaptParams(method="thesis"), False),
}


def run(by_cat: dict[str, list[dict]], rows: list[str], quick: bool) -> list[dict]:
    """One adaptation per (demo mesh, new mesh, row), every demo grasp attempted in it."""
    all_rules = rules()
    out = []
    for cat, items in by_cat.items():
        for i, demo in enumerate(items):
            for j, new in enumerate(items):
                if i == j or (quick and j != (i + 1) % len(items)):
                    continue
                dl = demo["labels"]
                for row in rows:
                    base, with_parts = ROWS[row]
                    cand = Candidate(demo["key"], demo["mesh"], demo["grasps"],
                                     vertex_parts=dl.vertex_part if with_parts else None,
                                     part_names=dl.part_names if with_parts else ())
                    t = time.perf_counter()
                    res = adapt(new["mesh"], [cand], replace(base, k=1, fallback=False))
                    sec = time.perf_counter() - t
                    by_label = {a.grasp_label: a for a in res.attempts}
                    for g in demo["grasps"]:
                        want = [dl.part_names[k]
                                for k in label_points(all_rules[demo["key"]], g.positions)[0]]
                        r = score(cat, demo, new, g.label, want, by_label.get(g.label), row,
                                  sec)
                        out.append(r)
                        print(f"{row:<14} {demo['key']:<34} -> {new['key']:<34} {g.label:<7} "
                              f"on part {r['on_part']:.2f} success {r['success']} "
                              f"eps {r['epsilon']:.3f} rounds {r['rounds']} {sec:.1f}s",
                              flush=True)
    return out


def score(cat, demo, new, label, want, attempt, row, sec) -> dict:
    """Scores one attempt (one demo grasp) against the new mesh's independent labels."""
    entry = rules()[new["key"]]
    names = new["labels"].part_names
    r = {"row": row, "category": cat, "demo": demo["key"], "new": new["key"], "label": label,
         "want": want, "pipeline_success": bool(attempt is not None
                                                and attempt.outcome == "success"),
         "seconds": sec}
    g = None if attempt is None else attempt.grasp
    if g is None:
        return {**r, "on_part": 0.0, "initial_on_part": 0.0, "all_on_part": False,
                "success": False, "epsilon": 0.0, "rounds": 0, "got": [], "succ_off": False}
    got = [names[k] for k in label_points(entry, g.positions)[0]]
    ok = np.array([a == b for a, b in zip(want, got, strict=True)])
    init_v = np.asarray(g.initial_vertices)
    init_pos = np.where(init_v[:, None] >= 0, new["mesh"].vertices[np.maximum(init_v, 0)],
                        g.positions)
    got0 = [names[k] for k in label_points(entry, init_pos)[0]]
    ok0 = np.array([a == b for a, b in zip(want, got0, strict=True)])
    return {**r, "got": got, "on_part": float(ok.mean()), "initial_on_part": float(ok0.mean()),
            "all_on_part": bool(ok.all()), "epsilon": float(g.final_epsilon),
            "rounds": int(g.rounds), "success": bool(g.final_epsilon > 0.01 and ok.all()),
            "succ_off": bool(r["pipeline_success"] and not ok.all()),
            "reason": attempt.reason}


def table(results: list[dict], rows: list[str]) -> str:
    lines = ["| row | category | cases | contacts on part | initial on part | all on part | "
             "success (eps>0.01, on part) | pipeline success | succ&off | rounds mean | s p50 |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    cats = sorted({r["category"] for r in results}) + ["all"]
    for row in rows:
        for cat in cats:
            rs = [r for r in results if r["row"] == row and (cat == "all" or r["category"] == cat)]
            if not rs:
                continue
            lines.append(
                f"| {row} | {cat} | {len(rs)} | {np.mean([r['on_part'] for r in rs]):.3f} | "
                f"{np.mean([r['initial_on_part'] for r in rs]):.3f} | "
                f"{np.mean([r['all_on_part'] for r in rs]):.2f} | "
                f"{np.mean([r['success'] for r in rs]):.2f} | "
                f"{np.mean([r['pipeline_success'] for r in rs]):.2f} | "
                f"{sum(r.get('succ_off', False) for r in rs)} | "
                f"{np.mean([r['rounds'] for r in rs]):.2f} | "
                f"{np.median([r['seconds'] for r in rs]):.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=Path, default=MESHES)
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--quick", action="store_true", help="one new mesh per demo mesh")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--views", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "parts.json")
    args = ap.parse_args(argv)
    if not args.meshes.is_dir():
        print(f"{args.meshes} absent", file=sys.stderr)
        return 2
    if args.profile:
        profile(args.meshes)
        return 0
    if args.views:
        views(args.meshes, args.views)
        return 0
    rows = args.rows.split(",")
    if any(r not in ROWS for r in rows):
        print(f"--rows: one of {', '.join(ROWS)}", file=sys.stderr)
        return 2
    info = {"machine": machine_info(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "command": "python -m bench.parts " + " ".join(argv or sys.argv[1:])}
    print(f"machine: {info['machine']}")
    by_cat = load_labelled(args.meshes)
    for items in by_cat.values():
        for it in items:
            counts = {n: int((it["labels"].vertex_part == k).sum())
                      for k, n in enumerate(it["labels"].part_names)}
            print(f"{it['key']}: parts {counts}, demo grasps "
                  f"{[g.label for g in it['grasps']]}")
    results = run(by_cat, rows, args.quick)
    t = table(results, rows)
    print("\n" + t)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({**info, "results": results, "table": t}, indent=1,
                                   default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
