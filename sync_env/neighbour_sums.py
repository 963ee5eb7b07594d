"""The aggregated neighbour mode: sums over the graph's arcs, O(m + E) per step.

With ``Scenario(neighbour_obs="aggregated")`` follower i observes, in place of one slot
per neighbour, Σ_j a_ij q_j, Σ_j a_ij q̇_j, its weighted degree Σ_j a_ij and its
neighbour count (:mod:`sync_env.observation`), and the reward's sync term
Σ_j a_ij ‖q_i − q_j‖² is summed over the same arcs. The arcs are the CSR tables of
:class:`sync_env.arcs.NeighbourArcs` (2E arcs grouped by receiver, each receiver's
senders in increasing order, the order of its padded slots), so a star of 1000
followers costs its 1998 arcs, not 1000 × 999 slots.

Every sum runs over a receiver's arcs in order, starting from 0.0: the numpy functions
(``np.bincount`` adds in input order) and the compiled loops give the same bits, and
the reward's sync sums are bit for bit those of the padded slots (padding adds an exact
0). The aggregated observations and features agree with the padded ones to rounding
(ξ_i = d_i q_i − Σ_j a_ij q_j is a different order of operations from Σ_j a_ij (q_i − q_j)).

With a channel (noise, delay or packet loss) the sums are over what each follower
actually received: the channel delivers per link, in padded slots, and
:func:`received_sums` adds them up (O(m K) then, as the channel itself is).

The compiled kernels (numba, the ``fast`` extra) are built with
:func:`sync_env.kernels.compiler`, the disk cache keyed on this file's source too.
"""

from __future__ import annotations

import functools
import sys
from typing import Any

import numpy as np

from sync_env import kernels
from sync_env.arcs import NeighbourArcs
from sync_env.arrays import FloatArray, IntArray

AGGREGATED_OBSERVATION_FIELDS = (
    "own_q", "own_qd", "leader_q", "leader_qd", "leader_qdd", "leader_mask", "leader_gain",
    "nbr_q_sum", "nbr_qd_sum", "nbr_degree", "nbr_count",
)  # fmt: skip
"""The fields the aggregated observation kernel writes, in the order of its ``starts``."""

AGGREGATED_FEATURE_INPUTS = (
    "own_q", "own_qd", "leader_q", "leader_qd", "leader_qdd", "leader_mask", "leader_gain",
    "nbr_q_sum", "nbr_qd_sum", "nbr_degree",
)  # fmt: skip
"""The fields the aggregated feature kernel reads, in the order of its ``starts``."""


# ----------------------------------------------------------------------------- numpy


def _per_receiver(rows: IntArray, values: FloatArray, m: int) -> FloatArray:
    """Σ over each receiver's arcs of ``values`` (B, A), in arc order: (B, m)."""
    B = values.shape[0]
    bins = (np.arange(B, dtype=np.int64)[:, None] * m + rows[None, :]).ravel()
    return np.bincount(bins, weights=values.ravel(), minlength=B * m).reshape(B, m)


