"""``complete=none`` against ``complete=revolution`` through ``graspdb adapt --depth``.

One 640x480 depth image (60 degree field of view, camera 0.5 m away at 30 degrees elevation,
Gaussian noise 1 mm, seeded) of each seed-library ``<cat>_2007_01`` from each of
``--views`` viewpoints around it, adapted from ``<cat>_2007_00`` (``--demo-mesh``, ``-k 1``),
once per demo grasp label, with and without completion; the CLI's own code path (the one the
service's worker shares: ``service.jobs.uploads.reconstruct_upload``, ``annotate_result``).

Per row: success (the pipeline's verdict), the chosen grasp's farthest contact from the *true*
surface of the new mesh, from the nearest observed point (the result's own
``distance_to_observed``), and how many contacts the result flags as on inferred surface.

    python bench/complete_option.py [--categories bottle,mug,cup,glass] [--views 4]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # before bench/ (bench/service.py shadows the package)
from graspcore import pointcloud as pc  # noqa: E402
from graspcore.mesh_io import load_mesh  # noqa: E402
from service.cli import app  # noqa: E402

LIBRARY = ROOT / "seed_data" / "library"


def run(categories: list[str], n_views: int) -> list[dict]:
    runner = CliRunner()
    tmp = Path(tempfile.mkdtemp())
    cam = pc.BENCH_CAMERA
    intr = json.dumps({"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy})
    rows = []
    for cat in categories:
        demo, new = LIBRARY / cat / f"{cat}_2007_00", LIBRARY / cat / f"{cat}_2007_01.ply"
        mesh = load_mesh(new.read_bytes(), "ply")
        labels = [g.get("label") for g in
                  json.loads(demo.with_suffix(".grasp.json").read_text())]
        poses = pc.ring_poses(mesh.area_centroid, distance=0.5, n=8, elevation_deg=30.0)
        for label in labels:  # (a): the full mesh, the figure the views are measured against
            r = runner.invoke(app, ["adapt", str(new), "--demo-mesh", str(demo.with_suffix(
                ".ply")), "--grasp", str(demo.with_suffix(".grasp.json")), "-k", "1",
                "--label", label, "--json"])
            ok = r.exit_code == 0 and bool(json.loads(r.stdout)["success"])
            rows.append({"cat": cat, "label": label, "comp": "mesh", "ok": ok})
            print(rows[-1], flush=True)
        for v in np.linspace(0, 8, n_views, endpoint=False).astype(int):
            png = pc.encode_depth_png(pc.render_depth(mesh, cam, poses[v], noise=0.001,
                                                      seed=int(v)))
            (tmp / "v.png").write_bytes(png)
            for label in labels:
                for comp in ("none", "revolution"):
                    t = time.perf_counter()
                    r = runner.invoke(app, [
                        "adapt", "--depth", str(tmp / "v.png"), "--intrinsics", intr,
                        "--camera-pose", json.dumps(poses[v].tolist()),
                        "--demo-mesh", str(demo.with_suffix(".ply")),
                        "--grasp", str(demo.with_suffix(".grasp.json")), "-k", "1",
                        "--label", label, "--complete", comp, "--json"])
                    row: dict = {"cat": cat, "view": int(v), "label": label, "comp": comp}
                    if r.exit_code != 0:
                        rows.append({**row, "ok": False, "error": r.output[-200:]})
                        continue
                    out = json.loads(r.stdout)
                    row.update(ok=bool(out["success"]), s=time.perf_counter() - t)
                    if out["success"]:
                        cs = out["grasp"]["contacts"]
                        p = np.array([c["position"] for c in cs])
                        row.update(true_mm=1000 * float(mesh.closest_points(p).distance.max()),
                                   obs_mm=1000 * max(c["distance_to_observed"] for c in cs),
                                   inferred=out["completion"]["contacts_inferred"],
                                   n=len(cs))
                    else:
                        row["reasons"] = sorted({a["reason"] for a in out["attempts"]})
                    rows.append(row)
                    print(row, flush=True)
    return rows


def table(rows: list[dict]) -> str:
    out = ["| completion | cases | success | contacts to true surface max mm | to nearest "
           "observed point max mm | grasps with inferred contacts | contacts flagged inferred "
           "| wall s p50 |", "|---|---|---|---|---|---|---|---|"]
    full = [r for r in rows if r["comp"] == "mesh"]
    full_rate = sum(r["ok"] for r in full) / max(len(full), 1)
    out[0] = out[0].replace("| success |", "| success | vs full mesh |")
    out[1] += "---|"
    out.insert(2, f"| full mesh (a) | {len(full)} | {full_rate:.3f} ({sum(r['ok'] for r in full)})"
               " | 100 % | - | - | - | - | - |")
    for comp in ("none", "revolution"):
        rs = [r for r in rows if r["comp"] == comp]
        ok = [r for r in rs if r["ok"]]

        def mx(key: str, ok: list[dict] = ok) -> str:
            return f"{max(r[key] for r in ok):.2f}" if ok else "-"

        out.append(f"| {comp} | {len(rs)} | {len(ok) / len(rs):.3f} ({len(ok)}) | "
                   f"{100 * len(ok) / len(rs) / max(full_rate, 1e-9):.0f} % | "
                   f"{mx('true_mm')} | {mx('obs_mm')} | {sum(r['inferred'] > 0 for r in ok)} | "
                   f"{sum(r['inferred'] for r in ok)}/{sum(r['n'] for r in ok)} | "
                   f"{np.median([r['s'] for r in rs if 's' in r]):.2f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--categories", default="bottle,mug,cup,glass")
    ap.add_argument("--views", type=int, default=4)
    args = ap.parse_args()
    rows = run(args.categories.split(","), args.views)
    print(table(rows))
    for cat in args.categories.split(","):
        for comp in ("mesh", "none", "revolution"):
            rs = [r for r in rows if r["cat"] == cat and r["comp"] == comp]
            print(f"{cat} {comp}: {sum(r['ok'] for r in rs)}/{len(rs)}")


if __name__ == "__main__":
    main()
