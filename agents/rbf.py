"""The RBF neural-network adaptive law (DESIGN.md §4; paper Section 3.2), corrected.

The model term H_i = M_i α̇_i + C_i α_i + g_i is unknown to the controller (it uses no
M, C or g); a Gaussian RBF network learns it online:

    τ_i     = Ŵ_iᵀ φ(x_i) − p_i ξ_i − k_z,i z_i               (neighbour-only, default)
    τ_i     = Ŵ_iᵀ φ(x_i) − p_i e_i − k_z,i z_i               (variant="paper", eq. 31)
    dŴ_i/dt = −Γ_i (φ(x_i) z_iᵀ + σ_i Ŵ_i),   Ŵ_i(0) = Ŵ_init (zeros unless loaded)

with φ_j(x) = exp(−½ ‖(x − c_j) / s‖²). The paper's eq. 37 has the opposite sign for
τ = +Ŵᵀφ; this is the sign that makes ½ tr(W̃ᵀΓ⁻¹W̃) cancel the z-cross term.

Discretisation: once per control step k, after the torque τ_k has been computed
with Ŵ_k, the weights take one explicit-Euler step over the control period dt,
Ŵ_{k+1} = Ŵ_k − dt·Γ (φ(x_k) z_kᵀ + σ Ŵ_k), with φ and z sampled at t_k (held over the
period like the torque). The leak alone needs dt·Γ·σ < 2; the learning loop closes
through the arm (z responds to Ŵ over many steps), and for the working preset at
dt = 1 ms it is smooth at Γ = 500, chatters at 1000 and breaks at 3000 (measured;
see PRESETS).

Ŵ is explicit per-env, per-follower state of shape (B, m, N, n) (N features, n
joints), the law's part of the controller's state (:class:`RBFState`, see
:mod:`agents.base`); ``reset(mask)`` / ``reset_state`` return the selected envs to
Ŵ_init. ``save_weights`` / ``load_weights`` store and restore the wrapper's (npz,
written atomically).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents import kernels
from agents.base import (
    Controller,
    SpecsLike,
    damping_gain,
    preset_gain,
    require_leader_signals,
)
from agents.errors import LocalErrors, LocalErrorsLaw, feedback, virtual_control
from agents.layout import views
from sync_env.files import write_atomic

FloatArray = NDArray[np.float64]
Variant = Literal["neighbour", "paper"]

# input signals the network may read, each n-dimensional; "alpha"/"alpha_dot" are the
# locally computed virtual control α_i and its rate α̇_i (DESIGN.md §2)
INPUTS: dict[str, str] = {
    "q": "own joint angles q_i, rad",
    "qd": "own joint velocities q̇_i, rad/s",
    "alpha": "virtual control α_i, rad/s",
    "alpha_dot": "its rate α̇_i, rad/s²",
    "leader_q": "leader position q0, rad (only where received)",
    "leader_qd": "leader velocity q̇0, rad/s",
}


@dataclass(frozen=True, eq=False)
class RBFNetwork:
    """Gaussian features φ_j(x) = exp(−½ ‖(x − c_j) / s‖²) on an input built from ``inputs``.

    Attributes:
        inputs: names from :data:`INPUTS`, concatenated in order into x (d = n·len).
        centres: c_j, shape (N, d), in the inputs' units.
        widths: s per input dimension, shape (d,), same units (s² is the paper's γ²).
        floor: features below this are set to exactly 0 (0: keep every value). Far
            Gaussians otherwise underflow into subnormal numbers, whose arithmetic is
            ~100x slower than normal floats; 1e-12 of a weight is far below any error
            the law can see.
    """

    inputs: tuple[str, ...]
    centres: FloatArray
    widths: FloatArray
    floor: float = 0.0
    _scaled: FloatArray = field(init=False, repr=False)
    _half_sq: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        unknown = [i for i in self.inputs if i not in INPUTS]
        if not self.inputs or unknown:
            raise ValueError(
                f"RBFNetwork inputs must be a non-empty subset of {list(INPUTS)}, got {self.inputs}"
            )
        c = np.array(self.centres, dtype=float)
        s = np.array(self.widths, dtype=float)
        if c.ndim != 2 or s.shape != (c.shape[1],):
            raise ValueError(f"centres must be (N, d) and widths (d,), got {c.shape} and {s.shape}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(s)) and np.all(s > 0)):
            raise ValueError("centres must be finite and widths finite and > 0")
        if not (isinstance(self.floor, (int, float)) and 0.0 <= self.floor < 1.0):
            raise ValueError(f"floor must be in [0, 1), got {self.floor!r}")
        for name, arr in (("centres", c), ("widths", s)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        scaled = c / s  # (N, d): distances are computed in width units
        object.__setattr__(self, "_scaled", scaled.T.copy())
        object.__setattr__(self, "_half_sq", 0.5 * np.sum(scaled * scaled, axis=1))  # ½‖c̃_j‖²

    @property
    def num_features(self) -> int:
        return int(self.centres.shape[0])

    @property
    def input_dim(self) -> int:
        return int(self.centres.shape[1])

    def features(self, x: FloatArray) -> FloatArray:
        """φ(x) for inputs (..., d): shape (..., N), in [0, 1]."""
        return self._features(x, kernels.available())

    def _features(self, x: FloatArray, compiled: bool) -> FloatArray:
        """:meth:`features`, with the compiled pass (numba) or numpy: the same bits."""
        xs = x / self.widths
        # −½‖x̃ − c̃‖² = x̃·c̃ − ½‖x̃‖² − ½‖c̃‖²: one matmul instead of a (..., N, d)
        # difference, then in-place updates of the one (..., N) array
        arg = xs @ self._scaled
        half_xx = 0.5 * np.sum(xs * xs, axis=-1, keepdims=True)
        low = math.log(self.floor) if self.floor > 0.0 else -math.inf
        if compiled:  # the steps below in one pass, then numpy's exp
            flat = arg.reshape(-1, arg.shape[-1])
            below = np.empty(flat.shape, dtype=bool)
            kernels.kernel(JIT, exponent_loop)(flat, half_xx.reshape(-1), self._half_sq, low, below)
            np.exp(arg, out=arg)
            np.copyto(flat, 0.0, where=below)
            return arg
        arg -= half_xx
        arg -= self._half_sq
        np.minimum(arg, 0.0, out=arg)  # round-off can make a distance² slightly negative
        if self.floor == 0.0:
            return np.exp(arg, out=arg)
        below = arg < low
        np.maximum(arg, low, out=arg)
        np.exp(arg, out=arg)
        arg[below] = 0.0
        return arg

    def describe(self) -> dict[str, Any]:
        return {
            "inputs": list(self.inputs),
            "num_features": self.num_features,
            "widths": self.widths.tolist(),
            "floor": self.floor,
            "centre_min": self.centres.min(axis=0).tolist(),
            "centre_max": self.centres.max(axis=0).tolist(),
        }


def grid_network(
    inputs: tuple[str, ...],
    n: int,
    ranges: dict[str, tuple[float, float, int]],
    floor: float = 1e-12,
) -> RBFNetwork:
    """Centres on a Cartesian grid: ``ranges[name] = (low, high, points)`` per input
    (the same for each of its n joints); the width of each dimension is its grid
    spacing (the full range when it has one point), so neighbouring Gaussians overlap
    at e^(−1/2). ``floor``: see :class:`RBFNetwork`."""
    axes, widths = [], []
    for name in inputs:
        if name not in ranges:
            raise ValueError(f"grid_network needs a (low, high, points) range for input {name!r}")
        lo, hi, pts = ranges[name]
        if not (isinstance(pts, int) and pts >= 1 and hi > lo):
            raise ValueError(f"range of {name!r} must be (low < high, points >= 1), got {ranges[name]}")
        ax = np.linspace(lo, hi, pts) if pts > 1 else np.array([(lo + hi) / 2])
        width = (hi - lo) / (pts - 1) if pts > 1 else hi - lo
        axes += [ax] * n
        widths += [width] * n
    centres = np.array(list(itertools.product(*axes)), dtype=float)
    return RBFNetwork(inputs=tuple(inputs), centres=centres, widths=np.array(widths), floor=floor)


def paper_network(n: int = 2) -> RBFNetwork:
    """The paper's Case 2 network: two Gaussians, both centred at 100 in every
    dimension, γ² = 50, on x = [q_i, q̇_i, q0]. Every reachable input is ≈100 away in
    each of the 3n dimensions, so φ = exp(−‖x − c‖²/100) ≈ exp(−600) ≈ 3e-261 at
    x = 0 and below 1e-254 wherever |q|, |q0| ≤ 0.75 rad and |q̇| ≤ 2 rad/s (n = 2):
    the network is switched off in practice (DESIGN.md: φ ≈ 1e-259)."""
    d = 3 * n
    return RBFNetwork(
        inputs=("q", "qd", "leader_q"), centres=np.full((2, d), 100.0), widths=np.full(d, np.sqrt(50.0))
    )


def working_network(n: int = 2) -> RBFNetwork:
    """A network that learns H_i in the paper case within seconds.

    x_i = [q_i, q̇_i, α_i, α̇_i] (all local to follower i). Centres on a grid over the
    region the laws reach in the paper case after the first second: |q| ≤ 0.8 rad,
    |q̇| ≤ 2.2 rad/s, and α̇ = −k ξ̇ + q̈0 up to ≈ ±25 rad/s² (k = 50 amplifies small
    velocity errors; |q̈0| itself is ≤ 4.4). Per joint: q on 3 points in ±1 rad, q̇ on
    3 points in ±2.5 rad/s, α̇ on 5 points in ±40 rad/s², each Gaussian as wide as
    its grid spacing; α, which equals q̇ up to z, on one wide Gaussian (5 rad/s).
    N = 9·9·1·25 = 2025 features. A grid only over |α̇| ≤ 5 rad/s² left the
    network blind (φ ≈ 0) exactly in the fast phases of the leader where it is needed.
    """
    return grid_network(
        ("q", "qd", "alpha", "alpha_dot"),
        n,
        {"q": (-1.0, 1.0, 3), "qd": (-2.5, 2.5, 3), "alpha": (-2.5, 2.5, 1), "alpha_dot": (-40.0, 40.0, 5)},
    )


# the network presets by name (RBFPreset.network, RBFAdaptiveController(network=...))
NETWORKS: dict[str, Callable[[int], RBFNetwork]] = {"paper": paper_network, "working": working_network}


def exponent_loop() -> Callable[..., None]:
    """Compiled (see :mod:`agents.kernels`): ``exponent(arg, half_xx, half_cc, low, below)``
    takes arg = x̃·c̃ (R, N) to min(arg − ½‖x̃‖² − ½‖c̃‖², 0) clamped at ``low`` = ln(floor),
    in place, and sets ``below`` (R, N) where it was under ``low``: the steps of
    :meth:`RBFNetwork.features` before the exp, with the same bits, in one pass."""

    def exponent(arg, half_xx, half_cc, low, below):  # type: ignore[no-untyped-def]
        for r in range(arg.shape[0]):
            h = half_xx[r]
            for j in range(arg.shape[1]):
                a = (arg[r, j] - h) - half_cc[j]
                if a > 0.0:  # as np.minimum(a, 0): NaN stays NaN
                    a = 0.0
                under = a < low
                below[r, j] = under
                arg[r, j] = low if under else a

    return exponent


def euler_loop(leaks: bool, learns: bool) -> Callable[..., None]:
    """Compiled (see :mod:`agents.kernels`): ``euler(W, leak, sz, phi)`` does the weight
    step Ŵ ← leak·Ŵ − sz φᵀ in one pass over W (B, m, n, N), in place, with leak (m,)
    = 1 − dtΓσ, sz (B, m, n) = dtΓ z and φ (B, m, N); ``leaks``/``learns`` False skip
    a factor. The same operations as the numpy path of :func:`weight_step`, so the
    same bits."""

    def euler(W, leak, sz, phi):  # type: ignore[no-untyped-def]
        for b in range(W.shape[0]):
            for i in range(W.shape[1]):
                for c in range(W.shape[2]):
                    s = sz[b, i, c]
                    for j in range(W.shape[3]):
                        w = W[b, i, c, j]
                        if leaks:
                            w = w * leak[i]
                        if learns:
                            w = w - s * phi[b, i, j]
                        W[b, i, c, j] = w

    return euler


JIT = kernels.Jit(modules=(__name__,))


def weight_step(
    W: FloatArray,
    leak: FloatArray,
    sz: FloatArray,
    phi: FloatArray,
    factors: tuple[bool, bool],
    compiled: bool,
    scratch: FloatArray | None = None,
) -> FloatArray | None:
    """Ŵ ← leak·Ŵ − sz φᵀ in place on W (B, m, n, N), with leak (m,) = 1 − dtΓσ, sz
    (B, m, n) = dtΓ z and φ (B, m, N): one explicit-Euler step of dŴ/dt = −Γ(φ zᵀ + σŴ),
    compiled (:func:`euler_loop`, one pass over W) or on numpy. ``factors`` = (leaks,
    learns): False skips the leak (σ = 0 everywhere) or the learning term (Γ = 0).
    Returns the numpy path's buffer for the φ zᵀ term, to pass back as ``scratch``."""
    leaks, learns = factors
    if compiled:
        if leaks or learns:
            kernels.kernel(JIT, euler_loop, leaks, learns)(W, leak, sz, phi)
        return scratch
    if leaks:
        W *= leak[:, None, None]
    if learns:
        if scratch is None or scratch.shape != W.shape:
            scratch = np.empty_like(W)
        np.multiply(sz[..., None], phi[:, :, None, :], out=scratch)
        W -= scratch
    return scratch


@dataclass(frozen=True)
class RBFPreset:
    """Gains and network of a preset; tuples are per follower.

    Attributes:
        network: the name of its network in :data:`NETWORKS` (built for n joints).
        k: 1/s. p: N·m/rad. k_z: N·m·s/rad (None: k/2).
        gamma: Γ, learning rate (N·m per unit feature per (rad/s), per s).
        sigma: σ-modification leakage, 1/s per unit Γ.
    """

    network: str
    k: tuple[float, ...]
    p: tuple[float, ...]
    gamma: tuple[float, ...]
    sigma: tuple[float, ...]
    k_z: tuple[float, ...] | None = None


# The paper's Table 2 (Case 2), for its 3 followers, with its switched-off network.
_TABLE2 = RBFPreset(
    network="paper", k=(50.0, 40.0, 40.0), p=(200.0, 200.0, 250.0), gamma=(0.002,) * 3, sigma=(0.0,) * 3
)

PRESETS: dict[str, RBFPreset] = {
    # Table 2, with the paper's network: faithful, and effectively τ = −pξ − (k/2)z.
    # The paper's eq. 37 "k θ̃" leakage is not given a value; σ = 0 (Ŵ stays 0 anyway).
    "paper": _TABLE2,
    # Table 2's k and p with a network that works. Γ = 500 adapts within the first
    # pass of the leader's period (2π s); measured in the paper case it brings the RMS
    # tracking error over 10–20 s to 2e-4 rad against 5e-2 with the network off.
    # Γ = 1000 starts to chatter (mean |Δτ| per step 4x larger) and 3000 breaks the
    # sampled loop at dt = 1 ms. σ = 1e-4 (leak rate Γσ = 0.05 1/s) bounds Ŵ; σ = 1e-3
    # made the torque chatter and tripled the error.
    "working": dataclasses.replace(_TABLE2, network="working", gamma=(500.0,) * 3, sigma=(1e-4,) * 3),
    # The "rl" scenario (10 ms hold, |τ| ≤ 50 N·m), working network. The working gains
    # break there: the own-velocity feedback k_z/λmin(M)·dt is 25/0.129·0.01 = 1.9
    # (λmin(M) = 0.129 kg·m²), past the limit of 1 the hold compensation leaves, and
    # Γ = 500 integrates z so fast that Ŵ winds up against the torque limit (97% of
    # steps clip already at Γ = 100 with k_z = 5, measured). k_z = 6 brings that ratio to
    # 6/0.129·0.01 = 0.47. k = 20
    # and p = 60 make the position stiffness (p + k_z·k)·d_i ≈ 270 N·m/rad for follower 3 (d = 1.5), so
    # stiffness/λmin·dt² = 0.21 (ω·dt ≈ 0.46), and hold the arms while Ŵ is still 0.
    # Measured on 5 random starts (RMS tracking over 5–10 s; one gain changed at a time):
    # this preset 0.034 rad; Γ = 0 (no learning) 0.35; Γ = 10, 15: 0.031, 0.025 but
    # more clipping (15%, 17% of steps against 13%); Γ = 30 breaks (0.32, 62% clip), so
    # Γ = 7 keeps a 4x margin and learns within the first 4 s. k = 10, 30: 0.045, 0.14;
    # k_z = 4, 8: 0.069, 0.030. σ = 0.02 (leak Γσ = 0.14 1/s) bounds Ŵ after the
    # saturated first seconds; σ = 0.01 is equivalent (0.036; 0.15 against 0.17 rad
    # with the masses 30% off).
    "rl": RBFPreset(
        network="working", k=(20.0,) * 3, p=(60.0,) * 3, gamma=(7.0,) * 3, sigma=(0.02,) * 3, k_z=(6.0,) * 3
    ),
}


@dataclass(frozen=True)
class RBFState:
    """The adaptive law's own state for B envs.

    Attributes:
        W: Ŵ stored as (B, m, n, N), N·m per unit feature, so the long feature axis is
            the contiguous inner loop (numpy loops over a length-2 inner axis are ~10x
            slower); :attr:`weights` is the (B, m, N, n) view.
        estimate: Ŵᵀφ at the last control step, (B, m, n), N·m (zero at the start).
    """

    W: FloatArray
    estimate: FloatArray

    @property
    def weights(self) -> FloatArray:
        """Ŵ, (B, m, N, n): a view of :attr:`W`."""
        return self.W.transpose(0, 1, 3, 2)


class RBFAdaptiveController(Controller):
    """Model-free adaptive law with per-env, per-follower RBF weights Ŵ (B, m, N, n).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        preset: "working" (default, learns), "paper" (Table 2, network off) or "rl"
            (the working network with gains stable under the rl scenario's 100 Hz hold).
        variant: "neighbour" (default; ξ_i, neighbour-only) or "paper" (e_i = q_i − q0;
            needs q0 at every follower).
        network: replaces the preset's RBFNetwork (an RBFNetwork or a :data:`NETWORKS` name).
        k, p, k_z, gamma, sigma: override the preset's per-follower gains (scalar or
            one per follower); gamma = 0 switches learning off.
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`agents.base`).

    Attributes:
        initial_weights: Ŵ(0), (1, m, N, n) broadcast over envs, or (B, m, N, n) once
            loaded (:meth:`load_weights`); zeros unless loaded.
    """

    def __init__(
        self,
        specs: SpecsLike,
        preset: str = "working",
        variant: Variant = "neighbour",
        network: RBFNetwork | str | None = None,
        k: ArrayLike | None = None,
        p: ArrayLike | None = None,
        k_z: ArrayLike | None = None,
        gamma: ArrayLike | None = None,
        sigma: ArrayLike | None = None,
        hold_compensation: bool = True,
    ) -> None:
        super().__init__(specs, hold_compensation)
        if preset not in PRESETS:
            raise ValueError(f"unknown RBF preset {preset!r}; presets are {sorted(PRESETS)}")
        if variant not in ("neighbour", "paper"):
            raise ValueError(f"variant must be 'neighbour' or 'paper', got {variant!r}")
        pre = PRESETS[preset]
        m = self.m
        self.preset, self.variant = preset, variant
        self.network = _network(pre.network if network is None else network, self.n)
        self.k = preset_gain(pre.k, k, m, "k")
        self.p = preset_gain(pre.p, p, m, "p")
        self.k_z = damping_gain(self.k, pre.k_z, k is not None, k_z)
        self.gamma = preset_gain(pre.gamma, gamma, m, "gamma", allow_zero=True)
        self.sigma = preset_gain(pre.sigma, sigma, m, "sigma", allow_zero=True)
        everyone = range(m)
        pinned = [s.index for s in self.specs if s.pinning_gain > 0]
        needs_q0 = variant == "paper" or "leader_q" in self.network.inputs
        require_leader_signals(
            self.specs,
            {"leader_q": everyone if needs_q0 else pinned, "leader_qd": everyone, "leader_qdd": everyone},
            f"RBFAdaptiveController(preset={preset!r}, variant={variant!r})",
        )
        self.initial_weights = np.zeros((1, m, self.network.num_features, self.n))
        # one explicit-Euler step of dŴ/dt = −Γ(φ zᵀ + σŴ) per control period
        step = self.dt * self.gamma  # (m,)
        self._step_size, self._leak = step, 1.0 - step * self.sigma
        self._factors = (bool(np.any(self.sigma > 0)), bool(np.any(step > 0)))
        compiled = kernels.available()
        self.backend = "numba" if compiled else "numpy"
        self._errors = LocalErrorsLaw(self.layout, compiled)
        self._scratch: FloatArray | None = None  # the numpy weight step's φ zᵀ buffer

    # ------------------------------------------------------------------ law

    def inputs(self, obs: FloatArray) -> tuple[FloatArray, LocalErrors, FloatArray]:
        """(x (B, m, d), local errors, z (B, m, n)) for observations (B, m, obs_dim)."""
        err = self._errors(obs)
        alpha, alpha_dot, z = virtual_control(err, self.k)
        signal = {
            "q": err.q,
            "qd": err.qd,
            "alpha": alpha,
            "alpha_dot": alpha_dot,
            "leader_q": views(self.layout, obs, "leader_q")[0],
            "leader_qd": err.leader_qd,
        }
        x = np.concatenate([signal[name] for name in self.network.inputs], axis=-1)
        return x, err, z

    def _law(self, law_state: RBFState, obs: FloatArray, reuse: bool) -> tuple[RBFState, FloatArray]:
        x, err, z = self.inputs(obs)
        compiled = self.backend == "numba"
        phi = self.network._features(x, compiled)  # (B, m, N)
        W = law_state.W if reuse else law_state.W.copy()  # (B, m, n, N), the largest array here
        estimate = np.matmul(W, phi[..., None])[..., 0]  # Ŵᵀφ, (B, m, n), N·m
        if self.variant == "neighbour":
            coupling = err.xi
        else:
            coupling = err.q - views(self.layout, obs, "leader_q")[0]
        tau = feedback(estimate, coupling, z, self.p[:, None], self.k_z[:, None], False)
        # the weights step after the torque used Ŵ_k, with φ and z sampled at t_k
        sz = self._step_size[:, None] * z
        self._scratch = weight_step(W, self._leak, sz, phi, self._factors, compiled, self._scratch)
        return RBFState(W, estimate), tau

    # ------------------------------------------------------------------ state

    def _init_law_state(self, num_envs: int) -> RBFState:
        init = self.initial_weights  # (1, m, N, n) or (B, m, N, n)
        if len(init) not in (1, num_envs):
            raise ValueError(
                f"the loaded weights are for {len(init)} envs, not {num_envs}: load them again with num_envs"
            )
        W = np.ascontiguousarray(np.broadcast_to(init, (num_envs, *init.shape[1:])).transpose(0, 1, 3, 2))
        return RBFState(W, np.zeros((num_envs, self.m, self.n)))

    def _reset_law_state(self, law_state: RBFState, mask: NDArray[np.bool_], reuse: bool) -> RBFState:
        if not reuse:
            law_state = RBFState(law_state.W.copy(), law_state.estimate.copy())
        init = self.initial_weights
        law_state.weights[mask] = init[0] if len(init) == 1 else init[mask]  # writes through
        law_state.estimate[mask] = 0.0
        return law_state

    @property
    def weights(self) -> FloatArray:
        """Ŵ of the wrapper's state, (B, m, N, n), N·m per unit feature: a writable view."""
        return self._law_state().weights

    @property
    def estimate(self) -> FloatArray:
        """Ŵᵀφ of the wrapper's last step, (B, m, n), N·m (zero before the first)."""
        return self._law_state().estimate

    def _law_state(self) -> RBFState:
        if self.state is None:  # no envs yet: empty arrays, as a state of B = 0
            N = self.network.num_features
            return RBFState(np.zeros((0, self.m, self.n, N)), np.zeros((0, self.m, self.n)))
        return self.state.law

    def signals_of(self, state: Any) -> dict[str, FloatArray]:
        """Recorded by the runner before each step.

        "weight_norm": the Frobenius norm ‖Ŵ_i‖ of the weights the next step uses,
        (B, m), N·m; "estimate": the network's torque Ŵᵀφ(x_i) of the last step,
        (B, m, n), N·m (zero before the first step).
        """
        law = self._law_state() if state is None else state.law
        return {
            "weight_norm": np.sqrt(np.einsum("bmnk,bmnk->bm", law.W, law.W)),
            "estimate": law.estimate.copy(),
        }

    def lyapunov_gains(self) -> tuple[FloatArray, FloatArray]:
        return self.k, self.p

    def config(self) -> dict[str, Any]:
        return {
            **super().config(),
            "preset": self.preset,
            "variant": self.variant,
            "k": self.k.tolist(),
            "p": self.p.tolist(),
            "k_z": self.k_z.tolist(),
            "gamma": self.gamma.tolist(),
            "sigma": self.sigma.tolist(),
            "network": self.network.describe(),
        }

    # ------------------------------------------------------------------ persistence

    def save_weights(self, path: str | os.PathLike[str]) -> Path:
        """Write the current Ŵ (B, m, N, n) and the network it belongs to to an .npz,
        atomically (temporary file + rename). Refuses to overwrite an existing file."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        if path.exists():
            raise FileExistsError(f"{path} exists; choose a new file name (weights are never overwritten)")
        if self.num_envs is None:
            raise RuntimeError("no weights yet: run the controller (or reset(num_envs=B)) first")
        arrays = {
            "weights": self.weights,
            "centres": self.network.centres,
            "widths": self.network.widths,
            "inputs": np.array(self.network.inputs),
        }
        write_atomic(path, lambda f: np.savez(f, **arrays))
        return path

    def load_weights(self, path: str | os.PathLike[str], num_envs: int | None = None) -> None:
        """Restore Ŵ from :meth:`save_weights`; it becomes Ŵ(0) for later resets.

        Args:
            path: the .npz file.
            num_envs: B to run with; weights saved from one env are copied to all B.
        """
        try:
            with open(Path(path), "rb") as fh, np.load(fh, allow_pickle=False) as data:
                W, centres, widths = data["weights"], data["centres"], data["widths"]
                inputs = tuple(str(s) for s in data["inputs"])
        except (
            OSError,
            ValueError,
            KeyError,
            EOFError,
            zipfile.BadZipFile,
        ) as exc:  # truncated, foreign, a key missing
            raise ValueError(f"{path} is not an RBF weight file ({type(exc).__name__}: {exc})") from None
        if W.ndim != 4 or not np.all(np.isfinite(W)):
            raise ValueError(f"{path} holds weights that are not a finite (B, m, N, n) array; refusing them")
        net = self.network
        if (
            inputs != net.inputs
            or centres.shape != net.centres.shape
            or not (np.allclose(centres, net.centres) and np.allclose(widths, net.widths))
        ):
            raise ValueError(
                f"{path} holds weights of a different network (inputs {inputs}, {centres.shape[0]} "
                f"features); build the controller with the network they were learned with"
            )
        if W.shape[1:] != (self.m, net.num_features, self.n):
            raise ValueError(
                f"{path} holds weights for {W.shape[1]} followers and {W.shape[3]} joints, "
                f"this controller has {self.m} and {self.n}"
            )
        B = W.shape[0] if num_envs is None else num_envs
        if W.shape[0] not in (1, B):
            raise ValueError(f"{path} holds weights of {W.shape[0]} envs; cannot spread them over {B}")
        self.initial_weights = W.copy()
        self.reset(num_envs=B)


def _network(network: RBFNetwork | str, n: int) -> RBFNetwork:
    """``network``, or the :data:`NETWORKS` preset of that name built for n joints,
    checked against n."""
    if isinstance(network, str):
        if network not in NETWORKS:
            raise ValueError(f"unknown RBF network {network!r}; networks are {sorted(NETWORKS)}")
        network = NETWORKS[network](n)
    if not isinstance(network, RBFNetwork):
        raise TypeError(f"network must be an RBFNetwork, got {type(network).__name__}")
    if network.input_dim != n * len(network.inputs):
        raise ValueError(
            f"the network has {network.input_dim} input dimensions but its inputs "
            f"{network.inputs} give {n * len(network.inputs)} for n = {n} joints"
        )
    return network
