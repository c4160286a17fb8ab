"""Exact nearest-neighbour search over stored shape descriptors.

:class:`DemoIndex` keeps ``(id, descriptor)`` rows as one contiguous float32 matrix and answers
``query(vector, k)`` by brute force: every stored row is compared, so the ranking is exact (no
approximate index). A query costs one matrix-vector product to shortlist by squared distance, then
the shortlist is re-ranked with distances computed directly in float64, so the ranking is not
disturbed by the cancellation error of ``|x|^2 - 2 x.q + |q|^2``. At the scale where this stops
being fast enough the service moves the search to pgvector (DESIGN.md section 5).

This is the first stage. :mod:`graspcore.rerank` re-ranks its candidates with absolute size and
light-field silhouettes (the combined rule of issue 20) and :mod:`graspcore.novelty` says when
the best of them is still not similar; see docs/retrieval.md.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from graspcore.descriptor import DIM
from graspcore.errors import GraspError, invalid_parameter, wrong_type
from graspcore.typed import Float32Array

DemoId = int | str


def _check_id(id_: object) -> DemoId:
    if isinstance(id_, bool) or not isinstance(id_, int | str | np.integer):
        raise wrong_type("id", "an int or a str", id_)
    return int(id_) if isinstance(id_, np.integer) else id_


class DemoIndex:
    """In-memory exact L2 index of descriptor vectors keyed by demo id.

    Parameters
    ----------
    dim : int
        Length of every vector (512 for :class:`graspcore.descriptor.ShapeDescriptor`).

    Notes
    -----
    Rows live in one (capacity, dim) float32 matrix that grows by doubling; :meth:`remove` moves
    the last row into the freed slot, so both are O(dim). Methods take an internal lock, so one
    index can be shared by the threads of a web service.
    """

    def __init__(self, dim: int = DIM) -> None:
        if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 1:
            raise invalid_parameter("dim", "a positive int", dim)
        self.dim = int(dim)
        self._matrix = np.zeros((0, self.dim), dtype=np.float32)
        self._sq = np.zeros(0, dtype=np.float32)  # squared norms of the rows
        self._ids: list[DemoId] = []
        self._row: dict[DemoId, int] = {}
        self._lock = threading.RLock()

    # -- container protocol ----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._ids)

    def __contains__(self, id_: object) -> bool:
        try:
            return _check_id(id_) in self._row
        except TypeError:
            return False

    def __iter__(self) -> Iterator[DemoId]:
        return iter(list(self._ids))

    @property
    def ids(self) -> tuple[DemoId, ...]:
        """Stored ids in row order."""
        return tuple(self._ids)

    @property
    def matrix(self) -> Float32Array:
        """(len, dim) float32 read-only view of the stored rows (row ``i`` is ``ids[i]``)."""
        m = self._matrix[: len(self._ids)].view()
        m.setflags(write=False)
        return m

    def vector(self, id_: DemoId) -> Float32Array:
        """(dim,) float32 copy of the stored vector of ``id_`` (KeyError when absent)."""
        with self._lock:
            return self._matrix[self._row[_check_id(id_)]].copy()

    # -- mutation --------------------------------------------------------------------------------
    def _as_vector(self, vector: np.ndarray, name: str = "vector") -> Float32Array:
        v = np.asarray(getattr(vector, "vector", vector), dtype=np.float32).reshape(-1)
        if v.size != self.dim:
            raise GraspError(f"{name} must have {self.dim} values, got {v.size}",
                             reason="invalid_descriptor")
        if not np.all(np.isfinite(v)):
            raise GraspError(f"{name} must be finite", reason="invalid_descriptor")
        return v

    def _reserve(self, n: int) -> None:
        if n > self._matrix.shape[0]:
            cap = max(n, 2 * self._matrix.shape[0], 16)
            grown = np.zeros((cap, self.dim), dtype=np.float32)
            grown[: len(self._ids)] = self._matrix[: len(self._ids)]
            sq = np.zeros(cap, dtype=np.float32)
            sq[: len(self._ids)] = self._sq[: len(self._ids)]
            self._matrix, self._sq = grown, sq

    def add(self, id_: DemoId, vector: np.ndarray, *, replace: bool = False) -> None:
        """Store ``vector`` under ``id_``.

        Parameters
        ----------
        id_ : int or str
        vector : (dim,) float, or a ShapeDescriptor (its ``.vector`` is used)
        replace : bool
            Overwrite an existing row with this id; otherwise an existing id is a GraspError (reason
            ``duplicate_id``).
        """
        key = _check_id(id_)
        v = self._as_vector(vector)
        with self._lock:
            row = self._row.get(key)
            if row is not None and not replace:
                raise GraspError(f"id {key!r} is already in the index (pass replace=True)",
                                 reason="duplicate_id")
            if row is None:
                row = len(self._ids)
                self._reserve(row + 1)
                self._ids.append(key)
                self._row[key] = row
            self._matrix[row] = v
            self._sq[row] = np.einsum("i,i->", v, v)

    def add_many(self, ids: Sequence[DemoId], vectors: np.ndarray) -> None:
        """Store many rows at once (e.g. when loading descriptors from the database).

        Parameters
        ----------
        ids : sequence of int or str, length q, distinct and not yet stored
        vectors : (q, dim) float
        """
        keys = [_check_id(i) for i in ids]
        v = np.asarray(vectors, dtype=np.float32).reshape(len(keys), -1) if keys else None
        if v is None:
            return
        if v.shape[1] != self.dim:
            raise GraspError(f"vectors must have {self.dim} columns, got {v.shape[1]}",
                             reason="invalid_descriptor")
        if not np.all(np.isfinite(v)):
            raise GraspError("vectors must be finite", reason="invalid_descriptor")
        if len(set(keys)) != len(keys):
            raise GraspError("ids must be distinct", reason="duplicate_id")
        with self._lock:
            dup = [k for k in keys if k in self._row]
            if dup:
                raise GraspError(f"id {dup[0]!r} is already in the index", reason="duplicate_id")
            start = len(self._ids)
            self._reserve(start + len(keys))
            self._matrix[start : start + len(keys)] = v
            self._sq[start : start + len(keys)] = np.einsum("ij,ij->i", v, v)
            for j, k in enumerate(keys):
                self._row[k] = start + j
            self._ids.extend(keys)

    def remove(self, id_: DemoId) -> None:
        """Delete the row of ``id_`` (KeyError when absent)."""
        key = _check_id(id_)
        with self._lock:
            row = self._row.pop(key)
            last = len(self._ids) - 1
            if row != last:
                moved = self._ids[last]
                self._matrix[row] = self._matrix[last]
                self._sq[row] = self._sq[last]
                self._ids[row] = moved
                self._row[moved] = row
            self._ids.pop()

    def clear(self) -> None:
        """Remove every row."""
        with self._lock:
            self._ids.clear()
            self._row.clear()

    # -- search ----------------------------------------------------------------------------------
    def query(self, vector: np.ndarray, k: int = 5,
              *, exclude: Iterable[DemoId] = ()) -> list[tuple[DemoId, float]]:
        """The ``k`` stored rows nearest to ``vector`` in L2 distance, nearest first.

        Parameters
        ----------
        vector : (dim,) float, or a ShapeDescriptor
        k : int
            Number of results (at least 1); fewer are returned when fewer are stored.
        exclude : iterable of ids
            Ids to leave out (e.g. the query's own demo).

        Returns
        -------
        list of (id, distance)
            Exact ranking by distance; ties are broken by row order.
        """
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise invalid_parameter("k", "a positive int", k)
        q = self._as_vector(vector)
        with self._lock:
            n = len(self._ids)
            if n == 0:
                return []
            x = self._matrix[:n]
            # einsum, not BLAS gemv: a multithreaded gemv stalls (~20 ms) on a loaded machine
            d2 = self._sq[:n] - 2.0 * np.einsum("ij,j->i", x, q) + np.einsum("i,i->", q, q)
            skip = [self._row[e] for e in map(_check_id, exclude) if e in self._row]
            if skip:
                d2[skip] = np.inf
            kk = min(int(k), n - len(skip))
            if kk <= 0:
                return []
            if kk < n:
                part = np.argpartition(d2, kk - 1)
                kth = d2[part[kk - 1]]
            else:
                kth = d2.max()
            # float32 error of the expanded form is ~1e-6 of |x|^2 + |q|^2: widen the shortlist
            slack = 1e-5 * (float(self._sq[:n].max()) + float(np.einsum("i,i->", q, q))) + 1e-12
            cand = np.flatnonzero(d2 <= kth + slack)
            diff = x[cand].astype(np.float64) - q.astype(np.float64)
            exact = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            order = np.lexsort((cand, exact))[:kk]
            ids = self._ids
            return [(ids[int(cand[i])], float(exact[i])) for i in order]
