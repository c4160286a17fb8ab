"""The pipeline with and without the spectral refinement, side by side (issue 17).

For each seed-library category, the first demo (``<cat>_2007_00``) is adapted to the second member
(``<cat>_2007_01``) with its demo grasps, once with the default parameters and once with
``CorrespondenceParams(spectral=True)``, alternating arms ``--repeats`` times in one process
(the demo's eigenbasis is cached after the first spectral run, as in a service). Prints and writes
(``bench/out/spectral_pipeline.json``) per pair: success, the chosen grasp's final epsilon, the
largest distance between the two arms' contacts (in sqrt(area) of the new mesh) and the wall time
of ``adapt`` (median over repeats) and of its correspondence stage.

Run from the repository root, single-threaded BLAS (multithreaded OpenBLAS makes ``eigsh`` 5-10x
slower on a loaded 2-core machine):
OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 /work/venv/bin/python -m bench.spectral_pipeline
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from graspcore.correspondence import CorrespondenceParams
from graspcore.library import prepare_demo
from graspcore.pipeline import AdaptParams, Candidate, adapt

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402

CATEGORIES = ("mug", "cup", "glass", "bottle", "bowl", "coffee_pot", "chess_piece", "flask")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "bench" / "out" / "spectral_pipeline.json"))
    args = ap.parse_args(argv)
    lib = ROOT / "seed_data" / "library"
    arms = {"default": AdaptParams(),
            "spectral": AdaptParams(correspondence=CorrespondenceParams(spectral=True))}
    rows = []
    info = machine_info()
    print(f"machine: {info}")
    for cat in CATEGORIES:
        d_path, n_path = lib / cat / f"{cat}_2007_00.ply", lib / cat / f"{cat}_2007_01.ply"
        if not (d_path.exists() and n_path.exists()):
            continue
        demo = prepare_demo(d_path, d_path.with_name(d_path.stem + ".grasp.json"), cat)
        new = prepare_demo(n_path, n_path.with_name(n_path.stem + ".grasp.json"), cat,
                           features=False).mesh
        cand = [Candidate(cat, demo.mesh, demo.grasps, features=demo.features)]
        walls: dict[str, list[float]] = {a: [] for a in arms}
        corr: dict[str, list[float]] = {a: [] for a in arms}
        res = {}
        for _ in range(args.repeats):
            for arm, p in arms.items():
                t = time.perf_counter()
                r = adapt(new, cand, p)
                walls[arm].append(time.perf_counter() - t)
                corr[arm].append(r.seconds["correspond"])
                res[arm] = r
        a, b = res["default"], res["spectral"]
        gap = (float(np.max(np.linalg.norm(a.grasp.positions - b.grasp.positions, axis=1)))
               / new.scale if a.grasp is not None and b.grasp is not None
               and a.grasp.positions.shape == b.grasp.positions.shape else float("nan"))
        row = {"pair": f"{cat}_2007_00 -> {cat}_2007_01", "new_vertices": new.n_vertices,
               **{f"{k}_success": bool(res[k].success) for k in arms},
               **{f"{k}_epsilon": (float(res[k].grasp.final_epsilon) if res[k].grasp else 0.0)
                  for k in arms},
               **{f"{k}_label": (res[k].grasp.label if res[k].grasp else None) for k in arms},
               **{f"{k}_wall_s": statistics.median(walls[k]) for k in arms},
               **{f"{k}_correspond_s": statistics.median(corr[k]) for k in arms},
               "max_contact_gap": gap}
        rows.append(row)
        print(f"{row['pair']:<32} success {row['default_success']!s:5} / "
              f"{row['spectral_success']!s:5}  eps {row['default_epsilon']:.3f} / "
              f"{row['spectral_epsilon']:.3f}  gap {gap:.3f}  wall {row['default_wall_s']:.2f} / "
              f"{row['spectral_wall_s']:.2f} s  correspond {row['default_correspond_s']:.2f} / "
              f"{row['spectral_correspond_s']:.2f} s", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": info, "date": time.strftime("%Y-%m-%d %H:%M UTC",
                                                                      time.gmtime()),
                               "repeats": args.repeats, "rows": rows}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
