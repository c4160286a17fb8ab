"""Shared array type aliases (shapes are stated in each function's docstring)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Float32Array = NDArray[np.float32]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def readonly(array: np.ndarray) -> np.ndarray:
    """Return ``array`` (not a copy) marked read-only, for frozen results."""
    array.setflags(write=False)
    return array
