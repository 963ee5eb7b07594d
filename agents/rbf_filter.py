"""The filtered torque identity of composite learning (:mod:`sync_env.agents.rbf`,
``learning="filtered"``; derivation in docs/theory/filtered-composite.md).

Over a follower's motion M(q) q̈ + C(q, q̇) q̇ + g(q) = τ, so a network Ŵᵀφ(q, q̇, α, α̇)
of H = M α̇ + C α + g predicts τ at α = q̇, α̇ = q̈. The sampled identity regresses on
the finite-difference q̈, whose measurement noise is that of q̇ divided by dt. For a
feature that multiplies α̇ linearly, φ_j = h_j(q)·(α̇_l − o)/a, the product rule

    h_j q̈_l = d/dt(h_j q̇_l) − ḣ_j q̇_l

moves the derivative onto a measured signal: with the *momentum features*
Y_j = h_j(q) q̇_l / a (0 for the other features) and the *direct features* D (the
others at α = q̇, α̇ = 0, and −ḣ_j q̇_l/a − h_j o/a for these), φ(q, q̇, q̇, q̈) = D + dY/dt
along any motion, and D, Y need q and q̇ only (:class:`FilteredRegressor`).

The torque is held over each control period [t_k−1, t_k], so the identity's mean over
the period is exact up to the quadrature of D:

    τ_k−1 = (Y_k − Y_k−1)/dt + (D_k−1 + D_k)/2 + O(dt² D̈)      (Y enters at its ends only)

and both sides pass through the first-order low-pass F = 1/(1 + s/λ) sampled with the
hold, y_k = e^(−λdt) y_k−1 + (1 − e^(−λdt)) u_k (:func:`filter_weights`): exact for the
held torque. The differences of Y telescope through the filter, so the noise of q̇
enters the filtered regressor ψ multiplied by about λ, not by 1/dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sync_env.agents.rbf_network import RBFNetwork

FloatArray = NDArray[np.float64]
PREDICTION_INPUTS = ("q", "qd", "alpha", "alpha_dot")


@dataclass(frozen=True)
class FilterWeights:
    """F = λ/(s + λ) over one control period h for an input held over it:
    y(t + h) = decay·y(t) + hold·u, with decay = e^(−λh) and hold = 1 − decay."""

    decay: float
    hold: float


def filter_weights(rate: float, dt: float) -> FilterWeights:
    """:class:`FilterWeights` of F = 1/(1 + s/rate) (rate: λ, 1/s) over a period dt (s)."""
    if isinstance(rate, bool) or not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ValueError(f"filter_rate must be a finite number > 0 (1/s), got {rate!r}")
    decay = math.exp(-rate * dt)
    return FilterWeights(decay, -math.expm1(-rate * dt))  # 1 − e^(−λh) without cancellation


def identity_step(
    w: FilterWeights,
    dt: float,
    torque: FloatArray,
    regressor: FloatArray,
    applied: FloatArray,
    previous: tuple[FloatArray, FloatArray],
    current: tuple[FloatArray, FloatArray],
) -> tuple[FloatArray, FloatArray]:
    """The filtered identity one hold period on: (F[τ], ψ) at t_k from their values at
    t_k−1 (``torque`` (..., n), N·m; ``regressor`` (..., N)), the torque ``applied``
    over the period (..., n) and the (direct, momentum) features at t_k−1 and t_k
    (:meth:`FilteredRegressor.direct_and_momentum`): the period's mean identity
    ΔY/dt + (D_k−1 + D_k)/2 and the held torque through the sampled low-pass."""
    (d0, y0), (d1, y1) = previous, current
    mean = 0.5 * (d0 + d1) + (y1 - y0) / dt
    return w.decay * torque + w.hold * applied, w.decay * regressor + w.hold * mean


@dataclass(frozen=True)
class _Rates:
    """One pass of the product rule over the momentum blocks: the factor indices whose
    rate replaces them, and the features (N,) of the blocks the pass covers."""

    index: NDArray[np.int64]  # factors of the row of this pass in each covered block
    joint: NDArray[np.int64]  # the joint of that row's q dimension
    centre: FloatArray  # the factor's centre (a Gaussian) or offset (a linear factor), rad
    width: FloatArray  # its width, rad
    linear: NDArray[np.bool_]
    features: NDArray[np.bool_]


class FilteredRegressor:
    """The direct and momentum features of an RBF network (see the module docstring).

    The network must read q, q̇, α, α̇ only, and every block that reads α̇ must read it
    through one linear factor with all its other dimensions in q (the α̇ coefficient
    then depends on q alone, as M(q) does): :func:`sync_env.agents.rbf_network.structured_network`
    and its leader-placed form are of that shape; a Gaussian grid over α̇ is not and is
    refused.
    """

    def __init__(self, network: RBFNetwork) -> None:
        other = [name for name in network.inputs if name not in PREDICTION_INPUTS]
        if other:
            raise ValueError(
                f"composite learning predicts the torque from q, q̇, α, α̇ only; the network also "
                f"reads {other}: use a network of those inputs (e.g. network='structured')"
            )
        self.network = network
        n, inputs = network.n, network.inputs
        feat, row, start = network._meta[0], network._meta[1], network._meta[2]
        momentum = np.zeros(network.num_features, dtype=bool)
        acc_index, acc_joint, acc_width = [], [], []
        rows_of: list[list[tuple[int, int]]] = []  # per momentum block: its q rows (factor row, dim)
        blocks_of: list[int] = []
        for b, block in enumerate(network.blocks):
            names = [inputs[d // n] for d in block.dims]
            if "alpha_dot" not in names:
                continue
            accel = [t for t, name in enumerate(names) if name == "alpha_dot"]
            others = [t for t, name in enumerate(names) if name != "alpha_dot"]
            if len(accel) != 1 or not block.linear[accel[0]] or any(names[t] != "q" for t in others):
                raise ValueError(
                    "filtered composite learning needs every feature that reads α̇ to be one linear "
                    "factor of α̇ times factors of q only (its α̇ coefficient a function of q, as M(q) "
                    f"is); block {b} reads {names} (linear {list(block.linear)}): use "
                    "network='structured' or the leader-placed 'leader-structured'"
                )
            t = accel[0]
            momentum[feat[b] : feat[b + 1]] = True
            acc_index.append(start[row[b] + t])
            acc_joint.append(block.dims[t] % n)
            acc_width.append(block.widths[t])
            rows_of.append([(row[b] + u, block.dims[u]) for u in others])
            blocks_of.append(b)
        self.momentum = momentum
        self._acc = (np.array(acc_index, dtype=np.int64), np.array(acc_joint, dtype=np.int64))
        self._acc_width = np.array(acc_width)
        centre, width, linear = network._meta[6], network._meta[7], network._meta[8]
        length = network._meta[3]
        passes = []
        for j in range(max((len(r) for r in rows_of), default=0)):
            index, joint, mask = [], [], np.zeros(network.num_features, dtype=bool)
            for b, rows in zip(blocks_of, rows_of, strict=True):
                if j >= len(rows):
                    continue
                r, d = rows[j]
                index += range(start[r], start[r] + length[r])
                joint += [d % n] * length[r]
                mask[feat[b] : feat[b + 1]] = True
            idx = np.array(index, dtype=np.int64)
            lin = np.zeros(idx.size, dtype=bool) if linear is None else linear[idx]
            passes.append(_Rates(idx, np.array(joint, dtype=np.int64), centre[idx], width[idx], lin, mask))
        self._passes = tuple(passes)

    @property
    def learns_from_accelerations(self) -> bool:
        """True when some feature multiplies α̇ (the network has a momentum part)."""
        return bool(self.momentum.any())

    def _input(self, q: FloatArray, qd: FloatArray, accel: FloatArray) -> FloatArray:
        signal = {"q": q, "qd": qd, "alpha": qd, "alpha_dot": accel}
        return np.concatenate([signal[name] for name in self.network.inputs], axis=-1)

    def direct_and_momentum(self, q: FloatArray, qd: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(D, Y), each (..., N), for own joint angles q (rad) and velocities q̇ (rad/s),
        each (..., n): φ(q, q̇, q̇, q̈) = D + dY/dt along any motion."""
        net = self.network
        fac = net.factors(self._input(q, qd, np.zeros_like(qd)))  # α̇ = 0: the offset part
        direct = net._features_from(fac)
        if not self._passes and not self.learns_from_accelerations:
            return direct, np.zeros_like(direct)
        index, joint = self._acc
        fac[..., index] = qd[..., joint] / self._acc_width  # the α̇ factor at α̇ := q̇, no offset
        momentum = net._features_from(fac) * self.momentum
        for p in self._passes:  # −ḣ q̇_l/a, by the product rule over h's q factors
            rate = qd[..., p.joint] / p.width
            gauss = ~p.linear
            # a Gaussian factor's rate: f · (−(q − c)/s) · q̇/s; a linear one's: q̇/s
            rate[..., gauss] *= (
                -fac[..., p.index[gauss]] * (q[..., p.joint[gauss]] - p.centre[gauss]) / (p.width[gauss])
            )
            saved = fac[..., p.index]
            fac[..., p.index] = rate
            direct -= net._features_from(fac) * p.features
            fac[..., p.index] = saved
        return direct, momentum


@dataclass(frozen=True)
class FilteredState:
    """Filtered composite learning's state for B envs (N features, n joints).

    Attributes:
        cov: the least-squares covariance P, (B, m, N, N), dimensionless.
        torque: F[τ_applied] at the last sample, (B, m, n), N·m.
        direct, momentum: F[D] and F[Y] at the last sample, each (B, m, N).
        last_direct, last_momentum: D and Y at the last sample, each (B, m, N).
        sent: the torque sent after the last sample, (B, m, n), N·m (after the hold
            compensation; None until the wrapper has sent one).
        count: (B,) samples since the env's reset, at most 2 (0: the filters start at
            the next sample, F[Y] = Y, F[D] = 0, F[τ] = 0, which keeps the filtered identity exact).
        error: the last prediction error Ŵᵀψ − F[τ_applied], (B, m, n), N·m.
    """

    cov: FloatArray
    torque: FloatArray
    regressor: FloatArray
    last_direct: FloatArray
    last_momentum: FloatArray
    sent: FloatArray | None
    count: NDArray[np.int64]
    error: FloatArray
    last_q: FloatArray
    last_applied: FloatArray
