"""The array type aliases every module uses (shapes and units go in names and docstrings)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
"""float64 arrays: physics, rewards, parameters."""
ObsArray = NDArray[np.floating]
"""Observations and learned actions: float32 or float64 (``obs_dtype``)."""
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]


def plain(a: NDArray[np.floating]) -> FloatArray:
    """``a`` as a writeable C-contiguous float64 array (a copy only when it is not one), so
    each compiled kernel is compiled for one array type."""
    if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64, order="C")
