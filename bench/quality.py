"""Benchmark: exact Ferrari-Canny quality, nearest-facet search vs the plain full Qhull hull.

Run from the repository root::

    /work/venv/bin/python bench/quality.py            # full run, writes bench/out/quality.json
    /work/venv/bin/python bench/quality.py --quick    # fewer grasps
    /work/venv/bin/python bench/quality.py --markdown bench/results/quality.md

Single-threaded: OMP/OPENBLAS/MKL threads are pinned to 1 below, before numpy is imported.
Throughput is reported per CPU second of this process (``time.process_time``), which is what one
core delivers even while other jobs share the machine; wall-clock rates are in the JSON too.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from graspcore.mesh_io import load_mesh  # noqa: E402
from graspcore.quality import (  # noqa: E402
    epsilon_l1,
    epsilon_l1_batch,
    epsilon_l1_qhull,
    epsilon_linf,
    epsilon_linf_minkowski,
    grasp_quality,
    primitive_wrenches,
)

MESHES = Path("/work/shared/meshes")
MESH = "mug/ycb_025_mug.ply"


def machine() -> dict:
    return machine_info(threads="OMP/OPENBLAS/MKL_NUM_THREADS=1")


def timed(fn, items) -> tuple[list, float, float]:
    """Results of ``fn`` over ``items``, CPU seconds and wall seconds."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = [fn(x) for x in items]
    return out, time.process_time() - c0, time.perf_counter() - w0


def side_by_side(wrench_sets: list[np.ndarray], rounds: int = 3) -> dict:
    """Both methods on the same wrench sets, interleaved in ``rounds`` chunks (load drift)."""
    chunks = np.array_split(np.arange(len(wrench_sets)), rounds)
    base_cpu = new_cpu = base_wall = new_wall = 0.0
    base, new = [], []
    for chunk in chunks:
        items = [wrench_sets[i] for i in chunk]
        r, c, w = timed(epsilon_l1_qhull, items)
        base += r
        base_cpu += c
        base_wall += w
        r, c, w = timed(epsilon_l1, items)
        new += r
        new_cpu += c
        new_wall += w
    b, n = np.array(base), np.array(new)
    count = len(wrench_sets)
    return {
        "grasps": count,
        "force_closure": float(np.mean(b > 0)),
        "baseline_per_s": count / base_cpu,
        "new_per_s": count / new_cpu,
        "baseline_per_s_wall": count / base_wall,
        "new_per_s_wall": count / new_wall,
        "speedup": base_cpu / new_cpu,
        "max_abs_delta": float(np.abs(b - n).max()),
    }


def sphere_grasps(rng: np.random.Generator, n: int, c: int) -> list[tuple]:
    out = []
    for _ in range(n):
        p = rng.normal(size=(c, 3))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        out.append((p, p, np.zeros(3), 1.0))
    return out


def mesh_grasps(mesh, rng: np.random.Generator, n: int, c: int) -> list[tuple]:
    v, vn = mesh.vertices, mesh.vertex_normals
    out = []
    for _ in range(n):
        idx = rng.choice(len(v), size=c, replace=False)
        out.append((v[idx], vn[idx], mesh.center_of_mass, 1.0 / mesh.rho))
    return out


def neighbour_batch(mesh, rng: np.random.Generator, c: int, b: int) -> tuple:
    """A force-closure base grasp and ``b`` neighbours moving one contact to an adjacent vertex."""
    v, vn = mesh.vertices, mesh.vertex_normals
    nbrs = mesh.vertex_neighbors
    com, lam = mesh.center_of_mass, 1.0 / mesh.rho
    while True:
        idx = rng.choice(len(v), size=c, replace=False)
        base = epsilon_l1(primitive_wrenches(v[idx], vn[idx], com, lam))
        if base > 0.01:
            break
    grasps = []
    while len(grasps) < b:
        g = idx.copy()
        i = int(rng.integers(c))
        for _ in range(int(rng.integers(1, 4))):  # a step of 1-3 edges
            g[i] = rng.choice(nbrs[g[i]])
        grasps.append(g)
    gi = np.array(grasps)
    return v[gi], vn[gi], com, lam, base


