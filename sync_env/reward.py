"""The per-agent reward: its configuration and the pure functions that compute it.

Two shapes, chosen by :attr:`Reward.shape`:

``"log"`` (the default) encodes the control objective, precise tracking and
synchronisation, on a bounded per-step scale. Each term is a cost in [0, 1]:

    c(x)      = min(1, log(1 + (x/ε)²) / log(1 + (E/ε)²))     ε = error_floor, E = error_ceiling
    tracking  = c(‖q_i − q0‖)                                  rad
    sync      = c(√(Σ_j a_ij ‖q_i − q_j‖² / Σ_j a_ij))          rad (weighted RMS distance; 0 alone)
    effort    = min(1, Σ_k ((τ_ik − g_ik(q_i)) / τ_s,k)² / n)    τ_s,k = effort_scale, N·m

    r_i = −(w_t·tracking + w_s·sync + w_e·effort) / (w_t + w_s + w_e)  ∈ [−1, 0]

c costs the same for every decade of error between ε and E (a log shape, as
safe-control-gym's exponential cost resolves small errors), so the reward separates
1e-2 from 1e-3 from 1e-4 rad; a quadratic is flat there. Effort is charged on the
torque beyond the static load g_i(q_i) of the true plant at the state the torque was
applied in, so holding an arm up costs nothing. τ_s is per joint when the scenario's
torque limits are (a wrist's 28 N·m counts as much as a shoulder's 150); with one τ_s
on every joint the term is ‖τ_i − g_i‖² / (n τ_s²), computed in those same bits (see
:func:`effort_normaliser`).

``"quadratic"`` is round one's reward, kept for comparison: r_i = −(w_t ‖q_i − q0‖² +
w_s Σ_j a_ij ‖q_i − q_j‖² + w_e ‖τ_i‖²). It is unbounded, charges holding the arms up
(84% of backstepping's return on ``rl``) and has no divergence charge: under it a
policy can gain by diverging, which is why it is not the default.

Divergence (the env's termination) adds a fifth term, ``divergence``, on the step it
happens, for the log shape: −(N + 1) with N = max(steps left in the episode counting
this one, 1 / (1 − γ)), γ = ``discount``. A continuation costs at most 1 per step, so
at most the steps left undiscounted and at most 1 / (1 − γ) discounted (bootstrapped
past the horizon too): ending the episode by diverging is strictly worse than any
continuation, for every client, with no wrapper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from sync_env.arrays import FloatArray
from sync_env.fastmath import log1p

RewardShape = Literal["log", "quadratic"]

REWARD_TERMS = ("tracking", "sync", "effort", "divergence")
"""The built-in task's terms, in the order they are summed (a task with other terms
reports its own: ``core.reward_term_names``)."""

REWARD_INFO_KEYS = tuple(f"reward_{term}" for term in REWARD_TERMS)
"""Their keys in an agent's ``info`` (flat floats, so every client can tensorise them)."""


