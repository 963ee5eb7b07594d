"""Local error signals and the laws' shared terms, from observations only
(docs/theory/index.md §Error signals).

For follower i, with neighbours j (weights a_ij) and pinning gain b_i:

    u_i  = Σ_j a_ij (q_j − q_i) + b_i (q0 − q_i)          ξ_i = −u_i
    ξ̇_i  = −[Σ_j a_ij (q̇_j − q̇_i) + b_i (q̇0 − q̇_i)]
    α_i  = k_i u_i + q̇0,   α̇_i = k_i u̇_i + q̈0,   z_i = q̇_i − α_i

Weights a_ij and b_i are read from the observation (``nbr_weight`` masked by
``nbr_mask``, ``leader_gain``), so the law follows the graph the agent observes. The
leader terms of an unpinned follower are multiplied by b_i = 0, so it never uses q0.
On an aggregated observation (``Scenario.neighbour_obs = "aggregated"``) the same
errors come from the sums: Σ_j a_ij (x_i − x_j) = d_i x_i − Σ_j a_ij x_j, with d_i =
``nbr_degree`` and Σ_j a_ij x_j = ``nbr_q_sum`` / ``nbr_qd_sum``; they equal the padded
ones to rounding (about 1e-16 of d_i |x|), so every law built on them (backstepping,
PD, the RBF law) accepts either layout.

The formulas are written once, elementwise (:func:`consensus_error`,
:func:`virtual_control_terms`, :func:`feedback`), on ``fields[j]``, the observation's
entry j (offsets from :mod:`sync_env.agents.layout`):

- on one agent's observation vector (obs_dim,), they give its scalars (the compiled
  per-arm loops, :func:`sync_env.agents.kernels.arm_loop`);
- on field-major observations (obs_dim, m, B), they give every agent at once, one
  contiguous (m, B) array per entry, with per-follower gains as (m, 1) columns.

Numpy operations over the short axes of (B, m, obs_dim) (a sum over the K slots,
length-2 or length-m inner loops, strided field views) cost several times more per
element, and at large B each strided field read pulls the whole observation array
through the cache.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sync_env.agents.kernels import ArmLaw, Jit
from sync_env.agents.layout import Offsets, offsets, views

from sync_env.observation import ObservationLayout

FloatArray = NDArray[np.float64]


def consensus_error(fields: Any, own: int, nbr: int, nbr_sum: int, leader: int, at: Offsets, c: int) -> Any:
    """Σ_k a_ik (x_c − x_kc) + b_i (x_c − x0_c) for joint c of the signal x whose own
    value starts at entry ``own``, its neighbours' at ``nbr`` (K slots of n joints; in
    an aggregated layout their weighted sum Σ_j a_ij x_j at ``nbr_sum``, n entries) and
    the leader's at ``leader``: ξ_i (x = q) or ξ̇_i (x = q̇). Slot weights are
    ``nbr_weight·nbr_mask`` (padding slots have weight 0). The slots are summed in
    order, which gives the same bits as a numpy sum over the slot axis."""
    x = fields[own + c]
    if at.aggregated:  # d_i x_i − Σ_j a_ij x_j
        s = fields[at.nbr_degree] * x - fields[nbr_sum + c]
    else:
        s = 0.0  # adding the first slot to 0.0 is exact
        for k in range(at.K):
            w = fields[at.nbr_weight + k] * fields[at.nbr_mask + k]
            s = s + w * (x - fields[nbr + k * at.n + c])
    return s + fields[at.leader_gain] * (x - fields[leader + c])


def position_error(fields: Any, at: Offsets, c: int) -> Any:
    """ξ_i of joint c, rad (:func:`consensus_error` of q)."""
    return consensus_error(fields, at.own_q, at.nbr_q, at.nbr_q_sum, at.leader_q, at, c)


def rate_error(fields: Any, at: Offsets, c: int) -> Any:
    """ξ̇_i of joint c, rad/s (:func:`consensus_error` of q̇)."""
    return consensus_error(fields, at.own_qd, at.nbr_qd, at.nbr_qd_sum, at.leader_qd, at, c)


def virtual_control_terms(
    xi: Any, xi_dot: Any, qd: Any, leader_qd: Any, leader_qdd: Any, k: Any
) -> tuple[Any, Any, Any]:
    """(α, α̇, z) elementwise: α = q̇0 − k ξ (rad/s), α̇ = q̈0 − k ξ̇ (rad/s²), z = q̇ − α
    (rad/s); the gain k (1/s) broadcasts against the other arguments."""
    alpha = leader_qd - k * xi
    return alpha, leader_qdd - k * xi_dot, qd - alpha


def feedback(model: Any, coupling: Any, z: Any, p: Any, k_z: Any, damp_first: bool) -> Any:
    """τ = model − p·coupling − k_z·z, N·m: the tail every model-based law shares, with
    ``model`` its estimate of H = M α̇ + C α + g and ``coupling`` ξ_i (or e_i).
    ``damp_first`` subtracts k_z·z before p·coupling (the paper variant's order of
    eq. 9); the order is kept because it changes the last bit."""
    if damp_first:
        return (model - k_z * z) - p * coupling
    return (model - p * coupling) - k_z * z


def local_error_terms(fields: Any, gains: Any, out: Any, at: Offsets) -> None:
    """The elementwise law (:class:`sync_env.agents.kernels.ArmLaw`) of the local errors: writes
    ξ_i to ``out[0:n]`` and ξ̇_i to ``out[n:2n]``; it has no gains."""
    for c in range(at.n):
        out[c] = position_error(fields, at, c)
        out[at.n + c] = rate_error(fields, at, c)


# consensus_error stays a call (called several times per law; see kernels.Jit)
JIT = Jit(
    inline=(position_error, rate_error, virtual_control_terms, feedback),
    calls=(consensus_error,),
    modules=(__name__,),
)


def law_jit(*inline: Any, modules: tuple[str, ...] = ()) -> Jit:
    """This module's :data:`JIT` extended by a law module's own functions and sources."""
    return Jit((*JIT.inline, *inline), JIT.calls, (*JIT.modules, *modules))


@dataclass(frozen=True)
class LocalErrors:
    """Observed state and neighbourhood errors, every array (B, m, n)."""

    q: FloatArray  # own joint angles, rad
    qd: FloatArray  # own joint velocities, rad/s
    xi: FloatArray  # ξ = −u, local neighbourhood position error, rad
    xi_dot: FloatArray  # ξ̇, its rate, rad/s
    leader_qd: FloatArray  # q̇0 as observed (0 where not received), rad/s
    leader_qdd: FloatArray  # q̈0 as observed (0 where not received), rad/s²


class LocalErrorsLaw:
    """``errors(obs) -> LocalErrors`` for observations (B, m, obs_dim) of ``layout``, on
    the compiled loop (``compiled``) or numpy: the same bits."""

    def __init__(self, layout: ObservationLayout, compiled: bool) -> None:
        self.layout = layout
        self._law = ArmLaw(local_error_terms, 2 * layout.n_dof, offsets(layout), JIT, compiled)
        self._no_gains = np.empty((0, 0))

    def __call__(self, obs: NDArray[np.floating]) -> LocalErrors:
        n = self.layout.n_dof
        if self._no_gains.shape[0] != obs.shape[1]:
            self._no_gains = np.empty((obs.shape[1], 0))
        both = self._law(obs, self._no_gains)  # (B, m, 2n): ξ then ξ̇
        q, qd, leader_qd, leader_qdd = views(self.layout, obs, "own_q", "own_qd", "leader_qd", "leader_qdd")
        return LocalErrors(q, qd, both[..., :n], both[..., n:], leader_qd, leader_qdd)


def virtual_control(err: LocalErrors, k: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(α, α̇, z), each (B, m, n), for per-follower gains k (m,), 1/s.

    α = −k ξ + q̇0 (rad/s), α̇ = −k ξ̇ + q̈0 (rad/s²), z = q̇ − α (rad/s).
    """
    return virtual_control_terms(err.xi, err.xi_dot, err.qd, err.leader_qd, err.leader_qdd, k[:, None])


def matvec(A: FloatArray, x: FloatArray) -> FloatArray:
    """Batched A x for A (..., n, n) and x (..., n)."""
    return np.matmul(A, x[..., None])[..., 0]
