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
    # the hostile corpus's hand-made meshes (NaN, out-of-range indices, lying headers, glb
    # scenes, ...) as further seeds, so the run starts next to the refusal paths
    from tests.reliability.corpus import every_fixed_case

    for k, case in enumerate(every_fixed_case(tiny_faces=10)):
        fmt = case.filename.rpartition(".")[2]
        if case.mesh is not None and fmt in ACCEPTED_FORMATS and len(case.mesh) < 4096:
            seed = bytes([ACCEPTED_FORMATS.index(fmt)]) + case.mesh
            (corpus / f"hostile_{k:03d}").write_bytes(seed)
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