@dataclass(frozen=True)
class Reward:
    """How the per-agent reward is computed (see the module docstring for the formulas).

    Args:
        shape: "log" (default: bounded, resolves small errors, effort beyond gravity) or
            "quadratic" (round one's, for comparison).
        tracking: weight of the tracking term w_t (dimensionless for "log", 1/rad² for
            "quadratic").
        sync: weight of the synchronisation term w_s (as ``tracking``).
        effort: weight of the effort term w_e (dimensionless for "log", 1/(N·m)² for
            "quadratic").
        error_floor: ε, rad ("log"): errors below it cost ≈ (x/ε)² / log(1 + (E/ε)²),
            errors above it cost log-linearly.
        error_ceiling: E, rad ("log"): errors at or beyond it cost the full 1.
        effort_scale: τ_s, N·m ("log"): a torque beyond the static load of τ_s on every
            joint costs the full 1. None: the scenario's torque limit on each joint.
        discount: γ in (0, 1) ("log"): the discount the divergence charge is sized for.
    """

    shape: RewardShape = "log"
    tracking: float = 1.0
    sync: float = 0.5
    effort: float = 0.1
    error_floor: float = 1e-5
    error_ceiling: float = math.pi
    effort_scale: float | None = None
    discount: float = 0.99

    def __post_init__(self) -> None:
        if self.shape not in ("log", "quadratic"):
            raise ValueError(f"Reward.shape must be 'log' or 'quadratic', got {self.shape!r}")
        for name in ("tracking", "sync", "effort"):
            _check_number(name, getattr(self, name), minimum=0.0, strict=False)
        if self.tracking + self.sync + self.effort <= 0:
            raise ValueError("Reward: at least one of tracking, sync and effort must be > 0")
        _check_number("error_floor", self.error_floor, minimum=0.0, strict=True)
        _check_number("error_ceiling", self.error_ceiling, minimum=0.0, strict=True)
        if not self.error_ceiling > self.error_floor:
            raise ValueError(
                f"Reward.error_ceiling ({self.error_ceiling!r} rad) must be > "
                f"error_floor ({self.error_floor!r} rad)"
            )
        if self.error_ceiling / self.error_floor > 1e100:  # (E/ε)² must stay a finite float
            raise ValueError(
                f"Reward.error_ceiling / error_floor must be at most 1e100, got "
                f"{self.error_ceiling!r} / {self.error_floor!r}"
            )
        if self.effort_scale is not None:
            _check_number("effort_scale", self.effort_scale, minimum=0.0, strict=True)
            if not 1e-9 <= self.effort_scale <= 1e30:  # n τ_s² must be a positive finite float
                raise ValueError(
                    f"Reward.effort_scale must be in [1e-9, 1e30] N·m, got {self.effort_scale!r}"
                )
        _check_number("discount", self.discount, minimum=0.0, strict=True)
        if self.discount >= 1:
            raise ValueError(f"Reward.discount must be in (0, 1), got {self.discount!r}")

    @property
    def log_norm(self) -> float:
        """log(1 + (E/ε)²), the log shape's normaliser."""
        return math.log1p((self.error_ceiling / self.error_floor) ** 2)

    def divergence_charge(self, steps_left: NDArray[np.int64], worst_cost: float = 1.0) -> FloatArray:
        """The (negative) divergence term for envs that diverged with ``steps_left``
        control steps of the episode still to run, counting the current one (B,), when
        a continuing step costs at most ``worst_cost`` (1 for the built-in terms; a
        task's extra terms add their own worst cost)."""
        if self.shape == "quadratic":
            return np.zeros(steps_left.shape)
        horizon = np.maximum(steps_left.astype(np.float64), 1.0 / (1.0 - self.discount))
        if worst_cost != 1.0:  # x·1 is x: the built-in task keeps its bits
            horizon = horizon * worst_cost
        return -(horizon + 1.0)


def _check_number(name: str, value: object, minimum: float, strict: bool) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"Reward.{name} must be a finite number, got {value!r}")
    if value < minimum or (strict and value == minimum):
        raise ValueError(f"Reward.{name} must be {'>' if strict else '>='} {minimum:g}, got {value!r}")


def log_cost(x, floor, log_norm):  # type: ignore[no-untyped-def]
    """c(x) = min(1, log(1 + (x/ε)²) / log(1 + (E/ε)²)) for error magnitudes x ≥ 0 (rad),
    with ε = ``floor`` and ``log_norm`` = log(1 + (E/ε)²) (:meth:`Reward.log_norm`).

    Elementwise on scalars or arrays, so that one formula serves numpy and the compiled
    reward kernel of :mod:`sync_env.kernels` alike (with the branch-free
    :func:`sync_env.fastmath.log1p`, so both give the same bits)."""
    r = x / floor
    return np.minimum(log1p(r * r) / log_norm, 1.0)


def effort_normaliser(effort_scale: FloatArray) -> tuple[float, FloatArray]:
    """(n τ_ref², r (n,)) for the per-joint effort scales τ_s (n,) N·m: τ_ref = max_k
    τ_s,k and r_k = τ_ref / τ_s,k, so that ‖(τ − g)·r‖² / (n τ_ref²) = Σ_k ((τ_k − g_k) /
    τ_s,k)² / n. r_k is exactly 1 where τ_s,k = τ_ref, and x·1 is x, so one τ_s on every
    joint gives the bits of ‖τ − g‖² / (n τ_s²); the numpy path and the kernels both
    use this."""
    scale = np.asarray(effort_scale, dtype=np.float64).reshape(-1)
    ref = float(scale.max())
    return scale.shape[0] * ref * ref, np.ascontiguousarray(ref / scale)