def batch_bench(p, n, com, lam, base_eps, k: int) -> dict:
    b = len(p)
    c0 = time.process_time()
    one = [epsilon_l1_qhull(primitive_wrenches(p[i], n[i], com, lam, cone_edges=k))
           for i in range(b)]
    t_base = time.process_time() - c0
    c0 = time.process_time()
    single = [grasp_quality(p[i], n[i], com, lam, cone_edges=k, linf=False).epsilon_l1
              for i in range(b)]
    t_single = time.process_time() - c0
    c0 = time.process_time()
    batch = epsilon_l1_batch(p, n, com, lam, cone_edges=k)
    t_batch = time.process_time() - c0
    c0 = time.process_time()
    beat = epsilon_l1_batch(p, n, com, lam, cone_edges=k, beat=base_eps)
    t_beat = time.process_time() - c0
    exact = np.asarray(one)
    above = exact > base_eps
    return {
        "grasps": b,
        "beat": base_eps,
        "better_than_beat": int(above.sum()),
        "baseline_qhull_per_s": b / t_base,
        "grasp_quality_per_s": b / t_single,
        "batch_per_s": b / t_batch,
        "batch_beat_per_s": b / t_beat,
        "max_abs_delta_batch": float(np.abs(batch - exact).max()),
        "max_abs_delta_grasp_quality": float(np.abs(np.asarray(single) - exact).max()),
        "beat_exact_above": bool(np.allclose(beat[above], exact[above], rtol=0, atol=1e-9)),
        "beat_bounded_below": bool((beat[~above] <= base_eps + 1e-12).all()),
    }


def linf_bench(rng: np.random.Generator, contacts: range, per: int, reference_up_to: int) -> list:
    rows = []
    for c in contacts:
        times, ref_times, deltas, values = [], [], [], []
        for p, n, com, lam in sphere_grasps(rng, 40 * per, c):
            w = primitive_wrenches(p, n, com, lam)
            if epsilon_l1(w) <= 0.01:
                continue
            c0 = time.process_time()
            e = epsilon_linf(w, 8)
            times.append(time.process_time() - c0)
            values.append(e)
            if c <= reference_up_to and len(ref_times) < (3 if c == 3 else 1):
                c0 = time.process_time()
                ref = epsilon_linf_minkowski(w, 8)
                ref_times.append(time.process_time() - c0)
                deltas.append(abs(ref - e))
            if len(times) == per:
                break
        rows.append({
            "contacts": c,
            "grasps": len(times),
            "mean_s": float(np.mean(times)),
            "max_s": float(np.max(times)),
            "reference_grasps": len(ref_times),
            "reference_mean_s": float(np.mean(ref_times)) if ref_times else None,
            "max_abs_delta_vs_reference": float(max(deltas)) if deltas else None,
            "mean_epsilon_linf": float(np.mean(values)),
        })
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer grasps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--linf-reference-up-to", type=int, default=4,
                    help="run the explicit Minkowski-sum reference for up to this many contacts")
    ap.add_argument("--markdown", type=Path, help="also write the results section here")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n = 100 if args.quick else 400
    info = machine()
    mesh = None
    if (MESHES / MESH).exists():
        mesh = load_mesh((MESHES / MESH).read_bytes(), "ply")

    l1 = []
    for source in ("sphere", "mesh"):
        if source == "mesh" and mesh is None:
            continue
        for k in (8, 16):
            for c in (3, 4, 5):
                grasps = (sphere_grasps(rng, n, c) if source == "sphere"
                          else mesh_grasps(mesh, rng, n, c))
                ws = [primitive_wrenches(p, nn, com, lam, cone_edges=k)
                      for p, nn, com, lam in grasps]
                row = {"source": source, "contacts": c, "cone_edges": k, **side_by_side(ws)}
                l1.append(row)
                print(f"{source:6s} c={c} k={k:2d}  qhull {row['baseline_per_s']:7.0f}/s  "
                      f"search {row['new_per_s']:7.0f}/s  x{row['speedup']:5.1f}  "
                      f"max|d|={row['max_abs_delta']:.1e}  fc={row['force_closure']:.2f}",
                      flush=True)

    batches = []
    if mesh is not None:
        for k in (8, 16):
            p, nn, com, lam, base = neighbour_batch(mesh, rng, 4, 100 if args.quick else 300)
            row = {"source": "mesh neighbours", "contacts": 4, "cone_edges": k,
                   **batch_bench(p, nn, com, lam, base, k)}
            batches.append(row)
            print(f"batch c=4 k={k}: qhull {row['baseline_qhull_per_s']:.0f}/s  grasp_quality "
                  f"{row['grasp_quality_per_s']:.0f}/s  batch {row['batch_per_s']:.0f}/s  "
                  f"batch+beat {row['batch_beat_per_s']:.0f}/s  "
                  f"max|d|={row['max_abs_delta_batch']:.1e}", flush=True)

    linf = linf_bench(rng, range(3, 7), 3 if args.quick else 8, args.linf_reference_up_to)
    for r in linf:
        ref = (f"  reference {r['reference_mean_s']:.2f} s (n={r['reference_grasps']}, "
               f"max|d|={r['max_abs_delta_vs_reference']:.1e})" if r["reference_grasps"] else "")
        print(f"linf c={r['contacts']}: mean {r['mean_s'] * 1e3:.1f} ms  "
              f"max {r['max_s'] * 1e3:.1f} ms{ref}", flush=True)

    info["loadavg_end"] = os.getloadavg()
    result = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": " ".join(["bench/quality.py", *sys.argv[1:]]),
        "machine": info,
        "mesh": MESH if mesh is not None else None,
        "epsilon_l1": l1,
        "batch": batches,
        "epsilon_linf": linf,
    }
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "quality.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {out / 'quality.json'}")
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown(result))
        print(f"wrote {args.markdown}")


