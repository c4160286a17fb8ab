"""CPU seconds of the parallel-jaw gripper step of ``bench/grippers_adapt.py``'s queries.

The wall clock of ``bench/grippers_adapt.py`` measures the machine's load as much as the code
when the machine is shared; this times the same work by ``time.process_time``. The pipeline
(``graspcore.pipeline.adapt``, k = 3, ``upright`` as is, the service's robust selection) runs
once per query on the same demos as that bench, and every ``solve`` call of its gripper step is
recorded; then the query-side solves (those with an approach hint: the demo-side ones are cached
per process in the service) are replayed ``--repeats`` times on a freshly loaded query mesh (so
the collider and the mesh's caches are rebuilt, as for a request), and the fastest repeat per
query is reported, with the configurations' fingerprint (pose, width, opening, robustness,
failure of every solve) so that two code versions can be compared for the same choices.

    python bench/grippers_step_cpu.py --repeats 5 --out bench/out/grippers_step_cpu.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402

LIBRARY = ROOT / "seed_data" / "library"


def _fingerprint(results: list) -> str:
    h = hashlib.sha256()
    for r in results:
        d = r.diagnostics
        h.update(repr((r.failure, r.detail, r.width, r.pre_grasp_width, r.epsilon, r.residual,
                       d.get("robustness"), d.get("approach_free"), d.get("strategy"),
                       d.get("approaches_tried"), d.get("candidates_scored"))).encode())
        h.update(np.ascontiguousarray(r.pose, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(r.contacts, dtype="<f8").tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--gripper", default="parallel_jaw")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "grippers_step_cpu.json")
    args = ap.parse_args()

    import graspcore.pipeline as pipeline
    from graspcore.grippers import get_gripper
    from graspcore.grippers.solve import solve
    from graspcore.library import prepare_demo, rank, read_mesh

    start = machine_info()
    meshes = sorted(LIBRARY.glob("*/*.ply"))
    demos = [m for m in meshes if (m.parent / (m.stem + ".grasp.json")).exists()]
    queries = demos[1::2][: args.queries]  # as bench/grippers_adapt.py
    stored = [m for m in demos if m not in queries]
    lib = [prepare_demo(m, m.parent / (m.stem + ".grasp.json"), m.stem) for m in stored]
    recorded: dict[str, list[tuple]] = {}
    original = pipeline.solve_gripper

    def recording(g, mesh, grasp, hint, params):  # noqa: ANN001, ANN202
        if hint is not None:
            recorded[current].append((g.name, grasp, np.asarray(hint).copy(), params))
        return original(g, mesh, grasp, hint, params)

    pipeline.solve_gripper = recording
    for q in queries:
        current = q.stem
        recorded[current] = []
        mesh = read_mesh(q)
        pipeline.adapt(mesh, rank(mesh, lib)[:3], pipeline.AdaptParams(k=3, gripper=args.gripper))
    pipeline.solve_gripper = original

    rows = {}
    for q in queries:
        best, prints = np.inf, set()
        for _ in range(args.repeats):
            mesh = read_mesh(q)  # fresh: collider and caches rebuilt, as in a request
            t = time.process_time()
            out = [solve(get_gripper(name), mesh, grasp, hint, params)
                   for name, grasp, hint, params in recorded[q.stem]]
            best = min(best, time.process_time() - t)
            prints.add(_fingerprint(out))
        assert len(prints) == 1, "the solves must be deterministic"
        rows[q.stem] = {"cpu_s": best, "solves": len(recorded[q.stem]),
                        "fingerprint": prints.pop()}
    report = {"machine": start, "machine_end": machine_info(), "repeats": args.repeats,
              "gripper": args.gripper, "queries": rows,
              "total_cpu_s": float(sum(r["cpu_s"] for r in rows.values()))}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"machine: {start['cpu']}, load {start['loadavg']} -> {report['machine_end']['loadavg']}")
    print(f"{'query':22s} {'solves':>6s} {'CPU s':>7s}  fingerprint")
    for name, r in rows.items():
        print(f"{name:22s} {r['solves']:6d} {r['cpu_s']:7.3f}  {r['fingerprint']}")
    print(f"total {report['total_cpu_s']:.3f} s CPU (fastest of {args.repeats} per query)")


if __name__ == "__main__":
    main()
