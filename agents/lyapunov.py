"""The backstepping law's convergence on a graph, directed or not: its predicted rates
and its Lyapunov certificate (the derivation is docs/theory/directed-graphs.md).

With the exact model the neighbour-only law gives, per joint and stacked over the m
followers (e = q − q0, ξ = (H⊗I)e, z = q̇ − α):

    ė = z − (KH⊗I) e,     M_i ż_i = −C_i z_i − k_z,i z_i − p_i ξ_i

with H = L + B, K = diag(k_i). On an undirected graph V = ½ eᵀ(H⊗I)e + Σ z_iᵀM_iz_i/(2p_i)
cancels the cross terms for any positive gains. On a digraph H is not symmetric and the
law's coupling term −p_i ξ_i cannot cancel them in general; they are dominated instead, with

    V_s = ½ eᵀ((Q + s PK⁻¹)⊗I) e + ½ Σ_i (P_i / p_i) z_iᵀ M_i z_i,      s ≥ 0

with P = diag(P_i) the weights of :func:`sync_env.graph.qu_weights` and
Q = ½(PH + HᵀP) (P = 1, Q = H and s = 0 give the undirected V). Its derivative is

    V̇_s = −xᵀ(S(s)⊗I)x,  x = (e, z),
    S(s) = [[sym(QKH) + sQ,  −½(W + sPK⁻¹)],
            [−½(W + sPK⁻¹)ᵀ,  diag(P_i k_z,i / p_i)]],   W = ½(PH − HᵀP)

(Ṁ − 2C skew-symmetric removes the Coriolis terms, as in the undirected proof). The
gains' condition: S(s) positive definite for some s ≥ 0 (:func:`certificate`). The
closed loop is then globally exponentially stable, and ‖x‖ decays at least at
λmin(S)/max(λmax(Q + sPK⁻¹), max_i P_i λmax(M_i)/p_i).

All functions take dense matrices: small graphs only (O(m³)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sync_env.graph import qu_weights

FloatArray = NDArray[np.float64]


def _square(h_matrix: ArrayLike) -> FloatArray:
    H = np.asarray(h_matrix, dtype=float)
    if H.ndim != 2 or H.shape[0] != H.shape[1]:
        raise ValueError(f"h_matrix must be H = L + B of shape (m, m), got shape {H.shape}")
    return H


def _gains(value: ArrayLike, m: int, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape not in ((), (m,)):
        raise ValueError(f"{name} must be one number or one per follower ({m},), got shape {arr.shape}")
    arr = np.broadcast_to(arr, (m,)).copy()
    if not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"{name} must be finite and > 0 for every follower, got {arr}")
    return arr


def slow_mode_rate(h_matrix: ArrayLike, gain: ArrayLike) -> float:
    """min Re λ(GH), 1/s, G = diag(``gain``): the decay rate of the slowest mode of
    ė = −(GH⊗I)e. For a symmetric H it is λmin(G^½ H G^½) (the same number, computed
    symmetrically); on a digraph the eigenvalues of GH may be complex."""
    H = _square(h_matrix)
    G = _gains(gain, H.shape[0], "gain")
    if np.array_equal(H, H.T):
        root = np.sqrt(G)
        return float(np.linalg.eigvalsh(root[:, None] * H * root[None, :])[0])
    return float(np.linalg.eigvals(G[:, None] * H).real.min())


def lyapunov_rate(h_matrix: ArrayLike, gain: ArrayLike) -> float:
    """λmin(Q)·min_i G_i / P_i, 1/s: the rate V = ½ Σ_i (P_i/G_i)‖e_i‖² proves for
    ė = −(GH⊗I)e (V̇ = −eᵀ(Q⊗I)e), with P = :func:`~sync_env.graph.qu_weights` of H and
    Q = ½(PH + HᵀP). A lower bound on :func:`slow_mode_rate`, equal to it for a
    symmetric H and common gains (λmin(H)·G)."""
    H = _square(h_matrix)
    G = _gains(gain, H.shape[0], "gain")
    P = qu_weights(H)
    PH = P[:, None] * H
    return float(np.linalg.eigvalsh(0.5 * (PH + PH.T))[0] * np.min(G / P))


@dataclass(frozen=True)
class Certificate:
    """The Lyapunov certificate of the backstepping law on one graph with given gains.

    Attributes:
        holds: S(s) is positive definite at ``s``: the gains' condition holds and the
            exact-model closed loop is globally exponentially stable.
        s: the weight s ≥ 0 of PK⁻¹ in V_s chosen (the best on a grid, refined).
        margin: λmin(S(s)) (> 0 when it holds), in the scale of P (max_i P_i = 1).
        rate: the guaranteed decay rate of ‖(e, z)‖, 1/s: λmin(S)/λmax of V_s's
            weights (≤ 0 when the condition fails: then nothing is guaranteed).
    """

    holds: bool
    s: float
    margin: float
    rate: float


def certificate(
    h_matrix: ArrayLike,
    k: ArrayLike,
    p: ArrayLike,
    k_z: ArrayLike,
    max_inertia: ArrayLike,
    s: float | None = None,
) -> Certificate:
    """The gains' condition of the backstepping law on H (see the module docstring):
    the best s ≥ 0 for the guaranteed rate, and whether S(s) is positive definite there.

    Args:
        h_matrix: H = L + B (m, m), a nonsingular M-matrix (symmetric or not).
        k, p, k_z: the law's gains, each (m,) or one number (1/s, N·m/rad, N·m·s/rad).
        max_inertia: λmax(M_i) over configurations per follower (m,) or one number, kg·m².
        s: evaluate V_s at this s ≥ 0 instead of searching for the best one.

    λmin(S(s)) is concave in s (S is affine in s), and the rate's denominator grows
    with s, so a log grid over s and a golden-section refinement find the best s to a
    few digits; the condition is sufficient, not necessary.
    """
    H = _square(h_matrix)
    m = H.shape[0]
    k, p, k_z = (_gains(v, m, name) for v, name in ((k, "k"), (p, "p"), (k_z, "k_z")))
    heavy = _gains(max_inertia, m, "max_inertia")
    P = qu_weights(H)
    PH = P[:, None] * H
    Q, W = 0.5 * (PH + PH.T), 0.5 * (PH - PH.T)
    Pi = np.diag(P / k)
    KH = k[:, None] * H
    QKH = Q @ KH
    zero = np.zeros((m, m))
    S0 = np.block([[0.5 * (QKH + QKH.T), -0.5 * W], [-0.5 * W.T, np.diag(P * k_z / p)]])
    S1 = np.block([[Q, -0.5 * Pi], [-0.5 * Pi, zero]])
    z_weight = float(np.max(P * heavy / p))

    def score(s: float) -> tuple[float, float]:
        margin = float(np.linalg.eigvalsh(S0 + s * S1)[0])
        scale = max(float(np.linalg.eigvalsh(Q + s * Pi)[-1]), z_weight)
        return margin, margin / scale

    if s is not None:
        if not (np.isfinite(s) and s >= 0):
            raise ValueError(f"s must be a finite number >= 0, got {s!r}")
        margin, rate = score(float(s))
        return Certificate(holds=margin > 0, s=float(s), margin=margin, rate=rate)
    unit = float(np.linalg.eigvalsh(Q)[-1] / np.max(P / k))  # s at which sPK⁻¹ is as large as Q
    grid = np.concatenate([[0.0], unit * np.logspace(-6, 3, 91)])
    rates = [score(float(s))[1] for s in grid]
    best = int(np.argmax(rates))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    golden = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):  # golden-section search for the best rate in the bracket
        a, b = hi - golden * (hi - lo), lo + golden * (hi - lo)
        if score(a)[1] >= score(b)[1]:
            hi = b
        else:
            lo = a
    chosen = max((float(grid[best]), 0.5 * (lo + hi)), key=lambda x: score(x)[1])
    margin, rate = score(chosen)
    return Certificate(holds=margin > 0, s=chosen, margin=margin, rate=rate)
