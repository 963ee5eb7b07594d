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
