"""Wall time of ``graspdb adapt NEW --library seed_data/library --json``: baseline, cold, warm.

Each run is a fresh process (``python -m service.cli adapt ...``), timed from outside; the
JSON answer gives the pipeline's own seconds (``seconds.total``) and the command's
(``seconds.cli_total``, from the start of the command body, i.e. after the imports). Runs:

* ``baseline cold`` / ``baseline warm``: the code at ``--baseline DIR`` (a checkout of the
  version to compare with, e.g. the main branch), on ``PYTHONPATH`` instead of this one: once
  first (its own cache entries are made), then again between the warm runs of this code;
* ``no-cache``: this code with ``--no-cache``;
* ``cold``: this code with an empty cache folder;
* ``warm``: this code again with that folder filled (``--repeats`` times);
* ``--version`` (baseline and this code): the command line's own start-up, imports only;
* ``import floor``: ``python -c "import graspcore.pipeline, graspcore.rerank"``, the imports
  any in-process adapt needs (numpy, scipy, trimesh with networkx): what no change to the command
  line can remove.

Each run reports its wall time and its CPU time (user + system of the child process): on a
shared, loaded machine the wall time is inflated by waiting for a core, the CPU time much less.
The ranking is ``GRASPDB_RETRIEVAL`` (``--retrieval``: combined, the default, or sh).

The goal (issue 19) is warm wall <= pipeline + 1 s. The new mesh is a mug generated with seed 7
(``seed_data/generate.py --new mug --seed 7``), not in the library. Prints a table, writes
bench/out/cli.json and, with ``--markdown PATH``, a section for bench/RESULTS.md.

Usage: python bench/cli.py [--repeats 3] [--baseline ../main] [--markdown bench/results/cli.md]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench._machine import machine_info  # noqa: E402


def _child_cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


def _timed(code: Path, args: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """(wall s, CPU s, stdout) of ``python -m service.cli ARGS`` (or ``python -c CODE`` when
    ``args[0]`` is ``-c``) run on ``code``."""
    cpu0, t0 = _child_cpu(), time.perf_counter()
    argv = args if args[0] == "-c" else ["-m", "service.cli", *args]
    r = subprocess.run([sys.executable, *argv], cwd=code, env=env,
                       capture_output=True, text=True, timeout=900)
    wall, cpu = time.perf_counter() - t0, _child_cpu() - cpu0
    if r.returncode != 0:
        raise SystemExit(f"{args[0]} failed ({code}): {r.stderr[-2000:]}")
    return wall, cpu, r.stdout


def run(code: Path, new: Path, cache: Path, retrieval: str, *extra: str) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(code), "GRASPDB_CACHE_DIR": str(cache),
           "GRASPDB_RETRIEVAL": retrieval}
    wall, cpu, stdout = _timed(code, ["adapt", str(new), "--library",
                                      str(ROOT / "seed_data" / "library"), "--json", *extra], env)
    out = json.loads(stdout)
    return {"wall": wall, "cpu": cpu, "pipeline": out["seconds"]["total"],
            "pipeline_cpu": out["seconds"].get("pipeline_cpu", float("nan")),
            "command": out["seconds"]["cli_total"], "demo": out["demo_id"],
            "epsilon": out["epsilon_l1"]}


def startup(code: Path) -> dict[str, Any]:
    """``graspdb --version``: the imports the command line pays before any command."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    wall, cpu, _ = _timed(code, ["--version"], env)
    return {"wall": wall, "cpu": cpu}


