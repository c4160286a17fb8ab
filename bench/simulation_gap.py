"""Pool the pipeline arms of several ``bench/simulation.py --pipeline`` runs by judging seed.

Issue #16's goal compares (b) adapted with (a') the demo configuration on its own demo object.
One run judges every grasp with ``--trial-seed`` (and the ``@sel`` arms again with ``--seed``,
the seed of the gripper's robust selection); several runs with other ``--trial-seed`` values
give independent judging draws of the same grasps. This script reads the runs' JSON files and
prints, per judging seed and pooled over seeds:

* per arm (a', b, c, e, b with ``simulate_rank``): successes / trials, Wilson 95 % interval;
* the gap (b) - (a') in points with two 95 % intervals: Newcombe's hybrid score interval
  (the 12 grasps held fixed; only the trials are random) and a case bootstrap (cases
  resampled with replacement, each carrying its paired a' and b trials; seeded);
* per case, paired: a' and b successes over all pooled trials.

Grasps are pooled only when every run produced the same grasp for a case and arm (the same
width to 1e-9 m; a different grasp is reported and that run is left out of the pool for that
arm). ``@sel`` judgements (seed = the selection's seed) are listed separately and pooled only
with ``--with-sel``: they are not independent of the selection.

    python bench/simulation_gap.py bench/out/sim6_seed2.json /tmp/sim5/sim_coacd_real.json
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from typing import Any

import numpy as np

from graspcore.simulation import wilson_interval

ARMS = ("a_case_demo", "b_adapted", "c_transferred", "e_rigid_demo_pose")
Z = 1.959963984540054


def newcombe(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """95 % interval of p1 - p2 (Newcombe 1998, method 10: hybrid of the Wilson intervals)."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson_interval(k1, n1)
    l2, u2 = wilson_interval(k2, n2)
    d = p1 - p2
    return (d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2),
            d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2))


def case_bootstrap(pairs: list[tuple[int, int, int, int]], reps: int = 20000, seed: int = 0
                   ) -> tuple[float, float]:
    """95 % percentile interval of pooled b - a' with the cases resampled (pairs kept)."""
    a = np.array(pairs, dtype=float)  # columns: kb, nb, ka, na
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a), size=(reps, len(a)))
    s = a[idx].sum(axis=1)
    d = s[:, 0] / s[:, 1] - s[:, 2] / s[:, 3]
    lo, hi = np.percentile(d, [2.5, 97.5])
    return float(lo), float(hi)


def load(paths: list[str], with_sel: bool) -> tuple[dict, list[str]]:
    """{(judge, arm, label): row}, with judge = "seed S (file)"; and notes."""
    out: dict[tuple[str, str, str], dict[str, Any]] = {}
    notes: set[str] = set()
    for p in paths:
        d = json.load(open(p))
        for r in d["rows"]:
            arm = r["arm"]
            sel = arm.endswith("@sel")
            if sel and not with_sel:
                continue
            base = arm.removesuffix("@sel")
            if base.startswith("b_adapted_simrank"):
                base = "b_adapted_simrank"
            seed = d["seed"] if sel else d["trial_seed"]
            judge = f"seed {seed}{' (@sel)' if sel else ''}"
            key = (judge, base, r["label"])
            # one seed's draws of N trials overlap its draws of fewer: keep the largest run
            if key in out:
                notes.add(f"{judge} in more than one run: the run with more trials kept")
                if out[key]["n_trials"] >= r["n_trials"]:
                    continue
            out[key] = r
    return out, sorted(notes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="JSON files of bench/simulation.py --pipeline")
    ap.add_argument("--with-sel", action="store_true",
                    help="also pool the @sel judgements (the selection's own seed)")
    args = ap.parse_args()
    rows, notes = load(args.runs, args.with_sel)
    for note in notes:
        print(note)
    judges = sorted({j for j, _, _ in rows})
    arms = [*ARMS, "b_adapted_simrank"]
    labels = sorted({lab for _, a, lab in rows if a == "b_adapted"})
    # the reference grasp of each (arm, case): the first judge's; other judges must match it
    ref: dict[tuple[str, str], float | None] = {}
    keep: dict[tuple[str, str, str], bool] = {}
    for j in judges:
        for arm in arms:
            for lab in labels:
                r = rows.get((j, arm, lab))
                if r is None:
                    continue
                w = r["width"]
                if (arm, lab) not in ref:
                    ref[(arm, lab)] = w
                same = (w is None and ref[(arm, lab)] is None) or (
                    w is not None and ref[(arm, lab)] is not None
                    and abs(w - ref[(arm, lab)]) < 1e-9)
                keep[(j, arm, lab)] = same
                if not same:
                    print(f"different grasp, left out of the pool: {j} {arm} {lab} "
                          f"width {w} vs {ref[(arm, lab)]}")

    def tally(js: list[str], arm: str, lab: str | None = None) -> tuple[int, int]:
        k = n = 0
        for j in js:
            for la in labels if lab is None else [lab]:
                r = rows.get((j, arm, la))
                if r is not None and keep[(j, arm, la)]:
                    k += r["successes"]
                    n += r["n_trials"]
        return k, n

    def pct(k: int, n: int) -> str:
        lo, hi = wilson_interval(k, n)
        return f"{100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] ({k}/{n})"

    groups = [[j] for j in judges] + ([judges] if len(judges) > 1 else [])
    print("| judging | " + " | ".join(arms) + " | b - a' (Newcombe 95 %) | "
          "b - a' (case bootstrap 95 %) |")
    print("|---" * (len(arms) + 3) + "|")
    for js in groups:
        cells = []
        for arm in arms:
            k, n = tally(js, arm)
            cells.append(pct(k, n) if n else "-")
        kb, nb = tally(js, "b_adapted")
        ka, na = tally(js, "a_case_demo")
        lo, hi = newcombe(kb, nb, ka, na)
        gap = 100 * (kb / nb - ka / na)
        pairs = [(*tally(js, "b_adapted", lab), *tally(js, "a_case_demo", lab))
                 for lab in labels]
        pairs = [p for p in pairs if p[1] and p[3]]
        blo, bhi = case_bootstrap(pairs)
        name = " + ".join(js) if len(js) > 1 else js[0]
        print(f"| {name} | " + " | ".join(cells)
              + f" | {gap:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"
              f" | [{100 * blo:+.1f}, {100 * bhi:+.1f}] |")
    print()
    print("| case | a' | b | c | e | b simrank |")
    print("|---|---|---|---|---|---|")
    per: dict[str, list[str]] = defaultdict(list)
    for lab in labels:
        for arm in arms:
            k, n = tally(judges, arm, lab)
            per[lab].append(f"{k}/{n}" if n else "-")
        print(f"| {lab} | " + " | ".join(per[lab]) + " |")


if __name__ == "__main__":
    main()
