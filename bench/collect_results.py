"""Assemble bench/RESULTS.md from the per-benchmark sections in bench/results/*.md.

Each benchmark writes its own section (tables, machine, date, the command that made them); this
joins them under one index so the latest figures live in one file.
"""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = ["quality", "retrieval", "correspondence", "adaptation", "grippers", "service",
         "reliability", "scale"]


def main() -> None:
    parts = sorted((HERE / "results").glob("*.md"),
                   key=lambda p: (ORDER.index(p.stem) if p.stem in ORDER else 99, p.stem))
    lines = [
        "# Benchmark results",
        "",
        "Latest figures of each `bench/*.py`, assembled by `python bench/collect_results.py` from",
        "`bench/results/*.md`. Each section names its machine, date, load and command.",
        "Benchmarks are never part of the test run.",
        "",
    ]
    lines += [f"- [{p.stem}](#{p.stem})" for p in parts]
    for p in parts:
        lines += ["", f'<a id="{p.stem}"></a>', "", p.read_text().strip(), ""]
    (HERE / "RESULTS.md").write_text("\n".join(lines).rstrip() + "\n")


if __name__ == "__main__":
    main()
