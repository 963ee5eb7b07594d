"""Per-agent reward terms (pure functions). Each term is ≤ 0; their sum is the reward."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sync_env.scenario import RewardWeights

FloatArray = NDArray[np.float64]

REWARD_TERMS = ("tracking", "sync", "effort")


def reward_terms(
    weights: RewardWeights,
    q: FloatArray,
    q0: FloatArray,
    tau: FloatArray,
    nbr_index: NDArray[np.int64],
    nbr_weight: FloatArray,
) -> dict[str, FloatArray]:
    """The weighted, negated reward terms, each of shape (B, m).

    tracking = −w_t ‖q_i − q0‖², sync = −w_s Σ_j a_ij ‖q_i − q_j‖², effort = −w_e ‖τ_i‖².

    Args:
        q: true joint angles (B, m, n), rad; q0: leader (B, n), rad; tau: applied
            torque (B, m, n), N·m; nbr_index: padded neighbours (m, K); nbr_weight:
            their weights, (m, K) or (B, m, K), padding has weight 0.
    """
    track = _sum_of_squares(q - q0[:, None, :])
    diff = q[:, :, None, :] - np.take(q, nbr_index, axis=1)  # (B, m, K, n)
    dist = _sum_of_squares(diff)  # (B, m, K)
    # nbr_weight is (m, K), or (B, m, K) under a switching topology. Summed slot by slot
    # in order, as the numba kernel does, so that both give the same bits for any K.
    sync = nbr_weight[..., 0] * dist[..., 0]
    for k in range(1, nbr_index.shape[1]):
        sync = sync + nbr_weight[..., k] * dist[..., k]
    effort = _sum_of_squares(tau)
    return {
        "tracking": -weights.tracking * track,
        "sync": -weights.sync * sync,
        "effort": -weights.effort * effort,
    }


def _sum_of_squares(x: FloatArray) -> FloatArray:
    """Σ_c x[..., c]², summed in order over the (short) last axis: one array operation
    per component, much faster than np.sum over an axis of length 2, and the same bits
    as the kernels' loops."""
    out = x[..., 0] * x[..., 0]
    for c in range(1, x.shape[-1]):
        out = out + x[..., c] * x[..., c]
    return out


def total_reward(terms: dict[str, FloatArray]) -> FloatArray:
    """Sum the terms in the fixed order of REWARD_TERMS, so info terms add up exactly."""
    return (terms["tracking"] + terms["sync"]) + terms["effort"]
