"""Peak memory and seconds of each graspcore stage on the resource attacks of issue 14.

Run from the repository root:

    /work/venv/bin/python bench/budget.py [--fan 1000 6000 200000] [--ngon 1000000]
        [--limit-mb 2000] [--timeout 300] [--compare bench/out/budget-before.json]

Every measurement runs in its own child process under an address-space limit (``--limit-mb``,
RLIMIT_AS) and a wall-clock timeout, so a stage that runs away fails in its child, not the
machine. A child reports its peak RSS (``ru_maxrss``), the seconds of the stage and its outcome
(``ok``, a graspcore error reason, ``MemoryError`` or ``killed``). Stages: ``load``
(:func:`graspcore.mesh_io.load_mesh`), ``descriptor``, ``features`` (170 samples), ``adapt``
(:func:`graspcore.pipeline.adapt` from a cylinder demo with a 3-contact grasp). Prints a table,
writes bench/out/budget.json; with ``--compare`` the table shows that earlier run beside it
(``git stash`` the change, run, keep the JSON, restore, run again).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._machine import machine_info  # noqa: E402

CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
spec = json.loads(sys.argv[1])
from tests.reliability import attacks
from graspcore.errors import GraspError
out = {{"outcome": "ok"}}
try:
    kind, size = spec["case"], spec["size"]
    data, fmt = {{
        "fan": lambda: (attacks.fan_ply(size), "ply"),
        "disjoint": lambda: (attacks.disjoint_ply(size), "ply"),
        "ngon-obj": lambda: (attacks.ngon_obj(size), "obj"),
        "ngon-ply-ascii": lambda: (attacks.ngon_ply(size), "ply"),
        "ngon-ply-binary": lambda: (attacks.ngon_ply(size, binary=True), "ply"),
        "ngon-off": lambda: (attacks.ngon_off(size), "off"),
    }}[kind]()
    out["bytes"] = len(data)
    import numpy as np
    from graspcore.mesh_io import load_mesh
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    mesh = load_mesh(data, fmt)
    del data
    stage = spec["stage"]
    if stage == "descriptor":
        from graspcore.descriptor import compute_descriptor
        out["sample_step"] = getattr(compute_descriptor(mesh), "sample_step", 0.5)
    elif stage == "features":
        from graspcore.features import compute_features
        compute_features(mesh, min(170, mesh.n_vertices))
    elif stage == "adapt":
        import trimesh
        from graspcore.grasp import parse_grasp
        from graspcore.mesh_io import mesh_from_arrays
        from graspcore.pipeline import Candidate, adapt
        cyl = trimesh.creation.cylinder(radius=0.03, height=0.05, sections=24)
        cyl.apply_translation([0, 0, 0.025])
        demo = mesh_from_arrays(cyl.vertices, cyl.faces)
        g = parse_grasp({{"label": "pinch", "contacts": [
            {{"position": [0.03 * np.cos(a), 0.03 * np.sin(a), 0.025]}}
            for a in (0.0, 2.1, 4.2)]}})
        r = adapt(mesh, [Candidate(demo_id=1, mesh=demo, grasps=[g])])
        out["success"] = bool(r.success)
        out["refined_vertices"] = int(r.refined_vertices)
    out["seconds"] = time.perf_counter() - t0
    out["faces"] = mesh.n_faces
except GraspError as exc:
    out.update(outcome=exc.reason, detail=str(exc)[:200], seconds=time.perf_counter() - t0)
except MemoryError:
    out.update(outcome="MemoryError", seconds=time.perf_counter() - t0)
out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
out["base_rss_mb"] = base / 1024
print(json.dumps(out))
"""


def measure(case: str, size: int, stage: str, limit_mb: int, timeout: float) -> dict[str, Any]:
    """Run one stage on one attack in a child process under RLIMIT_AS = ``limit_mb``."""
    spec = json.dumps({"case": case, "size": size, "stage": stage})

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit_mb << 20, limit_mb << 20))
        os.nice(10)

    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", CHILD.format(root=str(ROOT)), spec],
                           capture_output=True, text=True, timeout=timeout, preexec_fn=cap,
                           env=dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1",
                                    OPENBLAS_NUM_THREADS="1"))
    except subprocess.TimeoutExpired:
        return {"outcome": f"timeout ({timeout:.0f} s)", "seconds": time.perf_counter() - t0}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        last = (p.stderr.strip().splitlines() or ["killed"])[-1][:160]
        return {"outcome": f"exit {p.returncode}: {last}", "seconds": time.perf_counter() - t0}
    return json.loads(lines[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fan", type=int, nargs="*", default=[1000, 6000, 200_000])
    ap.add_argument("--disjoint", type=int, nargs="*", default=[5000])
    ap.add_argument("--ngon", type=int, nargs="*", default=[1_000_000])
    ap.add_argument("--stages", nargs="*", default=["descriptor", "adapt"])
    ap.add_argument("--limit-mb", type=int, default=2000)
    ap.add_argument("--timeout", type=float, default=300)
    ap.add_argument("--compare", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "budget.json")
    args = ap.parse_args()
    jobs = [("fan", n, s) for n in args.fan for s in args.stages]
    jobs += [("disjoint", n, "features") for n in args.disjoint]
    jobs += [(k, n, "load") for n in args.ngon
             for k in ("ngon-obj", "ngon-ply-ascii", "ngon-ply-binary", "ngon-off")]
    rows = []
    for case, size, stage in jobs:
        r = measure(case, size, stage, args.limit_mb, args.timeout)
        r.update(case=case, size=size, stage=stage)
        print(f"[{time.strftime('%H:%M:%S')}] {case} {size} {stage}: {r.get('outcome')} "
              f"{r.get('peak_rss_mb', float('nan')):.0f} MB {r.get('seconds', 0):.1f} s",
              file=sys.stderr, flush=True)
        rows.append(r)
    res = {"machine": machine_info(limit_mb=args.limit_mb), "args": {
        k: str(v) for k, v in vars(args).items()}, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2))
    before = {}
    if args.compare is not None:
        before = {(r["case"], r["size"], r["stage"]): r
                  for r in json.loads(args.compare.read_text())["rows"]}
    m = res["machine"]
    print(f"{m['cpu']}, {m['cores']} cores, load {m['loadavg'][0]:.1f}, {m['date']}; "
          f"each child under RLIMIT_AS {args.limit_mb} MB")
    head = "| attack | stage | outcome | peak RSS MB | seconds |"
    if before:
        head = "| attack | stage | before: outcome | RSS MB | s | after: outcome | RSS MB | s |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))

    def cells(r: dict[str, Any]) -> str:
        rss = f"{r['peak_rss_mb']:.0f}" if "peak_rss_mb" in r else "–"
        return f"{r['outcome']} | {rss} | {r.get('seconds', 0):.1f}"

    for r in rows:
        key = (r["case"], r["size"], r["stage"])
        name = f"{r['case']} {r['size']:,}"
        mid = f"{cells(before[key])} | " if key in before else ("– | – | – | " if before else "")
        print(f"| {name} | {r['stage']} | {mid}{cells(r)} |")


if __name__ == "__main__":
    main()
