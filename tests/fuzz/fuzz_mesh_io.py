"""atheris harness for graspcore.mesh_io: only exceptions other than MeshError are bugs.

Run by hand for longer:  python tests/fuzz/fuzz_mesh_io.py -atheris_runs=200000 CORPUS_DIR
The first byte of each input picks the format; the rest is the file.
"""

from __future__ import annotations

import sys

import atheris
import numpy  # noqa: F401  imported first so that only graspcore is instrumented
import scipy.sparse  # noqa: F401
import scipy.spatial  # noqa: F401
import trimesh  # noqa: F401

with atheris.instrument_imports(include=["graspcore"]):
    from graspcore.errors import MeshError
    from graspcore.mesh_io import ACCEPTED_FORMATS, load_mesh


def test_one_input(data: bytes) -> None:
    if not data:
        return
    fmt = ACCEPTED_FORMATS[data[0] % len(ACCEPTED_FORMATS)]
    try:
        mesh = load_mesh(data[1:], fmt, max_faces=20_000, max_vertices=60_000)
    except MeshError:
        return
    # an accepted mesh must be usable: these must not raise
    assert mesh.n_faces > 0 and mesh.area > 0
    _ = mesh.center_of_mass, mesh.rho, mesh.content_hash


def main() -> None:
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
