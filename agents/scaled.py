"""A team policy with its torque multiplied by a constant: a controlled way to make a
law slightly worse (``ScaledPolicy(law, 0.99)`` leaves 1% of every torque out), used
to check that the env's return ranks precision as the control objective does."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class ScaledPolicy:
    """``policy`` with every torque multiplied by ``factor``.

    Args:
        policy: a batched team policy, obs (B, m, dim) -> torques (B, m, n) in N·m.
        factor: the multiplier (dimensionless, finite).
    """

    def __init__(self, policy: Any, factor: float) -> None:
        if not np.isfinite(factor):
            raise ValueError(f"factor must be a finite number, got {factor!r}")
        self.policy, self.factor = policy, float(factor)

    def reset(self, **kwargs: Any) -> None:
        """Reset the wrapped policy (``num_envs=`` or ``mask=``), if it has state."""
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset(**kwargs)

    def __call__(self, obs: FloatArray) -> FloatArray:
        return self.factor * np.asarray(self.policy(obs), dtype=np.float64)
