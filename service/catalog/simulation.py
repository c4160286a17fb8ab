"""Stored data of physical validation: convex decompositions keyed by (mesh hash, params key),
and the stored meshes simulation jobs read.

A decomposition is computed once per mesh content hash and
:meth:`graspcore.simulation.DecompositionParams.key` (``"hull"`` for the single convex hull) by
whichever job needs it first, and read by every later one. Two jobs that computed the same one
at once both try to store it; the unique constraint keeps the first, the second is dropped.
"""

from __future__ import annotations

from sqlalchemy.exc import IntegrityError

from service.problems import Problem
from service.storage import repository as repo
from service.storage.db import Database
from service.storage.models import StoredDecomposition


def load_decomposition(db: Database, mesh_hash: str, params_key: str) -> bytes | None:
    """The stored parts blob (:func:`graspcore.simulation.decomposition_bytes`), or None."""
    with db.read_session() as s:
        row = repo.get_decomposition(s, mesh_hash=mesh_hash, params_key=params_key)
        return None if row is None else bytes(row.parts)


def store_decomposition(db: Database, *, mesh_hash: str, params_key: str, method: str,
                        n_parts: int, single_hull: bool, parts: bytes, seconds: float) -> bool:
    """Store a decomposition; False when one was stored meanwhile (the first one stays)."""
    try:
        with db.write_session() as s:
            if repo.get_decomposition(s, mesh_hash=mesh_hash, params_key=params_key):
                return False
            repo.add_decomposition(s, row=StoredDecomposition(
                mesh_hash=mesh_hash, params_key=params_key, method=method, n_parts=n_parts,
                single_hull=single_hull, parts=parts, seconds=seconds))
    except IntegrityError:
        return False
    return True


def count_decompositions(db: Database, mesh_hash: str | None = None) -> int:
    """How many decompositions are stored (of one mesh when ``mesh_hash`` is given)."""
    with db.read_session() as s:
        return repo.count_decompositions(s, mesh_hash=mesh_hash)


def demo_mesh(db: Database, demo_id: int) -> tuple[bytes, str]:
    """The stored mesh file and format of a demo (404 ``not-found``)."""
    with db.read_session() as s:
        found = repo.demo_mesh(s, demo_id=demo_id)
    if found is None:
        raise Problem("not-found", f"no demo with id {demo_id}")
    return found