def neighbour_sums(
    q: FloatArray, qd: FloatArray, arcs: NeighbourArcs, weight: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(Σ_j a_ij q_j (B, m, n) rad, Σ_j a_ij q̇_j (B, m, n) rad/s) over the arcs, from
    the states q, q̇ (B, m, n) and the arc weights ``weight`` (1 or B, A) in force."""
    B, m, n = q.shape
    q_sum, qd_sum = np.empty(q.shape), np.empty(q.shape)
    sent_q, sent_qd = q[:, arcs.indices], qd[:, arcs.indices]  # (B, A, n)
    w = np.broadcast_to(weight, (B, weight.shape[-1]))
    for c in range(n):
        q_sum[..., c] = _per_receiver(arcs.rows, w * sent_q[..., c], m)
        qd_sum[..., c] = _per_receiver(arcs.rows, w * sent_qd[..., c], m)
    return q_sum, qd_sum


def sync_sums(q: FloatArray, arcs: NeighbourArcs, weight: FloatArray) -> FloatArray:
    """Σ_j a_ij ‖q_i − q_j‖² (B, m), rad², over the arcs (the reward's sync term; each
    difference squared directly, no expansion that cancels), for q (B, m, n) and the
    arc weights (1 or B, A) in force."""
    m, n = q.shape[1:]
    diff = q[:, arcs.rows] - q[:, arcs.indices]  # (B, A, n)
    dist = diff[..., 0] * diff[..., 0]
    for c in range(1, n):
        dist = dist + diff[..., c] * diff[..., c]
    return _per_receiver(arcs.rows, np.broadcast_to(weight, dist.shape) * dist, m)


def received_sums(
    nbr_q: FloatArray, nbr_qd: FloatArray, weight: FloatArray, mask: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(Σ_k w_k x_k for x = the received q_j, q̇_j) over the padded slots of a channel's
    deliveries nbr_q, nbr_qd (B, m, K, n), w = weight·mask ((·, m, K)), in slot order:
    each (B, m, n)."""
    w = (weight * mask)[..., None]
    if w.ndim == 3:
        w = w[None]
    q_sum, qd_sum = np.zeros(nbr_q.shape[:2] + nbr_q.shape[3:]), np.zeros(nbr_q.shape[:2] + nbr_q.shape[3:])
    for k in range(nbr_q.shape[2]):
        q_sum = q_sum + w[:, :, k] * nbr_q[:, :, k]
        qd_sum = qd_sum + w[:, :, k] * nbr_qd[:, :, k]
    return q_sum, qd_sum


# ----------------------------------------------------------------------------- kernels
# Plain loops, compiled by ``load``. B envs, m followers, n joints, A arcs; the weight,
# degree and count tables have a leading axis of 1 (fixed graph) or B (each env's graph
# in force under a switching topology).


def aggregated_observation_loop(n: int, starts: tuple[int, ...]):  # type: ignore[no-untyped-def]
    """The aggregated observation kernel for n joints and the layout whose
    AGGREGATED_OBSERVATION_FIELDS start at ``starts``:

    ``observations(q, qd, indptr, indices, weight, degree, count, q0, qd0, qdd0,
    leader_mask, leader_gain, out)``: q, q̇ (B, m, n); the arcs' indptr (m + 1,),
    indices (A,), weight (·, A), degree and count (·, m); q0, q̇0, q̈0 (B, n);
    leader_mask (·, m, 3), leader_gain (·, m); out (B, m, dim). The same values as
    :func:`neighbour_sums` and :func:`sync_env.observation.build_aggregated_observations`.
    """
    s_q, s_qd, s_l0, s_l1, s_l2, s_lm, s_lg, s_sq, s_sqd, s_deg, s_cnt = starts

    def observations(
        q, qd, indptr, indices, weight, degree, count, q0, qd0, qdd0, leader_mask, leader_gain, out
    ):  # type: ignore[no-untyped-def]
        shared = weight.shape[0] == 1
        acc = np.empty(2 * n)  # the sums in float64 (out may be float32), one pass over the arcs
        for b in range(q.shape[0]):
            g = 0 if shared else b
            for i in range(q.shape[1]):
                for c in range(2 * n):
                    acc[c] = 0.0
                for e in range(indptr[i], indptr[i + 1]):
                    j, w = indices[e], weight[g, e]
                    for c in range(n):
                        acc[c] += w * q[b, j, c]
                        acc[n + c] += w * qd[b, j, c]
                for c in range(n):
                    out[b, i, s_q + c] = q[b, i, c]
                    out[b, i, s_qd + c] = qd[b, i, c]
                    out[b, i, s_l0 + c] = q0[b, c] * leader_mask[g, i, 0]
                    out[b, i, s_l1 + c] = qd0[b, c] * leader_mask[g, i, 1]
                    out[b, i, s_l2 + c] = qdd0[b, c] * leader_mask[g, i, 2]
                    out[b, i, s_sq + c] = acc[c]
                    out[b, i, s_sqd + c] = acc[n + c]
                for c in range(3):
                    out[b, i, s_lm + c] = leader_mask[g, i, c]
                out[b, i, s_lg] = leader_gain[g, i]
                out[b, i, s_deg] = degree[g, i]
                out[b, i, s_cnt] = count[g, i]

    return observations


def aggregated_feature_loop(n: int, starts: tuple[int, ...]):  # type: ignore[no-untyped-def]
    """The learning-feature kernel of an aggregated layout: ``features(out)`` fills the
    feature fields of every row of ``out`` (B, m, dim) from its other fields, with the
    formulas and order of :func:`sync_env.observation.write_features` (ξ_i = d_i q_i −
    Σ_j a_ij q_j + b_i (q_i − q0)). ``starts``: those of AGGREGATED_FEATURE_INPUTS,
    then of observation.FEATURE_FIELDS."""
    s_q, s_qd, s_l0, s_l1, s_l2, s_lm, s_lg, s_sq, s_sqd, s_deg = starts[:10]
    fields = (*starts[10:], s_l2)  # FEATURE_FIELDS' starts, then the leader q̈0's

    def features(out):  # type: ignore[no-untyped-def]
        for b in range(out.shape[0]):
            for i in range(out.shape[1]):
                gain = np.float64(out[b, i, s_lg])
                has_q0 = np.float64(out[b, i, s_lm])
                gain_q = gain * has_q0
                gain_qd = gain * np.float64(out[b, i, s_lm + 1])
                degree = np.float64(out[b, i, s_deg])
                for c in range(n):
                    q = np.float64(out[b, i, s_q + c])
                    qd = np.float64(out[b, i, s_qd + c])
                    q0 = np.float64(out[b, i, s_l0 + c])
                    qd0 = np.float64(out[b, i, s_l1 + c])
                    xi = (degree * q - np.float64(out[b, i, s_sq + c])) + gain_q * (q - q0)
                    xi_rate = (degree * qd - np.float64(out[b, i, s_sqd + c])) + gain_qd * (qd - qd0)
                    e = has_q0 * (q - q0)
                    kernels.feature_entries(out, b, i, c, fields, q, qd, qd0, xi, xi_rate, e)

    return features


def arc_rewards(  # type: ignore[no-untyped-def]
    q, q_applied, q0, tau, params, indptr, indices, weight, degree, w_track, w_sync, w_effort, floor,
    log_norm, effort_norm, effort_ratio, out,
):  # fmt: skip
    """The two-link arm's log-shaped reward terms with the sync term summed over the
    arcs: out[0..2] = tracking, sync, effort, each (B, m). Arguments as
    :func:`sync_env.kernels.reward_loop`'s, the K slots replaced by the arcs (indptr,
    indices, weight (·, A)) and the degree table (·, m); the formulas and order of
    :func:`sync_env.reward.reward_terms` (log shape)."""
    shared_w = weight.shape[0] == 1
    shared_p = params.shape[0] == 1
    for b in range(q.shape[0]):
        g = 0 if shared_w else b
        pb = 0 if shared_p else b
        for i in range(q.shape[1]):
            weighted = 0.0
            for e in range(indptr[i], indptr[i + 1]):
                j = indices[e]
                e0 = q[b, i, 0] - q[b, j, 0]
                e1 = q[b, i, 1] - q[b, j, 1]
                weighted += weight[g, e] * (e0 * e0 + e1 * e1)
            out[0, b, i], out[1, b, i], out[2, b, i] = kernels.arm_reward_terms(
                q[b, i, 0], q[b, i, 1], q0[b, 0], q0[b, 1], weighted, degree[g, i],
                q_applied[b, i, 0], q_applied[b, i, 1], tau[b, i, 0], tau[b, i, 1],
                params[pb, i, 0], params[pb, i, 1], params[pb, i, 2], params[pb, i, 3], params[pb, i, 4],
                w_effort, effort_norm, effort_ratio[0], effort_ratio[1],
            )  # fmt: skip
    kernels.log_reward_terms(out, w_track, w_sync, floor, log_norm)


class AggregatedKernels:
    """The compiled kernels of the aggregated mode; the layout-specialised ones are
    built per (n, starts) on first request."""

    def __init__(self, compile_fn: Any) -> None:
        self._compile = compile_fn
        self.rewards = compile_fn(arc_rewards)
        self._specialised: dict[tuple[Any, ...], Any] = {}

    def observations(self, n: int, starts: tuple[int, ...]) -> Any:
        """The observation kernel for this layout (see :func:`aggregated_observation_loop`)."""
        key = ("observations", n, tuple(int(s) for s in starts))
        if key not in self._specialised:
            self._specialised[key] = self._compile(aggregated_observation_loop(*key[1:]))
        return self._specialised[key]

    def features(self, n: int, starts: tuple[int, ...]) -> Any:
        """The feature kernel for this layout (see :func:`aggregated_feature_loop`)."""
        key = ("features", n, tuple(int(s) for s in starts))
        if key not in self._specialised:
            self._specialised[key] = self._compile(aggregated_feature_loop(*key[1:]))
        return self._specialised[key]


@functools.cache
def load() -> AggregatedKernels | None:
    """The compile-on-first-call kernels, or None without the JIT (as :func:`sync_env.kernels.load`)."""
    if kernels.load() is None:  # it also registers the inlined robot, reward and symlog functions
        return None
    compile_fn, _status = kernels.compiler(modules=(sys.modules[__name__],))
    return AggregatedKernels(compile_fn)


__all__ = [
    "AGGREGATED_FEATURE_INPUTS",
    "AGGREGATED_OBSERVATION_FIELDS",
    "AggregatedKernels",
    "load",
    "neighbour_sums",
    "received_sums",
    "sync_sums",
]
