"""Local error signals of DESIGN.md §2, computed from observations only (pure, batched).

For follower i, with neighbours j (weights a_ij) and pinning gain b_i:

    u_i  = Σ_j a_ij (q_j − q_i) + b_i (q0 − q_i)          ξ_i = −u_i
    ξ̇_i  = −[Σ_j a_ij (q̇_j − q̇_i) + b_i (q̇0 − q̇_i)]
    α_i  = k_i u_i + q̇0,   α̇_i = k_i u̇_i + q̈0,   z_i = q̇_i − α_i

Weights a_ij and b_i are read from the observation (``nbr_weight`` masked by
``nbr_mask``, ``leader_gain``), so the law follows the graph the agent observes. The
leader terms of an unpinned follower are multiplied by b_i = 0, so it never uses q0.

The formulas are written once, elementwise (:func:`consensus_error`,
:func:`virtual_control_terms`), on ``fields[j]``, the observation's entry j:

- on one agent's observation vector (obs_dim,), they give its scalars (the compiled
  per-arm loops of :mod:`agents.kernels`);
- on :func:`field_major` observations (obs_dim, m, B), they give every agent at once,
  one contiguous (m, B) array per entry, with per-follower gains as (m, 1) columns.

Numpy operations over the short axes of (B, m, obs_dim) (a sum over the K slots,
length-2 or length-m inner loops, strided field views) cost several times more per
element, and at large B each strided field read pulls the whole observation array
through the cache.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from agents import kernels
from sync_env.observation import ObservationLayout

FloatArray = NDArray[np.float64]


class Offsets(NamedTuple):
    """Where the fields the laws read start in the flat observation vector."""

    own_q: int
    own_qd: int
    leader_q: int
    leader_qd: int
    leader_qdd: int
    leader_gain: int
    nbr_q: int
    nbr_qd: int
    nbr_weight: int
    nbr_mask: int


@functools.cache
def offsets(layout: ObservationLayout) -> Offsets:
    """The field offsets of ``layout`` (cached: layouts are frozen)."""
    return Offsets(*(layout.slice(name).start for name in Offsets._fields))


def field_major(obs: NDArray[np.floating], out: FloatArray | None = None) -> FloatArray:
    """Observations (B, m, obs_dim), float32 or float64, as a float64 copy with the
    axes reversed, (obs_dim, m, B): each entry is one contiguous (m, B) block.

    ``out``: a buffer to reuse when it has that shape (a controller keeps one: at large
    B a fresh multi-megabyte array per call costs more in page faults than the copy).
    """
    if out is None or out.shape != obs.shape[::-1]:
        out = np.empty(obs.shape[::-1])
    out[...] = obs.T
    return out


def column(values: FloatArray) -> FloatArray:
    """Per-follower values (m,) as an (m, 1) column, to broadcast against (m, B)."""
    return values[:, None]


def consensus_error(fields: Any, own: int, nbr: int, leader: int, at: Offsets, K: int, n: int, c: int) -> Any:
    """Σ_k a_ik (x_c − x_kc) + b_i (x_c − x0_c) for joint c of the signal x whose own
    value starts at entry ``own``, its neighbours' at ``nbr`` (K slots of n joints) and
    the leader's at ``leader``: ξ_i (x = q) or ξ̇_i (x = q̇). Slot weights are
    ``nbr_weight·nbr_mask`` (padding slots have weight 0). The slots are summed in
    order, which gives the same bits as a numpy sum over the slot axis."""
    x = fields[own + c]
    s = 0.0  # adding the first slot to 0.0 is exact
    for k in range(K):
        w = fields[at.nbr_weight + k] * fields[at.nbr_mask + k]
        s = s + w * (x - fields[nbr + k * n + c])
    return s + fields[at.leader_gain] * (x - fields[leader + c])


def virtual_control_terms(
    xi: Any, xi_dot: Any, qd: Any, leader_qd: Any, leader_qdd: Any, k: Any
) -> tuple[Any, Any, Any]:
    """(α, α̇, z) elementwise: α = q̇0 − k ξ (rad/s), α̇ = q̈0 − k ξ̇ (rad/s²), z = q̇ − α
    (rad/s); the gain k (1/s) broadcasts against the other arguments."""
    alpha = leader_qd - k * xi
    return alpha, leader_qdd - k * xi_dot, qd - alpha


@dataclass(frozen=True)
class LocalErrors:
    """Observed state and neighbourhood errors, every array (B, m, n)."""

    q: FloatArray  # own joint angles, rad
    qd: FloatArray  # own joint velocities, rad/s
    xi: FloatArray  # ξ = −u, local neighbourhood position error, rad
    xi_dot: FloatArray  # ξ̇, its rate, rad/s
    leader_qd: FloatArray  # q̇0 as observed (0 where not received), rad/s
    leader_qdd: FloatArray  # q̈0 as observed (0 where not received), rad/s²


def errors_loop(at: Offsets, K: int, n: int) -> Callable[..., None]:
    """The compiled form of :func:`consensus_error` over every arm and joint (see
    :mod:`agents.kernels`): ``errors(obs, xi, xi_dot)`` writes ξ and ξ̇ (B, m, n) for
    observations (B, m, obs_dim)."""

    def errors(obs, xi, xi_dot):  # type: ignore[no-untyped-def]
        row = np.empty(obs.shape[2])  # one arm's observation, in float64
        for b in range(obs.shape[0]):
            for i in range(obs.shape[1]):
                for j in range(obs.shape[2]):
                    row[j] = obs[b, i, j]
                for c in range(n):
                    xi[b, i, c] = consensus_error(row, at.own_q, at.nbr_q, at.leader_q, at, K, n, c)
                    xi_dot[b, i, c] = consensus_error(row, at.own_qd, at.nbr_qd, at.leader_qd, at, K, n, c)

    return errors


def local_errors(layout: ObservationLayout, obs: FloatArray) -> LocalErrors:
    """ξ and ξ̇ of every follower from observations (B, m, obs_dim)."""
    return _local_errors(layout, obs, kernels.available())


def _local_errors(layout: ObservationLayout, obs: FloatArray, compiled: bool) -> LocalErrors:
    """:func:`local_errors` with the compiled loop (numba) or on numpy: the same bits."""
    at, K, n = offsets(layout), layout.max_degree, layout.n_dof
    xi = np.empty((*obs.shape[:2], n))
    xi_dot = np.empty_like(xi)
    if compiled:
        kernels.kernel(errors_loop, at, K, n)(np.ascontiguousarray(obs), xi, xi_dot)
    else:
        fields = field_major(obs)
        for c in range(n):
            xi[..., c] = consensus_error(fields, at.own_q, at.nbr_q, at.leader_q, at, K, n, c).T
            xi_dot[..., c] = consensus_error(fields, at.own_qd, at.nbr_qd, at.leader_qd, at, K, n, c).T
    get = layout.get
    return LocalErrors(
        q=get(obs, "own_q"),
        qd=get(obs, "own_qd"),
        xi=xi,
        xi_dot=xi_dot,
        leader_qd=get(obs, "leader_qd"),
        leader_qdd=get(obs, "leader_qdd"),
    )


def virtual_control(err: LocalErrors, k: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(α, α̇, z), each (B, m, n), for per-follower gains k (m,), 1/s.

    α = −k ξ + q̇0 (rad/s), α̇ = −k ξ̇ + q̈0 (rad/s²), z = q̇ − α (rad/s).
    """
    return virtual_control_terms(err.xi, err.xi_dot, err.qd, err.leader_qd, err.leader_qdd, k[:, None])


def matvec(A: FloatArray, x: FloatArray) -> FloatArray:
    """Batched A x for A (..., n, n) and x (..., n)."""
    return np.matmul(A, x[..., None])[..., 0]
