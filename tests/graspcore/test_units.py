"""Unit detection on both sides of each threshold, explicit units, refusals naming the size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspcore.datasets.families import generate
from graspcore.errors import MeshError
from graspcore.units import (
    PLAUSIBLE_DIAGONAL,
    TYPICAL_DIAGONAL,
    apply_units,
    apply_units_points,
    bbox_diagonal,
    resolve_units,
)

CM_MM = math.sqrt(TYPICAL_DIAGONAL**2 / (0.01 * 0.001))  # 63.2: the cm/mm boundary


@pytest.mark.parametrize(
    ("diagonal", "unit"),
    [
        (0.0101, "m"), (1.49, "m"), (1.5, "m"),          # metres, both ends inside
        (1.51, "cm"), (CM_MM * 0.99, "cm"),               # just above metres: centimetres
        (CM_MM * 1.01, "mm"), (1499.0, "mm"),             # millimetres up to 1.5 m
    ],
)
def test_auto_on_each_side_of_the_thresholds(diagonal: float, unit: str) -> None:
    r = resolve_units(diagonal)
    assert r.unit == unit
    assert r.diagonal_m == pytest.approx(diagonal * r.factor)
    assert PLAUSIBLE_DIAGONAL[0] <= r.diagonal_m <= PLAUSIBLE_DIAGONAL[1]
    assert (r.warning is None) == (unit == "m")


@pytest.mark.parametrize("diagonal", [0.0099, 1e-4, 1501.0, 30_000.0])
def test_auto_refuses_outside_and_names_the_size(diagonal: float) -> None:
    with pytest.raises(MeshError) as err:
        resolve_units(diagonal)
    assert err.value.reason == "implausible_size"
    assert f"{diagonal:.4g}" in str(err.value)


@pytest.mark.parametrize(
    ("units", "diagonal", "ok"),
    [
        ("m", 0.2, True), ("m", 3.0, False), ("m", 0.009, False),
        ("mm", 200.0, True), ("mm", 9.0, False), ("mm", 1600.0, False),
        ("cm", 20.0, True), ("cm", 0.9, False), ("cm", 151.0, False),
        ("in", 8.0, True), ("in", 0.3, False), ("in", 60.0, False),
    ],
)
def test_explicit_units_convert_and_check(units: str, diagonal: float, ok: bool) -> None:
    if ok:
        r = resolve_units(diagonal, units)
        assert r.unit == units and r.warning is None
        assert r.diagonal_m == pytest.approx(diagonal * {"m": 1, "mm": 1e-3, "cm": 1e-2,
                                                        "in": 0.0254}[units])
    else:
        with pytest.raises(MeshError, match="implausible object size") as err:
            resolve_units(diagonal, units)
        assert err.value.reason == "implausible_size"


def test_unknown_units_and_bad_sizes() -> None:
    with pytest.raises(MeshError) as err:
        resolve_units(0.2, "furlong")
    assert err.value.reason == "invalid_units"
    for d in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(MeshError):
            resolve_units(d)


def test_a_mug_in_millimetres_is_scaled_back_with_a_warning() -> None:
    mug = generate("mug").mesh()
    big = mug.transformed(np.diag([1000.0, 1000.0, 1000.0, 1.0]))
    back, r = apply_units(big)
    assert r.unit == "mm" and "millimetres" in (r.warning or "")
    np.testing.assert_allclose(back.vertices, mug.vertices, atol=1e-9)
    same, r = apply_units(mug)
    assert same is mug and r.unit == "m" and not r.scaled
    assert bbox_diagonal(mug.vertices) == pytest.approx(r.diagonal_input)


def test_a_mug_in_centimetres_and_points() -> None:
    mug = generate("mug").mesh()
    pts, r = apply_units_points(np.asarray(mug.vertices) * 100)
    assert r.unit == "cm"
    np.testing.assert_allclose(pts, mug.vertices, atol=1e-12)
