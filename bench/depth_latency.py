"""One 640 x 480 depth image, end to end through the service's worker tasks (issue 18).

The CPU work of one ``POST /adapt`` job with a single depth image, in one process: the upload's
validation at submission (``compute.mesh_facts``), the retrieval query (``compute.
query_descriptor``: reconstruction, descriptor, retrieval features) and the adaptation
(``compute.adapt`` against the stored mug demo, k = 1), from the stored bundle's bytes (PNG
decoding, back-projection, normals, screened Poisson, pipeline with the observed-surface
restriction). Side by side in one run, by default (``--arms upright``), at the service's
Poisson depth with one reconstruction per job:

* ``as_is``: ``upright="as_is"`` (the camera pose stands the cloud upright);
* ``auto_thorough``: ``upright="auto"`` (the service's default) with the previous alignment
  (:data:`graspcore.alignment.THOROUGH`: 20 ICP iterations on all refinement samples);
* ``auto``: ``upright="auto"`` as it is now (coarse-to-fine ICP).

``--arms reconstruction`` gives the previous step's arms (with ``--upright``):

* ``before``: as the service ran before this change: every task reconstructs the cloud itself
  (no cache, no hand-over from the query to the adaptation), Poisson depth 8.
* ``once_d8``: the reconstruction once per job (cache + hand-over), depth 8.
* ``once``: once per job at the service's depth (:data:`service.jobs.uploads.POISSON_DEPTH`).

Each viewpoint of the bench camera (0.5 m, 30 degrees up, 640 x 480, 60 degrees, 1 mm noise) of
the library's new mug is one job. Wall and CPU seconds (the machine is shared: CPU time is the
steadier figure); writes ``bench/out/depth_latency.json``.

    python bench/depth_latency.py --views 8
    python bench/depth_latency.py --views 4 --arms reconstruction --upright as_is
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from graspcore import pointcloud as pc  # noqa: E402
from graspcore.alignment import THOROUGH, AlignParams  # noqa: E402
from graspcore.constants import LIMITS  # noqa: E402
from graspcore.mesh_io import load_mesh  # noqa: E402
from graspcore.pipeline import AdaptParams  # noqa: E402
from service.catalog.records import StoredCandidate, StoredDemo, StoredGrasp  # noqa: E402
from service.jobs import compute, uploads  # noqa: E402
from service.jobs.requests import AdaptRequest  # noqa: E402

LIBRARY = ROOT / "seed_data" / "library" / "mug"


def _bundle(mesh: Any, pose: np.ndarray, seed: int) -> bytes:
    depth = pc.render_depth(mesh, pc.BENCH_CAMERA, pose, noise=0.001, seed=seed)
    cam = pc.BENCH_CAMERA
    return uploads.CloudUpload(
        kind="depth", files=((pc.encode_depth_png(depth), "png"),),
        intrinsics=(cam.fx, cam.fy, cam.cx, cam.cy),
        poses=(tuple(tuple(float(x) for x in row) for row in pose),)).to_bytes()


UPRIGHT: Literal["auto", "as_is"] = "auto"
"""The adaptation's ``upright`` (``--upright``; the service's default is ``auto``) for the
``before`` / ``once_d8`` / ``once`` arms."""


@dataclass(frozen=True)
class ThoroughRequest(AdaptRequest):
    """The request with the previous, slower ``upright="auto"`` alignment
    (:data:`graspcore.alignment.THOROUGH`): the baseline of the ``auto_thorough`` arm."""

    def params(self, **kw: Any) -> AdaptParams:
        return replace(super().params(**kw), alignment=AlignParams(seed=self.seed, **THOROUGH))


def job(bundle: bytes, demo: StoredCandidate, *, once: bool, depth: int,
        upright: str | None = None, thorough: bool = False) -> dict[str, Any]:
    """One job's worker tasks; returns seconds, CPU seconds and the outcome."""
    uploads.POISSON_DEPTH = depth
    uploads.clear_reconstruction_cache()
    n0 = uploads.reconstructions_run
    t, c = time.perf_counter(), time.process_time()
    compute.mesh_facts(data=bundle, fmt=uploads.CLOUD_FORMAT, limits=LIMITS)
    if not once:
        uploads.clear_reconstruction_cache()
    q = compute.query_descriptor(data=bundle, fmt=uploads.CLOUD_FORMAT, limits=LIMITS)
    if not once:
        uploads.clear_reconstruction_cache()
    request = (ThoroughRequest if thorough else AdaptRequest)(k=1, upright=upright or UPRIGHT)
    out = compute.adapt(data=bundle, fmt=uploads.CLOUD_FORMAT, candidates=[demo],
                        request=request, limits=LIMITS,
                        demo_samples=60,
                        cleaned=(q.vertices, q.faces) if once else None,
                        reconstructed=q.reconstructed if once else None)
    return {"seconds": time.perf_counter() - t, "cpu_seconds": time.process_time() - c,
            "reconstructions": uploads.reconstructions_run - n0,
            "vertices": out.result["reconstruction"]["vertices"],
            "success": bool(out.success), "grasp": out.result["grasp"] is not None,
            "align_seconds": (out.result.get("seconds") or {}).get("upright", 0.0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--upright", choices=("auto", "as_is"), default="auto",
                    help="the adaptation's upright (the service's default: auto)")
    ap.add_argument("--arms", choices=("reconstruction", "upright"), default="upright",
                    help="upright (default): as_is, auto with the previous alignment and "
                    "auto, at the service's depth, once per job; reconstruction: the "
                    "previous step's before / once_d8 / once arms with --upright")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "depth_latency.json")
    args = ap.parse_args(argv)
    global UPRIGHT
    UPRIGHT = "as_is" if args.upright == "as_is" else "auto"
    info = machine_info()
    print(f"machine: {info['cpu']} x{info['cores']}, load "
          f"{tuple(round(x, 2) for x in info['loadavg'])}")
    name = "mug_2007_00"
    grasps = json.loads((LIBRARY / f"{name}.grasp.json").read_text())
    demo = StoredCandidate(StoredDemo(
        demo_id=1, name=name, category="mug", content_hash="demo",
        mesh=(LIBRARY / f"{name}.ply").read_bytes(), mesh_format="ply",
        grasps=tuple(StoredGrasp(g.get("label", ""), tuple(g["contacts"])) for g in grasps)),
        0.0)
    new = load_mesh((LIBRARY / "mug_2007_01.ply").read_bytes(), "ply")
    poses = pc.ring_poses(new.area_centroid, distance=0.5, n=8, elevation_deg=30.0)
    d = uploads.POISSON_DEPTH
    arms: dict[str, tuple[bool, int, str | None, bool]] = (
        {"before": (False, 8, None, False), "once_d8": (True, 8, None, False),
         "once": (True, d, None, False)} if args.arms == "reconstruction" else
        {"as_is": (True, d, "as_is", False), "auto_thorough": (True, d, "auto", True),
         "auto": (True, d, "auto", False)})
    rows: dict[str, list[dict[str, Any]]] = {a: [] for a in arms}
    for v in range(args.views):
        bundle = _bundle(new, poses[v % 8], seed=v)
        for arm, (once, depth, upright, thorough) in arms.items():  # interleaved: same load
            rows[arm].append(job(bundle, demo, once=once, depth=depth, upright=upright,
                                 thorough=thorough))
        print(f"  view {v}: " + ", ".join(f"{a} {r[-1]['seconds']:.2f} s" for a, r in
                                          rows.items()), flush=True)
    print("\n| arm | jobs | Poisson depth | reconstructions per job | vertices | success | "
          "grasp | s p50 | CPU s p50 | CPU s p95 | upright stage s p50 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    summary = {}
    for arm, rs in rows.items():
        s = {"jobs": len(rs), "depth": arms[arm][1],
             "reconstructions": float(np.mean([r["reconstructions"] for r in rs])),
             "vertices": float(np.mean([r["vertices"] for r in rs])),
             "success": float(np.mean([r["success"] for r in rs])),
             "grasp": float(np.mean([r["grasp"] for r in rs])),
             "seconds_p50": float(np.percentile([r["seconds"] for r in rs], 50)),
             "cpu_seconds_p50": float(np.percentile([r["cpu_seconds"] for r in rs], 50)),
             "cpu_seconds_p95": float(np.percentile([r["cpu_seconds"] for r in rs], 95)),
             "upright_seconds_p50": float(np.percentile([r["align_seconds"] for r in rs], 50))}
        summary[arm] = s
        print(f"| {arm} | {s['jobs']} | {s['depth']} | {s['reconstructions']:.1f} | "
              f"{s['vertices']:.0f} | {s['success']:.2f} | {s['grasp']:.2f} | "
              f"{s['seconds_p50']:.2f} | {s['cpu_seconds_p50']:.2f} | "
              f"{s['cpu_seconds_p95']:.2f} | {s['upright_seconds_p50']:.2f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine_info(), "summary": summary,
                                    "rows": rows}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