def import_floor(code: Path) -> dict[str, Any]:
    """``import graspcore.pipeline, graspcore.rerank``: the pipeline's and the query features'
    own imports, the least any in-process ``adapt`` pays."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    wall, cpu, _ = _timed(code, ["-c", "import graspcore.pipeline, graspcore.rerank"], env)
    return {"wall": wall, "cpu": cpu}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="warm runs")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="checkout of the version to compare with (its service/ and graspcore/)")
    ap.add_argument("--markdown", type=Path, default=None)
    ap.add_argument("--retrieval", choices=("combined", "sh"), default="combined",
                    help="GRASPDB_RETRIEVAL of every run")
    args = ap.parse_args(argv)
    info = machine_info()
    rows: list[tuple[str, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        new = Path(tmp) / "new_mug.ply"
        subprocess.run([sys.executable, str(ROOT / "seed_data" / "generate.py"), "--new", "mug",
                        "--seed", "7", str(new)], check=True, capture_output=True)
        cache = Path(tmp) / "cache"
        mode = args.retrieval
        starts: list[tuple[str, dict[str, Any]]] = []
        for _ in range(args.repeats):
            if args.baseline is not None:
                starts.append(("baseline --version", startup(args.baseline.resolve())))
            starts.append(("--version", startup(ROOT)))
            starts.append(("import floor", import_floor(ROOT)))
        if args.baseline is not None:
            rows.append(("baseline cold", run(args.baseline.resolve(), new, cache, mode)))
        rows.append(("no-cache", run(ROOT, new, cache, mode, "--no-cache")))
        rows.append(("cold", run(ROOT, new, cache, mode)))
        for _ in range(args.repeats):
            if args.baseline is not None:  # side by side: the baseline again between warm runs
                rows.append(("baseline warm", run(args.baseline.resolve(), new, cache, mode)))
            rows.append(("warm", run(ROOT, new, cache, mode)))
    info["loadavg_end"] = list(os.getloadavg())
    summary: dict[str, dict[str, float]] = {}
    for name in dict.fromkeys(n for n, _ in rows):
        got = [r for n, r in rows if n == name]
        summary[name] = {k: statistics.median(r[k] for r in got)
                         for k in ("wall", "cpu", "command", "pipeline", "pipeline_cpu")}
        summary[name]["runs"] = len(got)
        summary[name]["over_pipeline"] = summary[name]["wall"] - summary[name]["pipeline"]
        summary[name]["cpu_over_pipeline"] = summary[name]["cpu"] - summary[name]["pipeline_cpu"]
    demos = {(r["demo"], round(r["epsilon"], 9)) for _, r in rows}
    header = ("| run | runs | wall s | command s (after imports) | pipeline s | "
              "wall - pipeline s | CPU s | pipeline CPU s | CPU - pipeline CPU s |")
    lines = [header, "|---|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append(f"| {name} | {s['runs']:.0f} | {s['wall']:.2f} | {s['command']:.2f} | "
                     f"{s['pipeline']:.2f} | {s['over_pipeline']:.2f} | {s['cpu']:.2f} | "
                     f"{s['pipeline_cpu']:.2f} | {s['cpu_over_pipeline']:.2f} |")
    for name in dict.fromkeys(n for n, _ in starts):
        got = [r for n, r in starts if n == name]
        summary[name] = {k: statistics.median(r[k] for r in got) for k in ("wall", "cpu")}
        summary[name]["runs"] = len(got)
        lines.append(f"| {name} | {len(got)} | {summary[name]['wall']:.2f} | - | - | - | "
                     f"{summary[name]['cpu']:.2f} | - | - |")
    table = "\n".join(lines)
    print(table)
    print(f"answers: {sorted(demos)} (one means every run chose the same grasp)")
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "cli.json").write_text(json.dumps({"machine": info, "retrieval": args.retrieval,
                                              "runs": rows, "startup": starts,
                                              "summary": summary}, indent=2))
    if args.markdown:
        cmd = " ".join(["python", "bench/cli.py", *(argv if argv is not None else sys.argv[1:])])
        args.markdown.write_text(
            "# CLI adapt --library benchmark (bench/cli.py)\n\n"
            f"Date {info['date_utc']}; command `{cmd}`.\n"
            f"Machine: {info['cpu']}, {info['cores']} cores shared with other jobs, "
            f"{info['platform']}, Python {info['python']}; load average "
            f"{tuple(round(x, 2) for x in info['loadavg'])} at start, "
            f"{tuple(round(x, 2) for x in info['loadavg_end'])} at end.\n\n"
            "`graspdb adapt new_mug.ply --library seed_data/library --json` (30 demos, k = 5, "
            f"GRASPDB_RETRIEVAL={args.retrieval}) in a fresh process each run; medians. "
            "Goal: warm wall <= pipeline + 1 s (the imports are outside `command`; CPU s is "
            "the child's user + system time; `import floor` is `python -c \"import "
            "graspcore.pipeline, graspcore.rerank\"`, the imports any in-process adapt "
            "needs).\n\n"
            f"{table}\n\nAnswers (demo, epsilon_L1) over all runs: {sorted(demos)}.\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