def markdown(r: dict) -> str:
    m = r["machine"]
    lines = [
        "# Grasp quality benchmark (bench/quality.py)",
        "",
        f"Date {r['date']}; command `/work/venv/bin/python {r['command']}`.",
        f"Machine: {m['cpu']}, {m['cores']} cores shared with other jobs, {m['platform']}, "
        f"Python {m['python']}, numpy {m['numpy']}; {m['threads']} (single-threaded); "
        f"load average {tuple(round(x, 2) for x in m['loadavg_start'])} at start, "
        f"{tuple(round(x, 2) for x in m['loadavg_end'])} at end.",
        "Rates are exact evaluations per CPU second of the benchmark process "
        "(`time.process_time`); wall-clock rates are in bench/out/quality.json.",
        "",
        "## epsilon_L1 from primitive wrenches: plain Qhull hull vs nearest-facet search",
        "",
        "Random grasps: on the unit sphere (inward normals, c = 0, lambda = 1) and on random "
        f"vertices of `{r['mesh']}` (vertex normals, centre of mass, lambda = 1/rho); mu = 0.8.",
        "",
        "| source | contacts | k | grasps | force closure | Qhull /s | search /s | speed-up "
        "| max abs delta |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for x in r["epsilon_l1"]:
        lines.append(
            f"| {x['source']} | {x['contacts']} | {x['cone_edges']} | {x['grasps']} | "
            f"{x['force_closure']:.2f} | {x['baseline_per_s']:.0f} | {x['new_per_s']:.0f} | "
            f"{x['speedup']:.1f} | {x['max_abs_delta']:.1e} |"
        )
    if r["batch"]:
        lines += [
            "",
            "## Hill-climbing neighbours (`epsilon_l1_batch`), 4 contacts on the mesh",
            "",
            "A force-closure base grasp and neighbours that move one contact 1-3 edges; "
            "`beat` = the "
            "base grasp's epsilon. Rates include building the wrenches.",
            "",
            "| k | grasps | better than beat | Qhull /s | grasp_quality /s | batch /s "
            "| batch + beat /s | max abs delta | beat: exact above, <= beat below |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for x in r["batch"]:
            lines.append(
                f"| {x['cone_edges']} | {x['grasps']} | {x['better_than_beat']} | "
                f"{x['baseline_qhull_per_s']:.0f} | {x['grasp_quality_per_s']:.0f} | "
                f"{x['batch_per_s']:.0f} | {x['batch_beat_per_s']:.0f} | "
                f"{x['max_abs_delta_batch']:.1e} | "
                f"{x['beat_exact_above'] and x['beat_bounded_below']} |"
            )
    lines += [
        "",
        "## epsilon_Linf (k = 8, force-closure sphere grasps)",
        "",
        "Reference: the explicit Minkowski sum of ({0} U cone_i) with hull pruning (the old "
        "implementation), run on a few of the same grasps.",
        "",
        "| contacts | grasps | mean s | max s | reference grasps | reference mean s "
        "| max abs delta |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in r["epsilon_linf"]:
        ref = (f"{x['reference_mean_s']:.2f} | {x['max_abs_delta_vs_reference']:.1e}"
               if x["reference_grasps"] else "- | -")
        lines.append(f"| {x['contacts']} | {x['grasps']} | {x['mean_s']:.4f} | "
                     f"{x['max_s']:.4f} | {x['reference_grasps']} | {ref} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
