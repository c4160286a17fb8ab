"""A short atheris run over mesh_io, seeded with a valid file of every accepted format."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import trimesh

from graspcore.mesh_io import ACCEPTED_FORMATS, export_mesh

pytest.importorskip("atheris")

HARNESS = Path(__file__).with_name("fuzz_mesh_io.py")
REPO = Path(__file__).resolve().parents[2]


def test_short_fuzz_run_finds_no_crash(tmp_path: Path) -> None:
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    src = trimesh.creation.icosphere(subdivisions=1)
    for i, fmt in enumerate(ACCEPTED_FORMATS):
        (corpus / f"seed_{fmt}").write_bytes(bytes([i]) + export_mesh(src, fmt))
    proc = subprocess.run(
        [sys.executable, str(HARNESS), "-atheris_runs=5000", "-max_total_time=90", "-timeout=20",
         "-max_len=4096", "-seed=1",
         f"-artifact_prefix={tmp_path}/", str(corpus)],
        capture_output=True, text=True, timeout=600, cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    findings = [p for p in tmp_path.iterdir() if p.name.startswith(("crash-", "timeout-", "oom-"))]
    assert proc.returncode == 0 and not findings, proc.stderr[-3000:]
    assert re.search(r"Done \d+ (runs )?in", proc.stderr), proc.stderr[-3000:]
