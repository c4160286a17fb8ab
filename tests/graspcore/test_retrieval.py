"""DemoIndex: exact ranking against brute force, add/remove bookkeeping, validation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspcore.descriptor import compute_descriptor
from graspcore.mesh_io import mesh_from_arrays
from graspcore.retrieval import DemoIndex


def _brute(x: np.ndarray, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    d = np.linalg.norm(x.astype(np.float64) - q.astype(np.float64), axis=1)
    order = np.argsort(d, kind="stable")[:k]
    return order, d[order]


def _unit(rng: np.random.Generator, n: int, dim: int) -> np.ndarray:
    x = np.abs(rng.normal(size=(n, dim))).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_query_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    x = _unit(rng, 500, 512)
    index = DemoIndex()
    for i, v in enumerate(x):
        index.add(i, v)
    for _ in range(20):
        q = _unit(rng, 1, 512)[0]
        got = index.query(q, 10)
        order, dist = _brute(x, q, 10)
        assert [i for i, _ in got] == order.tolist()
        np.testing.assert_allclose([d for _, d in got], dist, rtol=1e-6)


def test_ranking_is_exact_for_near_duplicates() -> None:
    # near-duplicates of a unit vector: |x|^2 - 2 x.q + |q|^2 in float32 cannot order these
    rng = np.random.default_rng(1)
    base = _unit(rng, 1, 512)[0].astype(np.float64)
    x = base + rng.normal(scale=1e-5, size=(200, 512))
    index = DemoIndex()
    index.add_many(list(range(200)), x)
    q = base.astype(np.float32)
    got = [i for i, _ in index.query(q, 20)]
    order, _ = _brute(x.astype(np.float32), q, 20)
    assert got == order.tolist()


def test_remove_keeps_rows_and_ids_consistent() -> None:
    rng = np.random.default_rng(2)
    x = _unit(rng, 50, 16)
    index = DemoIndex(dim=16)
    ids = [f"demo-{i}" for i in range(50)]
    for i, v in zip(ids, x, strict=True):
        index.add(i, v)
    keep = np.ones(50, dtype=bool)
    for j in rng.permutation(50)[:30]:
        index.remove(ids[j])
        keep[j] = False
        assert ids[j] not in index
    assert len(index) == 20
    q = _unit(rng, 1, 16)[0]
    order, dist = _brute(x[keep], q, 20)
    kept = [ids[j] for j in np.flatnonzero(keep)]
    got = index.query(q, 100)  # k larger than the index: everything, ranked
    assert [i for i, _ in got] == [kept[j] for j in order]
    np.testing.assert_allclose([d for _, d in got], dist, rtol=1e-6)
    for i in kept:
        np.testing.assert_array_equal(index.vector(i), x[ids.index(i)])
    with pytest.raises(KeyError):
        index.remove(ids[int(np.flatnonzero(~keep)[0])])


def test_add_replace_exclude_and_mixed_ids() -> None:
    index = DemoIndex(dim=3)
    index.add(1, [1.0, 0, 0])
    index.add("mug", [0, 1.0, 0])
    index.add(np.int64(7), [0, 0, 1.0])
    assert len(index) == 3 and 7 in index and "mug" in index and 2 not in index
    with pytest.raises(ValueError, match="already"):
        index.add(1, [0, 0, 0])
    index.add(1, [0, 0.9, 0.1], replace=True)
    res = index.query([0, 1.0, 0], 2)
    assert [i for i, _ in res] == ["mug", 1]
    assert res[0][1] == pytest.approx(0.0)
    assert [i for i, _ in index.query([0, 1.0, 0], 2, exclude=["mug"])] == [1, 7]
    assert index.query([0, 1.0, 0], 3, exclude=[1, "mug", 7]) == []
    assert DemoIndex(dim=3).query([1, 0, 0], 5) == []


def test_accepts_shape_descriptors() -> None:
    a = compute_descriptor(mesh_from_arrays(*_arrays(trimesh.creation.box())))
    b = compute_descriptor(mesh_from_arrays(*_arrays(trimesh.creation.icosphere(3))))
    index = DemoIndex()
    index.add("box", a)
    index.add("sphere", b)
    (best, d0), (_, d1) = index.query(a, 2)
    assert best == "box" and d0 == pytest.approx(0.0, abs=1e-6)
    assert d1 == pytest.approx(a.distance(b), rel=1e-5)


def _arrays(tm: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return tm.vertices, tm.faces


def test_validation() -> None:
    index = DemoIndex(dim=4)
    with pytest.raises(ValueError, match="4 values"):
        index.add(1, [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        index.add(1, [1.0, np.nan, 0, 0])
    with pytest.raises(TypeError, match="id"):
        index.add(1.5, [1.0, 0, 0, 0])  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="id"):
        index.add(True, [1.0, 0, 0, 0])
    index.add(1, [1.0, 0, 0, 0])
    for k in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="k"):
            index.query([1.0, 0, 0, 0], k)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="distinct"):
        index.add_many([5, 5], np.zeros((2, 4)))
    with pytest.raises(ValueError, match="already"):
        index.add_many([2, 1], np.zeros((2, 4)))
    assert len(index) == 1  # a failed add_many stores nothing
    with pytest.raises(ValueError, match="dim"):
        DemoIndex(dim=0)
