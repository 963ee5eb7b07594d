"""The RBF neural-network adaptive law (paper Section 3.2), corrected; the mathematics is in
docs/theory/index.md §RBF adaptive law and §Composite learning.

The model term H_i = M_i α̇_i + C_i α_i + g_i is unknown to the controller (it uses no
M, C or g); a Gaussian RBF network learns it online:

    τ_i     = Ŵ_iᵀ φ(x_i) − p_i ξ_i − k_z,i z_i               (neighbour-only, default)
    τ_i     = Ŵ_iᵀ φ(x_i) − p_i e_i − k_z,i z_i               (variant="paper", eq. 31)
    dŴ_i/dt = −Γ_i (φ(x_i) z_iᵀ + σ_i Ŵ_i),   Ŵ_i(0) = Ŵ_init (zeros unless loaded)

with φ_j(x) = exp(−½ ‖(x − c_j) / s‖²). The paper's eq. 37 has the opposite sign for
τ = +Ŵᵀφ; this is the sign that makes ½ tr(W̃ᵀΓ⁻¹W̃) cancel the z-cross term.

The network (:class:`sync_env.agents.rbf_network.RBFNetwork`: grid blocks of Gaussians, their
builders and the compiled pass over each block's active patch) is in
:mod:`sync_env.agents.rbf_network`; this module is the law: its presets, its state, the
gradient update and composite learning.

Discretisation: once per control step k, after the torque τ_k has been computed
with Ŵ_k, the weights take one explicit-Euler step over the control period dt,
Ŵ_{k+1} = Ŵ_k − dt·Γ (φ(x_k) z_kᵀ + σ Ŵ_k), with φ and z sampled at t_k (held over the
period like the torque). The leak alone needs dt·Γ·σ < 2; the learning loop closes
through the arm (z responds to Ŵ over many steps); see PRESETS for the measured limits.

Ŵ is explicit per-env, per-follower state of shape (B, m, N, n) (N features, n
joints), the law's part of the controller's state (:class:`RBFState`, see
:mod:`sync_env.agents.base`); ``reset(mask)`` / ``reset_state`` return the selected envs to
Ŵ_init. ``save_weights`` / ``load_weights`` store and restore the wrapper's (npz,
written atomically).

Backends: Ŵᵀφ and the weight step run compiled or on numpy
(:func:`sync_env.agents.rbf_network.law_step`), and so does composite learning's least-squares
step (:func:`least_squares_step`); both agree with numpy to rounding.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sync_env.agents import kernels
from sync_env.agents.base import (
    Controller,
    SpecsLike,
    State,
    damping_gain,
    named_preset,
    preset_gain,
    require_leader_signals,
)
from sync_env.agents.errors import LocalErrors, LocalErrorsLaw, feedback, virtual_control
from sync_env.agents.layout import views
from sync_env.agents.rbf_filter import FilteredRegressor, FilteredState, filter_weights, identity_step
from sync_env.agents.rbf_network import (
    NETWORKS,
    RBFNetwork,
    law_step,
)

from sync_env.files import write_atomic

FloatArray = NDArray[np.float64]
Variant = Literal["neighbour", "paper"]
Learning = Literal["gradient", "composite", "filtered"]
GradientGain = Literal["constant", "covariance"]
IdentityVelocity = Literal["measured", "differences"]
MAX_COVARIANCE_BYTES = 4 * 2**30  # composite learning's B·m N×N matrices, float64

JIT = kernels.Jit(modules=(__name__,))


def least_squares_step(
    cov: FloatArray,
    W: FloatArray,
    phi: FloatArray,
    applied: FloatArray,
    has: NDArray[np.bool_],
    forgetting: float,
    cap: float,
    compiled: bool,
) -> FloatArray:
    """One recursive least-squares step of composite learning, in place on P = cov
    (B, m, N, N) and Ŵ = W (B, m, n, N), for the features φ (B, m, N) of a hold period
    and its applied torque (B, m, n), N·m, in the envs where ``has`` (B,) is True:

        ε = Ŵᵀφ − τ_a,   g = P φ / (λ + φᵀ P φ),   Ŵ_c ← Ŵ_c − g ε_c,   P ← (P − g (Pφ)ᵀ) / λ

    then, with λ < 1, P scaled down to trace ``cap`` if above it. Returns ε (B, m, n)
    (0 where ``has`` is False). Compiled (:func:`rls_loop`, no temporaries of P's
    size) or on numpy; the two agree to rounding (P φ is summed in another order)."""
    if compiled:
        error = np.zeros(applied.shape)
        kernels.kernel(JIT, rls_loop, forgetting < 1.0)(cov, W, phi, applied, has, forgetting, cap, error)
        return error
    error = np.matmul(W, phi[..., None])[..., 0] - applied  # (B, m, n)
    error *= has[:, None, None]
    p_phi = np.matmul(cov, phi[..., None])[..., 0]  # (B, m, N)
    gain = p_phi / (forgetting + np.einsum("bmk,bmk->bm", phi, p_phi))[..., None]
    gain *= has[:, None, None]
    W -= error[..., None] * gain[:, :, None, :]
    cov -= gain[..., :, None] * p_phi[..., None, :]
    if forgetting < 1.0:
        cov *= np.where(has, 1.0 / forgetting, 1.0)[:, None, None, None]
        trace = np.einsum("bmkk->bm", cov)
        scale = np.where(has[:, None] & (trace > cap), cap / np.maximum(trace, 1e-300), 1.0)
        cov *= scale[..., None, None]
    return error


def rls_loop(forgets: bool) -> Callable[..., None]:
    """Compiled (see :mod:`sync_env.agents.kernels`): ``step(cov, W, phi, applied, has, lam, cap,
    error)``, :func:`least_squares_step` per env and follower, P's update fused with
    the forgetting and the trace in one pass over P."""

    def step(cov, W, phi, applied, has, lam, cap, error):  # type: ignore[no-untyped-def]
        N, n = cov.shape[2], W.shape[2]
        p_phi = np.empty(N)
        inv = 1.0 / lam
        for b in range(cov.shape[0]):
            if not has[b]:
                continue
            for i in range(cov.shape[1]):
                P, f, w = cov[b, i], phi[b, i], W[b, i]
                den = lam
                for r in range(N):
                    acc = 0.0
                    for c in range(N):
                        acc += P[r, c] * f[c]
                    p_phi[r] = acc
                    den += f[r] * acc
                for c in range(n):
                    e = -applied[b, i, c]
                    for k in range(N):
                        e += w[c, k] * f[k]
                    error[b, i, c] = e
                    for k in range(N):
                        w[c, k] = w[c, k] - e * (p_phi[k] / den)
                trace = 0.0
                for r in range(N):
                    g = p_phi[r] / den
                    for c in range(N):
                        v = P[r, c] - g * p_phi[c]
                        if forgets:
                            v = v * inv
                        P[r, c] = v
                    trace += P[r, r]
                if forgets and trace > cap:
                    scale = cap / trace
                    for r in range(N):
                        for c in range(N):
                            P[r, c] = P[r, c] * scale

    return step


@dataclass(frozen=True)
class RBFPreset:
    """Gains and network of a preset; tuples are per follower.

    Attributes:
        network: the name of its network in :data:`NETWORKS` (built for n joints).
        k: 1/s. p: N·m/rad. k_z: N·m·s/rad (None: k/2).
        gamma: Γ, learning rate (N·m per unit feature per (rad/s), per s).
        sigma: σ-modification leakage, 1/s per unit Γ.
        learn_limit: rad/s, the z the weight step uses is clipped to ±learn_limit (None:
            not clipped); see :class:`RBFAdaptiveController`.
        anti_windup: skip the weight step of joints whose torque is past the torque limit.
        learning: "gradient" (the paper's update) or "composite" (plus a least-squares
            step on the torque prediction error; see :class:`RBFAdaptiveController`).
        covariance: composite learning's initial covariance P(0) = covariance·I
            (dimensionless, as the features are): the first sample, of ‖φ‖² = 1, moves
            the prediction by covariance / (1 + covariance) of its error.
        forgetting: composite learning's forgetting factor per control step, in (0, 1]
            (1: none; λ forgets with a time constant dt / (1 − λ)).
        clip_estimate: the law uses Ŵᵀφ clipped to the torque limit (per joint): an
            estimate of H the actuators cannot deliver is no estimate of it.
        window: composite learning regresses on the torque identity over this many hold
            periods (K ≥ 1): the velocity difference over K·dt divides the measurement
            noise of the acceleration by K, the midpoint rule's error grows as (K·dt)².
        filter_rate: λ, 1/s, the corner of the low-pass 1/(1 + s/λ) through which
            ``learning="filtered"`` passes both sides of the torque identity
            (:mod:`sync_env.agents.rbf_filter`): q̇'s noise enters its regressor times λ.
        identity_velocity: the velocity the filtered identity reads: "measured" (the
            observed q̇) or "differences" (the mean velocity over each period, from the
            observed angles alone, with the identity between the periods' midpoints):
            for velocities that are themselves estimated from encoder counts, whose lag
            and errors at every torque step the identity would otherwise learn (see
            docs/theory/filtered-composite.md); with a velocity sensor of its own noise
            the differences are far noisier (√2·σ_q/dt).
        gradient_gain: "constant", the gradient step's gain is Γ (the paper's); or
            "covariance", Γ·P/P(0) with P the least-squares covariance (composite learning
            only): Γ at the start, then shrinking with P in the directions the torque
            identity has measured, the gain under which one Lyapunov function covers both
            terms (docs/theory/filtered-composite.md).
    """

    network: str
    k: tuple[float, ...]
    p: tuple[float, ...]
    gamma: tuple[float, ...]
    sigma: tuple[float, ...]
    k_z: tuple[float, ...] | None = None
    learn_limit: float | None = None
    anti_windup: bool = True
    learning: Learning = "gradient"
    covariance: float = 1000.0
    forgetting: float = 1.0
    clip_estimate: bool = False
    window: int = 1
    filter_rate: float = 10.0
    gradient_gain: GradientGain = "constant"
    identity_velocity: IdentityVelocity = "measured"


# The paper's Table 2 (Case 2), for its 3 followers, with its switched-off network.
_TABLE2 = RBFPreset(
    network="paper",
    k=(50.0, 40.0, 40.0),
    p=(200.0, 200.0, 250.0),
    gamma=(0.002,) * 3,
    sigma=(0.0,) * 3,
    anti_windup=False,
)

PRESETS: dict[str, RBFPreset] = {
    # Table 2, with the paper's network: faithful, and effectively τ = −pξ − (k/2)z.
    # The paper's eq. 37 "k θ̃" leakage is not given a value; σ = 0 (Ŵ stays 0 anyway).
    "paper": _TABLE2,
    # The working network with gains chosen for settling (measured on paper, RMS
    # tracking error over 5–20 s, largest error after 5 s, peak torque; backstepping:
    # 1.9e-7 rad, 6.6e-7 rad, 737 N·m). Table 2's gains with Γ = 500 and the old full grid
    # gave 2.2e-4 rad, 1.2e-3 rad and 928 N·m: the error is the network's residual
    # W*ᵀφ − H, which the adaptation suppresses like an integral action on z of gain
    # Γ‖φ‖², and that loop (M s² + k_z s + Γ‖φ‖²) is underdamped at k_z = 25 (Γ = 1000 chatters
    # at the start, as measured), while a larger k_z with k = 50 raises the torque at
    # t = 0, (p + k·k_z)|ξ(0)| (k_z = 50: 1715 N·m). So k = 10 and p = 100 with k_z = 80
    # keep p + k·k_z = 900 (the first torque below backstepping's) and damp a learning
    # loop 10x faster, Γ = 5000 (8000: 1.6e-4 rad; 12000 breaks the 1 ms loop). The
    # weight step reads z clipped to ±0.1 rad/s (learn_limit): the first second's
    # large z no longer winds Ŵ up (learn_limit 0.5: peak 975 N·m; none: 3153).
    # σ = 5e-5 (leak Γσ = 0.25 1/s) forgets what the network learned on the transient
    # (σ = 0: 1.8e-3 rad, 1e-5: 1.2e-3, 1e-4: 1.1e-4, 1e-3: 7.4e-4 on the joint grid).
    # This preset: 6.6e-5 rad, 5.6e-4 rad, 774 N·m (1.05x backstepping's).
    # The leak trades accuracy for robustness to white torque noise (5 N·m std, the
    # benchmark's condition, max error after 2 s over seeds 0–2): σ = 5e-5 lets Ŵ learn
    # the noise and bursts (0.11–0.46 rad); σ = 2e-4: 0.11 rad, 1.4e-4 rad RMS ideal;
    # σ = 5e-4: 0.7–1.2e-3 rad with noise but 2.2e-4 rad RMS ideal.
    "working": RBFPreset(
        network="working",
        k=(10.0,) * 3,
        p=(100.0,) * 3,
        gamma=(5000.0,) * 3,
        sigma=(5e-5,) * 3,
        k_z=(80.0,) * 3,
        learn_limit=0.1,
    ),
    # The "rl" scenario (10 ms hold, |τ| ≤ 50 N·m), on the full grid (full_grid_network;
    # the Table 2 gains with Γ = 500 as the first working preset had them). Those gains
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
    # with the masses 30% off). It plateaus at 0.03 rad (seeds 0–3, 5–10 s and 25–30 s
    # alike: a residual, not slow learning), the same without the torque limit, while
    # the working preset on this scenario at a 1 ms hold without the limit reaches
    # 3–8e-5 rad: the 10 ms hold caps k_z (k_z·dt/λmin(M) < 1) and with it the learning
    # loop's gain; with the 50 N·m limit the working gains saturate (99.6% of steps).
    # The working network here: 0.32 rad at these gains (its smaller ‖φ‖² per unit Γ;
    # Γ = 100: 0.77), and learn_limit = 0.1 drops this preset to 0.33.
    # Anti-windup off: on here it costs seed 0 (0.10 against 0.03 rad).
    # Kept to compare with "rl", which replaces this gradient law by composite learning.
    "rl-gradient": RBFPreset(
        network="full",
        k=(20.0,) * 3,
        p=(60.0,) * 3,
        gamma=(7.0,) * 3,
        sigma=(0.02,) * 3,
        k_z=(6.0,) * 3,
        anti_windup=False,
    ),
    # The "rl" scenario with composite learning on the sampled torque identity (see
    # RBFAdaptiveController; "rl" until issue 22, kept to compare with the filtered "rl") on the
    # structured network: Ŵ learns from the torque identity of each 10 ms hold, an
    # estimator whose step the control period does not cap. Measured over 16 random
    # starts (seed 0, RMS tracking over 5–10 s; backstepping with gains="rl": 5.6e-5
    # rad): this preset 4.7e-5 rad (max 6.1e-5), 1.4% of steps clipped, all in the first
    # second (4.4e-5 without clip_estimate; the figures below are without it). On the
    # working network 0.31 rad: its Gaussian grid over α̇ does not extrapolate from the
    # measured q̈ to the law's α̇, where the structured features are linear in α̇ as H
    # is. The gradient term is off (Γ = 0): on these features, whose α̇ and q̇α products
    # reach 20 and more in the first second, Γ = 0.1 already diverges in 4 of the 16
    # starts. P(0) = 1000·I (100: 1.1e-4 rad); λ = 0.999
    # forgets over dt/(1 − λ) = 10 s (λ = 1: 4.5e-5). k = 25, p = 80 passes the
    # sampled-data limit (0.12 rad, 82% clipped); k_z = 8: 3.8e-5 with more clipping.
    # clip_estimate: under white torque noise of 5 N·m std (not in τ_a, so the fit sees
    # it as noise) the early fit, with fewer samples than its 175 weights, wound Ŵ up to
    # |Ŵ| ≈ 2000 (30 without noise) and 7 of 16 starts diverged; with Ŵᵀφ clipped to the
    # 50 N·m limit none does (1.7e-2 rad, backstepping 1.6e-2) and the noise-free result
    # moves from 4.4e-5 to 4.7e-5 rad. Normalising the regression instead (φ/√(1+‖φ‖²))
    # still lost 1 of 16.
    "rl-sampled": RBFPreset(
        network="structured",
        k=(20.0,) * 3,
        p=(60.0,) * 3,
        gamma=(0.0,) * 3,
        sigma=(0.0,) * 3,
        k_z=(6.0,) * 3,
        anti_windup=False,
        learning="composite",
        covariance=1000.0,
        forgetting=0.999,
        clip_estimate=True,
    ),
    # The "paper" scenario with filtered composite learning (see "rl" below) on the
    # structured network, with the working preset's k, p, k_z (1 kHz: k_z·dt/λmin(M) = 0.62).
    # Measured (RMS tracking over 5–20 s, largest error after 5 s, peak torque): 1.2e-6 rad,
    # 7.7e-6 rad, 746 N·m against the working preset's 6.6e-5, 5.6e-4, 774 (backstepping:
    # 1.9e-7, 6.7e-7, 737); Table 1's k, p with k_z = k/2: 1.6e-6 rad but 1265 N·m. Under
    # 1e-4 rad / 1e-3 rad/s noise 2.2e-5 rad RMS (working 7.4e-5, backstepping 2.9e-5).
    # The registry keeps "working" for the paper scenario (RBF's "paper" is Table 2).
    "paper-composite": RBFPreset(
        network="structured",
        k=(10.0,) * 3,
        p=(100.0,) * 3,
        gamma=(1.0,) * 3,
        sigma=(0.0,) * 3,
        k_z=(80.0,) * 3,
        learn_limit=0.1,
        anti_windup=False,
        learning="filtered",
        covariance=1e4,
        forgetting=0.9999,
        clip_estimate=True,
        filter_rate=10.0,
        gradient_gain="covariance",
    ),
    # The "ur5" scenario (1 kHz, per-joint effort limits) with filtered composite learning
    # on the structured network placed on the ur5 leader (network "ur5": leader_structured_network,
    # 126 features, no Coriolis terms). The leader's joints swing as sinusoids, so q̈0 is a
    # function of q0 along its path: the torque identity there cannot tell M(q) q̈ from g(q)
    # (measured: Ŵ's M and g apart 2–7 kg·m² and 1–5 N·m while Ŵᵀφ is within 0.05 N·m of H
    # at the law's inputs). Measurement noise moves α̇ off that path (k·d_i·σ = 0.03 rad/s²
    # of white noise at 1e-3 rad/s), and the torque it drives excites the split: with the
    # sampled identity's gains (k = 10, p = 40, k_z = 5) 4e-3 to 3e-2 rad after 5 s however
    # λ, P(0), forgetting or Γ were set (2 starts each). Stiffer feedback holds the arm
    # against that error: k = 20, p = 200, k_z = 10 (dt·(k_z/λmin(M) + k·d_i) = 0.69 < 1):
    # noise-free 2–3e-4 rad after 5 s (5.7e-4 at the old gains), noisy 1.3–3.7e-3 (2 starts
    # each of seeds 12, 13). On 16 starts of seed 0 (±0.1 rad around the preset's starts,
    # as in the robots suite): 2.2e-3 [1.3e-3, 3.7e-3] rad after 5 s under that noise,
    # 2.0e-4 [1.4e-4, 3.5e-4] noise-free (erratum 27).
    "ur5": RBFPreset(
        network="ur5",
        k=(20.0,) * 4,
        p=(200.0,) * 4,
        gamma=(1.0,) * 4,
        sigma=(0.0,) * 4,
        k_z=(10.0,) * 4,
        learn_limit=0.1,
        anti_windup=False,
        learning="filtered",
        covariance=1000.0,
        forgetting=0.9999,
        clip_estimate=True,
        filter_rate=10.0,
        gradient_gain="covariance",
    ),
    # The "rl" scenario with filtered composite learning (learning="filtered",
    # sync_env.agents.rbf_filter; issue 22): the torque identity over each hold period through
    # the low-pass 1/(1 + s/λ), so q̇'s noise enters the regressor times λ = 10 1/s instead
    # of 1/dt = 100 1/s; the paper's gradient term on with the covariance gain Γ·P/P(0).
    # Tuned on 16 starts of seed 11 (RMS tracking over 5–10 s, median [max]): noise-free
    # 4.6e-5 [5.6e-5] rad (rl-sampled 4.6e-5 [5.7e-5]); under 1e-4 rad / 1e-3 rad/s noise
    # 1.6e-4 [2.5e-4] (backstepping 1.3e-4 [1.7e-4], rl-sampled 8.0e-4 [1.4e-3]). On the
    # 16 starts of seed 0, not used in tuning: 4.8e-5 [6.8e-5] and 1.37e-4 [2.6e-4]
    # (backstepping 1.26e-4 [2.0e-4]), none diverged (erratum 27). λ = 5, 20, 40 (P(0) =
    # 1000, 8 starts): 1.3e-4, 6.4e-5, 5.2e-5 noise-free, 1.6e-4, 1.3e-4, 1.7e-4 noisy: the
    # identity's information grows with λ, its noise too. P(0) = 1e4 (the trace cap
    # N·P(0) with it) keeps the estimator's gain up: 4.6e-5 against 8.6e-5 at 1000, noisy
    # 1.3e-4 alike; 3e4: 4.2e-5 and 1.4e-4. The forgetting hardly matters here (0.998,
    # 0.9995: the same to 1%). The gradient term: with the paper's constant gain Γ = 0.1
    # and z unclipped the worst start loses the leader (0.53 rad: the first second's z of
    # ~10 rad/s winds Ŵ up); clipping the z it reads to ±0.1 rad/s (learn_limit) keeps
    # Γ = 0.1 (4.6e-5), but Γ = 1 costs 6.3e-5 and at Γ = 3 the worst is lost again (0.40
    # rad): a constant Γ and the least-squares step pull Ŵ apart. With the covariance gain,
    # Γ·P/P(0) (the gain under which one Lyapunov function covers both terms), Γ = 1, 3,
    # 10, 30: 4.6e-5 alike, noisy 1.4–1.6e-4, none lost; Γ = 1 keeps a 30× margin. Under
    # a 5 N·m step at 2 s, 1.8e-2 (Γ = 0: 2.1e-2; backstepping 0.2). σ = 1, 10 (leak
    # along P): 5.9e-5, 1.1e-4 noise-free, so σ = 0.
    "rl": RBFPreset(
        network="structured",
        k=(20.0,) * 3,
        p=(60.0,) * 3,
        gamma=(1.0,) * 3,
        sigma=(0.0,) * 3,
        k_z=(6.0,) * 3,
        learn_limit=0.1,
        anti_windup=False,
        learning="filtered",
        covariance=1e4,
        forgetting=0.999,
        clip_estimate=True,
        filter_rate=10.0,
        gradient_gain="covariance",
    ),
}


@dataclass(frozen=True)
class CompositeState:
    """Composite learning's memory of the last ``window`` hold periods, for B envs.

    Attributes:
        cov: the least-squares covariance P, (B, m, N, N), dimensionless.
        q, qd: own joint angles (rad) and velocities (rad/s) at the last K samples, a
            ring (B, m, K, n); the next sample goes to ``slot``.
        applied: the torque applied over the period after each of them, (B, m, K, n),
            N·m (the sent torque clipped to the limit).
        sent: the torque sent after the last sample, (B, m, n), N·m (after the hold
            compensation; None until the wrapper has sent one).
        count: (B,) samples stored since the env's reset (at most K + 1).
        slot: the ring index of the next sample (the oldest stored one).
        error: the last prediction error Ŵᵀφ(x̄) − τ̄_applied, (B, m, n), N·m.
    """

    cov: FloatArray
    q: FloatArray
    qd: FloatArray
    applied: FloatArray
    sent: FloatArray | None
    count: NDArray[np.int64]
    slot: int
    error: FloatArray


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
    composite: CompositeState | FilteredState | None = None

    @property
    def weights(self) -> FloatArray:
        """Ŵ, (B, m, N, n): a view of :attr:`W`."""
        return self.W.transpose(0, 1, 3, 2)


class RBFAdaptiveController(Controller):
    """Model-free adaptive law with per-env, per-follower RBF weights Ŵ (B, m, N, n).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        preset: "working" (default, learns; see PRESETS), "paper" (Table 2, network
            off), "paper-composite" (filtered composite learning for the paper scenario),
            "rl" (filtered composite learning on the structured network, for the rl
            scenario's 100 Hz hold), "rl-sampled" (composite learning on the sampled
            identity there), "rl-gradient" (the gradient law there) or "ur5" (filtered
            composite learning on the ur5 leader's structured network; needs the urdf extra).
        variant: "neighbour" (default; ξ_i, neighbour-only) or "paper" (e_i = q_i − q0;
            needs q0 at every follower).
        network: replaces the preset's RBFNetwork (an RBFNetwork or a :data:`NETWORKS` name).
        learn_limit: rad/s, clips the z of the weight step (not of the feedback) to
            ±learn_limit, so a large transient error cannot wind the weights up; None
            keeps the preset's.
        anti_windup: with a torque limit in the specs, a joint whose torque (computed
            with the last step's Ŵᵀφ) is past it takes no weight step (conditional
            integration); None keeps the preset's.
        k, p, k_z, gamma, sigma: override the preset's per-follower gains (scalar or
            one per follower); gamma = 0 switches learning off.
        gamma_joint: per-joint multipliers of Γ in the weight step of each joint's
            output column (n entries > 0; None: all 1): the learning loop of joint c,
            M_cc s² + k_z s + Γ·gamma_joint[c]·‖φ‖², is sampled at dt, so a heavy joint
            takes a larger Γ than the light wrist that bounds the common one. The leak
            Γσ stays per follower.
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`sync_env.agents.base`).
        learning: "gradient" (the paper's update above) or "composite": before each
            control step, also a recursive least-squares step on how well Ŵ predicts
            the torque of the hold period just ended (below); None keeps the preset's.
        covariance, forgetting: composite learning's P(0) = covariance·I and forgetting
            factor λ per step (see :class:`RBFPreset`); None keeps the preset's.
        clip_estimate: use Ŵᵀφ clipped to the specs' torque limit (see
            :class:`RBFPreset`); None keeps the preset's.
        window: composite learning's hold periods per sample (see :class:`RBFPreset`);
            None keeps the preset's.
        filter_rate, gradient_gain, identity_velocity: filtered composite learning's λ
            (1/s), the gradient term's gain ("constant" Γ or "covariance" Γ·P/P(0)) and
            the velocity its identity reads (see :class:`RBFPreset`); None keeps the preset's.

    Composite learning. The gradient update learns only through z, a loop closed
    through the arm whose gain the control period caps (see PRESETS["rl-gradient"]).
    But the arm's own dynamics give a direct measurement: over the hold period
    [t_{k−1}, t_k] the torque τ_a (the sent torque, clipped to the spec's limit) is
    constant, and H(q, q̇, α = q̇, α̇ = q̈) = M q̈ + C q̇ + g = τ_a, so with the midpoints
    q̄, q̄̇ and the mean acceleration ā = (q̇_k − q̇_{k−1}) / dt (all from the follower's
    own observations; no model) the prediction error ε = Ŵᵀφ(q̄, q̄̇, q̄̇, ā) − τ_a is
    O(dt²) away from the network's error on H. Recursive least squares on ε
    (per follower, shared by its n outputs):

        g = P φ / (λ + φᵀ P φ),   Ŵ_c ← Ŵ_c − g ε_c,   P ← (P − g φᵀ P) / λ

    with trace(P) kept at most its start value (so λ < 1 cannot wind P up when the
    motion excites few directions). It is an estimator, not a loop through the arm,
    so its step is stable at any control period. The network must read only q, q̇,
    α, α̇ (the prediction puts q̄̇ and ā in α's and α̇'s places); it needs q̇ measured
    without delay, and costs B·m·N² numbers of memory (refused above 4 GiB). This is
    the composite adaptation of Slotine & Li (1989) with a least-squares estimator,
    on a sampled torque identity instead of their filtered one.

    Filtered composite learning (``learning="filtered"``, :mod:`sync_env.agents.rbf_filter`):
    the same least-squares step on the identity's mean over each hold period passed
    through the low-pass 1/(1 + s/λ), whose regressor needs q and q̇ only (the α̇ part
    of the features enters through its momentum h(q)·q̇); a velocity noise reaches it
    times λ instead of 1/dt. The network's α̇ features must be linear in α̇ with
    coefficients in q alone (the structured networks). With ``gradient_gain="covariance"``
    the paper's gradient term takes the gain Γ·P/P(0), under which one Lyapunov function
    covers both updates (docs/theory/filtered-composite.md).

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
        learn_limit: float | None = None,
        anti_windup: bool | None = None,
        hold_compensation: bool = True,
        gamma_joint: ArrayLike | None = None,
        learning: Learning | None = None,
        covariance: float | None = None,
        forgetting: float | None = None,
        clip_estimate: bool | None = None,
        window: int | None = None,
        filter_rate: float | None = None,
        gradient_gain: GradientGain | None = None,
        identity_velocity: IdentityVelocity | None = None,
    ) -> None:
        super().__init__(specs, hold_compensation)
        pre = named_preset(PRESETS, preset, "RBF")
        if variant not in ("neighbour", "paper"):
            raise ValueError(f"variant must be 'neighbour' or 'paper', got {variant!r}")
        m = self.m
        self.preset, self.variant = preset, variant
        self.network = _network(pre.network if network is None else network, self.n)
        self.k = preset_gain(pre.k, k, m, "k")
        self.p = preset_gain(pre.p, p, m, "p")
        self.k_z = damping_gain(self.k, pre.k_z, k is not None, k_z)
        self.gamma = preset_gain(pre.gamma, gamma, m, "gamma", allow_zero=True)
        self.sigma = preset_gain(pre.sigma, sigma, m, "sigma", allow_zero=True)
        limit = pre.learn_limit if learn_limit is None else learn_limit
        if limit is not None and not (isinstance(limit, (int, float)) and limit > 0 and math.isfinite(limit)):
            raise ValueError(f"learn_limit must be a finite number > 0 (rad/s) or None, got {limit!r}")
        self.learn_limit = None if limit is None else float(limit)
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
        scale = np.ones(self.n) if gamma_joint is None else np.asarray(gamma_joint, dtype=float).reshape(-1)
        if scale.shape != (self.n,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise ValueError(
                f"gamma_joint must be {self.n} finite multipliers > 0 (one per joint), got {gamma_joint!r}"
            )
        self.gamma_joint = scale
        self._step_size, self._leak = step[:, None] * scale, 1.0 - step * self.sigma  # (m, n), (m,)
        self._factors = (bool(np.any(self.sigma > 0)), bool(np.any(step > 0)))
        self._leak_rate = step * self.sigma  # (m,) dtΓσ, per step
        self.learning = pre.learning if learning is None else learning
        self.covariance = float(pre.covariance if covariance is None else covariance)
        self.forgetting = float(pre.forgetting if forgetting is None else forgetting)
        if self.learning not in ("gradient", "composite", "filtered"):
            raise ValueError(f"learning must be 'gradient', 'composite' or 'filtered', got {self.learning!r}")
        if not (math.isfinite(self.covariance) and self.covariance > 0):
            raise ValueError(f"covariance must be a finite number > 0, got {covariance!r}")
        if not (0.0 < self.forgetting <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1] (1: no forgetting), got {forgetting!r}")
        self.filter_rate = float(pre.filter_rate if filter_rate is None else filter_rate)
        self._filter = filter_weights(self.filter_rate, self.dt)  # validates the rate
        self._regressor = FilteredRegressor(self.network) if self.learning == "filtered" else None
        self.identity_velocity = pre.identity_velocity if identity_velocity is None else identity_velocity
        if self.identity_velocity not in ("measured", "differences"):
            raise ValueError(
                f"identity_velocity must be 'measured' or 'differences', got {self.identity_velocity!r}"
            )
        self.gradient_gain = pre.gradient_gain if gradient_gain is None else gradient_gain
        if self.gradient_gain not in ("constant", "covariance"):
            raise ValueError(f"gradient_gain must be 'constant' or 'covariance', got {self.gradient_gain!r}")
        if self.gradient_gain == "covariance" and self.learning == "gradient":
            raise ValueError(
                "gradient_gain='covariance' scales Γ by composite learning's covariance: "
                "use it with learning='composite' or 'filtered'"
            )
        if self.learning == "composite":
            other = [name for name in self.network.inputs if name not in _PREDICTION_INPUTS]
            if other:
                raise ValueError(
                    f"composite learning predicts the torque from q, q̇, α, α̇ only; the network also "
                    f"reads {other}: use a network of those inputs (e.g. network='structured')"
                )
        self._applied_limit = _torque_bounds(self.specs)  # (m, n), N·m: what the env clips to
        self.clip_estimate = bool(pre.clip_estimate if clip_estimate is None else clip_estimate)
        self.window = pre.window if window is None else window
        if not (
            isinstance(self.window, (int, np.integer))
            and not isinstance(self.window, bool)
            and self.window >= 1
        ):
            raise ValueError(f"window must be an integer >= 1 (hold periods), got {window!r}")
        self.window = int(self.window)
        compiled = kernels.available()
        self.backend = "numba" if compiled else "numpy"
        self._errors = LocalErrorsLaw(self.layout, compiled)
        self.anti_windup = pre.anti_windup if anti_windup is None else bool(anti_windup)
        off = not self.anti_windup or any(sp.torque_limit is None for sp in self.specs)
        self._limit = None if off else self._applied_limit  # (m, n), N·m per joint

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
        return self._network_input(signal), err, z

    def _network_input(self, signal: dict[str, FloatArray]) -> FloatArray:
        """x (B, m, d): the network's inputs, each (B, m, n), concatenated in its order."""
        return np.concatenate([signal[name] for name in self.network.inputs], axis=-1)

    def _model_term(self, estimate: FloatArray) -> FloatArray:
        """The Ŵᵀφ (B, m, n) the law uses: clipped to the torque limit with clip_estimate."""
        if self.clip_estimate:
            return np.clip(estimate, -self._applied_limit, self._applied_limit)
        return estimate

    def _law(self, law_state: RBFState, obs: FloatArray, reuse: bool) -> tuple[RBFState, FloatArray]:
        x, err, z = self.inputs(obs)
        W = law_state.W if reuse else law_state.W.copy()  # (B, m, n, N), the largest array here
        composite = law_state.composite
        if isinstance(composite, FilteredState):  # first learn from the hold period just ended
            composite = self._filtered_step(composite, W, err.q, err.qd, reuse)
        elif composite is not None:
            composite = self._least_squares_step(composite, W, err.q, err.qd, reuse)
        # the weights step after the torque used Ŵ_k, with φ and z sampled at t_k
        learn_z = z if self.learn_limit is None else np.clip(z, -self.learn_limit, self.learn_limit)
        sz = self._step_size * learn_z
        if self.variant == "neighbour":
            coupling = err.xi
        else:
            coupling = err.q - views(self.layout, obs, "leader_q")[0]
        if self._limit is not None:
            # anti-windup: a joint whose torque, with the last step's Ŵᵀφ, is past the
            # limit does not learn this step (the clipped torque is not what Ŵ acts through)
            model = self._model_term(law_state.estimate)
            guess = feedback(model, coupling, z, self.p[:, None], self.k_z[:, None], False)
            sz = np.where(np.abs(guess) > self._limit, 0.0, sz)
        compiled = self.backend == "numba"
        if self.gradient_gain == "covariance":
            # Ŵᵀφ, then the gradient step with the gain Γ·P/P(0): Ŵ ← Ŵ − (φ (dtΓz)ᵀ + dtΓσŴ) P/P(0),
            # which moves Ŵ along what the torque identity has not measured (P large there)
            estimate = law_step(self.network, W, self._leak, sz, x, (False, False), compiled)
            leaks, learns = self._factors
            if leaks or learns:
                P = composite.cov  # (B, m, N, N), symmetric
                step = np.matmul(W, P) * self._leak_rate[:, None, None] if leaks else np.zeros_like(W)
                if learns:
                    p_phi = np.matmul(P, self.network.features(x)[..., None])[..., 0]  # (B, m, N)
                    step += sz[..., None] * p_phi[:, :, None, :]
                W -= step / self.covariance
        else:  # Ŵᵀφ (B, m, n), N·m, and the gradient step
            estimate = law_step(self.network, W, self._leak, sz, x, self._factors, compiled)
        tau = feedback(self._model_term(estimate), coupling, z, self.p[:, None], self.k_z[:, None], False)
        return RBFState(W, estimate, composite), tau

    def _least_squares_step(
        self, st: CompositeState, W: FloatArray, q: FloatArray, qd: FloatArray, reuse: bool
    ) -> CompositeState:
        """Composite learning's step on the ``window`` hold periods from the oldest stored
        sample to (q, q̇) (B, m, n): Ŵ (B, m, n, N) in place, the next state returned."""
        K, slot = self.window, st.slot
        cov, ring_q, ring_qd, applied = (
            (st.cov, st.q, st.qd, st.applied)
            if reuse
            else (st.cov.copy(), st.q.copy(), st.qd.copy(), st.applied.copy())
        )
        if st.sent is not None:  # the torque of the period after the last sample
            applied[:, :, (slot - 1) % K] = np.clip(st.sent, -self._applied_limit, self._applied_limit)
        valid = (st.count >= K) & (st.sent is not None)  # K periods, each with its torque
        error = np.zeros_like(q)
        if valid.any():
            q_old, qd_old = ring_q[:, :, slot], ring_qd[:, :, slot]
            mid_qd = 0.5 * (qd_old + qd)
            signal = {
                "q": 0.5 * (q_old + q),
                "qd": mid_qd,
                "alpha": mid_qd,
                "alpha_dot": (qd - qd_old) / (K * self.dt),
            }
            phi = self.network.features(self._network_input(signal))
            mean_tau = applied.sum(axis=2) / K  # K = 1: the period's torque, exactly
            cap = self.covariance * cov.shape[-1]  # trace(P) at most its start value N·P(0)
            compiled = self.backend == "numba"
            error = least_squares_step(cov, W, phi, mean_tau, valid, self.forgetting, cap, compiled)
        ring_q[:, :, slot], ring_qd[:, :, slot] = q, qd
        count = np.minimum(st.count + 1, K + 1)
        return CompositeState(cov, ring_q, ring_qd, applied, None, count, (slot + 1) % K, error)

    def _filtered_step(
        self, st: FilteredState, W: FloatArray, q: FloatArray, qd: FloatArray, reuse: bool
    ) -> FilteredState:
        """Filtered composite learning at the sample (q, q̇) (B, m, n): the filters over the
        hold period just ended, then the least-squares step of Ŵᵀψ on F[τ_applied]
        (:mod:`sync_env.agents.rbf_filter`), Ŵ (B, m, n, N) in place; the next state returned."""
        w, dt = self._filter, self.dt
        applied = (
            st.last_applied
            if st.sent is None
            else np.clip(st.sent, -self._applied_limit, self._applied_limit)
        )
        if self.identity_velocity == "differences":
            # the identity between the midpoints of the last two periods, from angles alone:
            # their mean velocity (q_k − q_k−1)/dt and the mean of the two periods' torques
            start = 1
            sample_q, sample_qd = 0.5 * (q + st.last_q), (q - st.last_q) / dt
            held = 0.5 * (st.last_applied + applied)
        else:
            start, sample_q, sample_qd, held = 0, q, qd, applied
        direct, momentum = self._regressor.direct_and_momentum(sample_q, sample_qd)  # (B, m, N) each
        valid = (st.count > start) & (st.sent is not None)  # a period held since the filters started
        keep = valid[:, None, None]
        last, now = (st.last_direct, st.last_momentum), (direct, momentum)
        torque, psi = identity_step(w, dt, st.torque, st.regressor, held, last, now)
        # envs whose filters start now: F[τ] = 0 = Ŵᵀψ, consistent for any Ŵ
        torque, psi = np.where(keep, torque, 0.0), np.where(keep, psi, 0.0)
        cov = st.cov if reuse else st.cov.copy()
        error = np.zeros_like(q)
        if valid.any():
            cap = self.covariance * cov.shape[-1]  # trace(P) at most its start value N·P(0)
            compiled = self.backend == "numba"
            error = least_squares_step(cov, W, psi, torque, valid, self.forgetting, cap, compiled)
        count = np.minimum(st.count + 1, start + 2)
        return FilteredState(cov, torque, psi, direct, momentum, None, count, error, q, applied)

    def _step(self, state: State, obs: NDArray[np.floating], reuse: bool) -> tuple[State, FloatArray]:
        new, sent = super()._step(state, obs, reuse)
        law = new.law
        if law.composite is None:
            return new, sent
        # composite learning pairs the next sample with the torque actually sent
        return replace(new, law=replace(law, composite=replace(law.composite, sent=sent))), sent

    # ------------------------------------------------------------------ state

    def _init_law_state(self, num_envs: int) -> RBFState:
        init = self.initial_weights  # (1, m, N, n) or (B, m, N, n)
        if len(init) not in (1, num_envs):
            raise ValueError(
                f"the loaded weights are for {len(init)} envs, not {num_envs}: load them again with num_envs"
            )
        W = np.ascontiguousarray(np.broadcast_to(init, (num_envs, *init.shape[1:])).transpose(0, 1, 3, 2))
        return RBFState(W, np.zeros((num_envs, self.m, self.n)), self._init_composite(num_envs))

    def _init_composite(self, num_envs: int) -> CompositeState | FilteredState | None:
        if self.learning == "gradient":
            return None
        N, B, m, n = self.network.num_features, num_envs, self.m, self.n
        need = B * m * N * N * 8
        if need > MAX_COVARIANCE_BYTES:
            raise ValueError(
                f"composite learning keeps an N×N covariance per follower: {B} envs × {m} followers × "
                f"{N}² features × 8 bytes = {need / 2**30:.1f} GiB "
                f"(limit {MAX_COVARIANCE_BYTES / 2**30:.0f} GiB); "
                f"run fewer envs at once or use a smaller network"
            )
        cov = np.zeros((B, m, N, N))
        cov[..., np.arange(N), np.arange(N)] = self.covariance
        count = np.zeros(B, dtype=np.int64)
        if self.learning == "filtered":  # the filters start at the first sample (count 0)
            feats = [np.zeros((B, m, N)) for _ in range(3)]
            joints = [np.zeros((B, m, n)) for _ in range(4)]  # F[τ], the error, the last q and τ
            return FilteredState(cov, joints[0], *feats, None, count, *joints[1:])
        ring = np.zeros((B, m, self.window, n))
        return CompositeState(cov, ring, ring.copy(), ring.copy(), None, count, 0, np.zeros((B, m, n)))

    def _reset_law_state(self, law_state: RBFState, mask: NDArray[np.bool_], reuse: bool) -> RBFState:
        if not reuse:
            law_state = RBFState(law_state.W.copy(), law_state.estimate.copy(), law_state.composite)
        init = self.initial_weights
        law_state.weights[mask] = init[0] if len(init) == 1 else init[mask]  # writes through
        law_state.estimate[mask] = 0.0
        c = law_state.composite
        if c is None:
            return law_state
        if not reuse:
            c = replace(c, cov=c.cov.copy(), count=c.count.copy(), error=c.error.copy())
        N = c.cov.shape[-1]
        c.cov[mask] = 0.0
        c.cov[mask, :, np.arange(N), np.arange(N)] = self.covariance
        c.count[mask] = 0  # stale ring entries or filters are never read before new samples
        c.error[mask] = 0.0
        return replace(law_state, composite=c)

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
        out = {
            "weight_norm": np.sqrt(np.einsum("bmnk,bmnk->bm", law.W, law.W)),
            "estimate": law.estimate.copy(),
        }
        if law.composite is not None:  # N·m, zero where no period has been learned from yet
            out["prediction_error"] = np.sqrt(
                np.einsum("bmn,bmn->bm", law.composite.error, law.composite.error)
            )
        return out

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
            "gamma_joint": self.gamma_joint.tolist(),
            "sigma": self.sigma.tolist(),
            "learn_limit": self.learn_limit,
            "anti_windup": self.anti_windup,
            "learning": self.learning,
            "clip_estimate": self.clip_estimate,
            **(
                {"covariance": self.covariance, "forgetting": self.forgetting, "window": self.window}
                if self.learning == "composite"
                else {}
            ),
            **(
                {
                    "covariance": self.covariance,
                    "forgetting": self.forgetting,
                    "filter_rate": self.filter_rate,
                    "identity_velocity": self.identity_velocity,
                }
                if self.learning == "filtered"
                else {}
            ),
            "gradient_gain": self.gradient_gain,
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
        arrays = {"weights": self.weights, "network": np.array(self.network.signature())}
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
                W, signature = data["weights"], str(data["network"])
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
        if signature != net.signature():
            saved = json.loads(signature) if signature.startswith("{") else {}
            raise ValueError(
                f"{path} holds weights of a different network (inputs {saved.get('inputs')}, "
                f"{W.shape[2]} features); build the controller with the network they were learned with"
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


_PREDICTION_INPUTS = ("q", "qd", "alpha", "alpha_dot")


def _torque_bounds(specs: Sequence[Any]) -> FloatArray:
    """|τ| bounds per follower and joint, (m, n), N·m (inf where unlimited), from the
    specs' per-joint ``torque_limit``."""
    rows = [np.full(sp.n_dof, np.inf) if sp.torque_limit is None else sp.torque_limit for sp in specs]
    return np.array(rows, dtype=float)


def _network(network: RBFNetwork | str, n: int) -> RBFNetwork:
    """``network``, or the :data:`NETWORKS` preset of that name built for n joints,
    checked against n."""
    if isinstance(network, str):
        if network not in NETWORKS:
            raise ValueError(f"unknown RBF network {network!r}; networks are {sorted(NETWORKS)}")
        network = NETWORKS[network](n)
    if not isinstance(network, RBFNetwork):
        raise TypeError(f"network must be an RBFNetwork, got {type(network).__name__}")
    if network.n != n:
        raise ValueError(f"the network is built for n = {network.n} joints, the robots have {n}")
    return network
