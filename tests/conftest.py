"""Shared fixtures. Real meshes live in ../shared/meshes and are optional."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_MESHES = Path(os.environ.get("GRASPDB_SHARED_MESHES", REPO.parent / "shared" / "meshes"))


def shared_mesh(relpath: str) -> Path:
    """Path of a real mesh under ../shared/meshes; skips the test when the folder is absent."""
    p = SHARED_MESHES / relpath
    if not p.exists():
        pytest.skip(f"real mesh {relpath} not available (../shared/meshes absent)")
    return p
