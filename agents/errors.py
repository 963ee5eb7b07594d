"""Local error signals of DESIGN.md §2, computed from observations only (pure, batched).

For follower i, with neighbours j (weights a_ij) and pinning gain b_i:

    u_i  = Σ_j a_ij (q_j − q_i) + b_i (q0 − q_i)          ξ_i = −u_i
    ξ̇_i  = −[Σ_j a_ij (q̇_j − q̇_i) + b_i (q̇0 − q̇_i)]
    α_i  = k_i u_i + q̇0,   α̇_i = k_i u̇_i + q̈0,   z_i = q̇_i − α_i

Weights a_ij and b_i are read from the observation (``nbr_weight`` masked by
``nbr_mask``, ``leader_gain``), so the law follows the graph the agent observes. The
leader terms of an unpinned follower are multiplied by b_i = 0, so it never uses q0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sync_env.observation import ObservationLayout

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class LocalErrors:
    """Observed state and neighbourhood errors, every array (B, m, n)."""

    q: FloatArray  # own joint angles, rad
    qd: FloatArray  # own joint velocities, rad/s
    xi: FloatArray  # ξ = −u, local neighbourhood position error, rad
    xi_dot: FloatArray  # ξ̇, its rate, rad/s
    leader_qd: FloatArray  # q̇0 as observed (0 where not received), rad/s
    leader_qdd: FloatArray  # q̈0 as observed (0 where not received), rad/s²


def local_errors(layout: ObservationLayout, obs: FloatArray) -> LocalErrors:
    """ξ and ξ̇ of every follower from observations (B, m, obs_dim)."""
    get = layout.get
    q, qd = get(obs, "own_q"), get(obs, "own_qd")
    w = (get(obs, "nbr_weight") * get(obs, "nbr_mask"))[..., None]  # (B, m, K, 1)
    b = get(obs, "leader_gain")  # (B, m, 1)
    q0, qd0 = get(obs, "leader_q"), get(obs, "leader_qd")
    # Σ_j a_ij (x_i − x_j) + b_i (x_i − x0): padding slots have weight 0
    xi = np.sum(w * (q[:, :, None, :] - get(obs, "nbr_q")), axis=2) + b * (q - q0)
    xi_dot = np.sum(w * (qd[:, :, None, :] - get(obs, "nbr_qd")), axis=2) + b * (qd - qd0)
    return LocalErrors(q=q, qd=qd, xi=xi, xi_dot=xi_dot, leader_qd=qd0, leader_qdd=get(obs, "leader_qdd"))


def virtual_control(err: LocalErrors, k: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(α, α̇, z), each (B, m, n), for per-follower gains k (m,), 1/s.

    α = −k ξ + q̇0 (rad/s), α̇ = −k ξ̇ + q̈0 (rad/s²), z = q̇ − α (rad/s).
    """
    kk = k[:, None]
    alpha = err.leader_qd - kk * err.xi
    alpha_dot = err.leader_qdd - kk * err.xi_dot
    return alpha, alpha_dot, err.qd - alpha


def matvec(A: FloatArray, x: FloatArray) -> FloatArray:
    """Batched A x for A (..., n, n) and x (..., n)."""
    return np.matmul(A, x[..., None])[..., 0]