def reward_terms(
    spec: Reward,
    q: FloatArray,
    q0: FloatArray,
    tau: FloatArray,
    static_load: FloatArray,
    nbr_index: NDArray[np.int64] | None,
    nbr_weight: FloatArray | None,
    effort: tuple[float, FloatArray],
    sync_sums: tuple[FloatArray, FloatArray] | None = None,
) -> dict[str, FloatArray]:
    """The reward's terms except ``divergence``, each (B, m) and ≤ 0.

    Sums run in order over joints and neighbour slots, as the compiled kernel's loops
    do, so that both give the same bits.

    Args:
        spec: the reward's configuration.
        q: true joint angles after the step (B, m, n), rad; q0: leader (B, n), rad.
        tau: applied torque (B, m, n), N·m.
        static_load: g_i(q_i) of the plant at the state τ was applied in (B, m, n), N·m
            (used by the log shape only).
        nbr_index: padded neighbours (m, K); nbr_weight: their weights, (m, K) or
            (B, m, K) under a switching topology; padding has weight 0.
        effort: (n τ_ref², r (n,)): :func:`effort_normaliser` of the per-joint τ_s
            (:attr:`sync_env.scenario.Scenario.effort_scale`), N·m.
        sync_sums: (Σ_j a_ij ‖q_i − q_j‖² rad², Σ_j a_ij), each (B, m) or broadcasting,
            already summed over the graph's arcs (:func:`sync_env.neighbour_sums.sync_sums`,
            the aggregated mode): then ``nbr_index`` and ``nbr_weight`` are not read.
    """
    return {
        "tracking": tracking_term(spec, q, q0),
        "sync": sync_term(spec, q, nbr_index, nbr_weight, sync_sums),
        "effort": effort_term(spec, tau, static_load, effort),
    }


def _weight(spec: Reward, w: float) -> float:
    """A term's weight in the sum: w / (w_t + w_s + w_e) for the log shape, w for the quadratic."""
    return w * (1.0 / (spec.tracking + spec.sync + spec.effort)) if spec.shape == "log" else w * 1.0


def tracking_term(spec: Reward, q: FloatArray, q0: FloatArray) -> FloatArray:
    """The tracking term (B, m) of positions q (B, m, n) rad against the leader q0 (B, n) rad."""
    track = _sum_of_squares(q - q0[:, None, :])  # (B, m), rad²
    if spec.shape == "quadratic":
        return -_weight(spec, spec.tracking) * track
    return -_weight(spec, spec.tracking) * log_cost(np.sqrt(track), spec.error_floor, spec.log_norm)


def sync_term(
    spec: Reward,
    q: FloatArray,
    nbr_index: NDArray[np.int64] | None,
    nbr_weight: FloatArray | None,
    sync_sums: tuple[FloatArray, FloatArray] | None = None,
) -> FloatArray:
    """The synchronisation term (B, m) of positions q (B, m, n) rad over the neighbour
    slots (``nbr_index``, ``nbr_weight``) or the precomputed ``sync_sums`` (see
    :func:`reward_terms`)."""
    if sync_sums is not None:
        weighted, degree = sync_sums
    else:
        dist = _sum_of_squares(q[:, :, None, :] - np.take(q, nbr_index, axis=1))  # (B, m, K), rad²
        weighted = nbr_weight[..., 0] * dist[..., 0]  # Σ_j a_ij ‖q_i − q_j‖², rad²
        degree = nbr_weight[..., 0]  # Σ_j a_ij
        for k in range(1, nbr_index.shape[1]):
            weighted = weighted + nbr_weight[..., k] * dist[..., k]
            degree = degree + nbr_weight[..., k]
    if spec.shape == "quadratic":
        return -_weight(spec, spec.sync) * weighted
    with np.errstate(invalid="ignore", divide="ignore"):
        rms_distance = np.where(degree > 0, np.sqrt(weighted / degree), 0.0)
    return -_weight(spec, spec.sync) * log_cost(rms_distance, spec.error_floor, spec.log_norm)


def effort_term(
    spec: Reward, tau: FloatArray, static_load: FloatArray, effort: tuple[float, FloatArray]
) -> FloatArray:
    """The effort term (B, m) of the applied torque τ (B, m, n) N·m beyond the static load
    (log shape; the quadratic shape charges ‖τ‖²)."""
    if spec.shape == "quadratic":
        return -_weight(spec, spec.effort) * _sum_of_squares(tau)
    effort_norm, ratio = effort
    excess = tau - static_load
    if np.any(ratio != 1.0):  # per-joint scales (x·1 is x: skipped, same bits)
        excess = excess * ratio
    excess = _sum_of_squares(excess) / effort_norm
    return -_weight(spec, spec.effort) * np.minimum(excess, 1.0)


def _sum_of_squares(x: FloatArray) -> FloatArray:
    """Σ_c x[..., c]² over the (short) last axis, one array operation per component
    (much faster than np.sum over an axis of length 2)."""
    out = x[..., 0] * x[..., 0]
    for c in range(1, x.shape[-1]):
        out = out + x[..., c] * x[..., c]
    return out


def total_reward(terms: dict[str, FloatArray]) -> FloatArray:
    """Sum the terms in their order (the task's terms, then divergence), left to right,
    so the info terms add up to the reward exactly."""
    first, *rest = terms.values()
    if not rest:
        return first
    total = first + rest[0]  # a new array: the terms stay as they are
    for part in rest[1:]:  # ((t + s) + e) + ...: in place where that is the same addition
        if part.shape == total.shape and part.dtype == total.dtype:
            total += part
        else:
            total = total + part
    return total
