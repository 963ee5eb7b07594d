"""Error and effort metrics of a recorded rollout (pure functions on arrays).

Every function takes a :class:`sync_env.baselines.rollout.Rollout` (or its arrays) and returns
arrays with the env axis B and, per follower, the follower axis m. Norms over joints
are ∞-norms (the largest joint error, rad), as in the reference figures of
docs/theory/index.md §Backstepping.

Definitions (follower i, leader 0, neighbours j of i in the graph):

- tracking error  ‖q_i − q0‖∞, rad; the network's is max_i of it;
- sync error      max_j ‖q_i − q_j‖∞ over i's neighbours, rad (0 without neighbours);
- velocity error  ‖q̇_i − q̇0‖∞, rad/s;
- RMS tracking / sync error over a time window: root mean square over the window's
  samples and the joints (and, for sync, i's neighbours), rad;
- settling time to tolerance tol: the first sample time after which the error stays
  ≤ tol until the end of the run, s (inf if it ends above tol);
- peak torque max |τ| over time and joints, N·m;
- effort ∫‖τ_i‖² dt, N²·m²·s, exact under the zero-order hold (stride 1);
- V(t), the Lyapunov function of docs/theory/index.md §Backstepping, from the recorded global state
  (on a digraph its weighted form of docs/theory/directed-graphs.md, :func:`lyapunov`);
- decay rate: −d ln(err)/dt fitted over the decaying part of the run, 1/s
  (:func:`decay_rate`), to compare with a law's predicted slowest mode.

Under a task with offsets (a formation, :mod:`sync_env.tasks.formation`) every q_i
above is q_i − δ_i (:attr:`Rollout.q_rel`): the errors are those of the task's objective.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from sync_env.baselines.rollout import FloatArray, Rollout

from sync_env.tables import topology as core_topology
from sync_env.topology import all_graphs

# name -> (unit, description) of every entry of summarize()
METRICS: dict[str, tuple[str, str]] = {
    "tracking_at": ("rad", "max_i ‖q_i − q0‖∞ at time t"),
    "tracking_max_after": ("rad", "largest max_i ‖q_i − q0‖∞ from time t to the end"),
    "settling_time": ("s", "time after which max_i ‖q_i − q0‖∞ stays within tol"),
    "rms_tracking": ("rad", "RMS of q_i − q0 over the window, all followers and joints"),
    "rms_sync": ("rad", "RMS of q_i − q_j over the window, neighbour pairs and joints"),
    "rms_velocity": ("rad/s", "RMS of q̇_i − q̇0 over the window"),
    "peak_torque": ("N·m", "max |τ| over time, followers and joints"),
    "effort": ("N²·m²·s", "Σ_i ∫‖τ_i‖² dt"),
    "clip_fraction": ("", "fraction of follower control steps where the torque limit clipped"),
    "return": ("", "the env's episode return per follower (mean over followers)"),
}


# ----------------------------------------------------------------------------- signals


def tracking_error(r: Rollout) -> FloatArray:
    """‖q_i − q0‖∞ per sample, env and follower, (K+1, B, m), rad."""
    return np.max(np.abs(r.q_rel - r.q0[:, None, None, :]), axis=-1)


def velocity_error(r: Rollout) -> FloatArray:
    """‖q̇_i − q̇0‖∞, (K+1, B, m), rad/s."""
    return np.max(np.abs(r.qd - r.qd0[:, None, None, :]), axis=-1)


def graph_in_force(r: Rollout) -> tuple[NDArray[np.int64], FloatArray, FloatArray, FloatArray]:
    """The communication graph at every sample, in neighbour-slot form: (index (m, K),
    weight (S, m, K), mask (S, m, K), pinning (S, m)), S = 1 for a fixed graph (it
    broadcasts), else one row per sample: under a switching topology each sample uses
    the graph in force at its time, as the env does."""
    sc = r.scenario
    topo = core_topology(sc)
    if topo is None:
        index, weight, mask = sc.graph.padded_neighbours
        return index, weight[None], mask[None], sc.graph.pinning[None]
    active = topo.active(np.rint(r.t / sc.dt).astype(np.int64))
    return topo.nbr_index, topo.weight[active], topo.mask[active], topo.pinning[active]


def _neighbour_differences(r: Rollout) -> tuple[FloatArray, FloatArray]:
    """q_i − q_j per neighbour slot, (K+1, B, m, K_max, n), and the slot mask in force,
    (S, 1, m, K_max) with S = 1 or K+1 (see :func:`graph_in_force`)."""
    index, _weight, mask, _pinning = graph_in_force(r)
    q = r.q_rel
    return q[:, :, :, None, :] - q[:, :, index, :], mask[:, None]


def sync_error(r: Rollout) -> FloatArray:
    """max_j ‖q_i − q_j‖∞ over i's neighbours, (K+1, B, m), rad (0 with no neighbours)."""
    diff, mask = _neighbour_differences(r)
    return np.max(np.max(np.abs(diff), axis=-1) * mask, axis=-1)


def network(err: FloatArray) -> FloatArray:
    """The worst follower's error, max over the follower axis: (..., m) -> (...)."""
    return np.max(err, axis=-1)


def lyapunov(r: Rollout, k: FloatArray, p: FloatArray) -> FloatArray:
    """V = ½ eᵀ(H⊗I)e + Σ_i z_iᵀ M_i z_i / (2 p_i), (K+1, B), rad².

    e_i = q_i − q0, ξ = (H⊗I)e, α_i = −k_i ξ_i + q̇0, z_i = q̇_i − α_i, with H = L + B
    of the scenario's graph and M_i the plant's inertia. It needs every follower's
    state and q0, so only an observer of the whole network can compute it.

    On a digraph (any graph of the scenario directed) the weighted form
    V = ½ eᵀ(Q⊗I)e + Σ_i P_i z_iᵀ M_i z_i / (2 p_i), with Qu's weights P
    (:attr:`sync_env.graph.Graph.lyapunov_weights`) and Q = ½(PH + HᵀP) of the graph in
    force: V_s of :mod:`sync_env.agents.lyapunov` at s = 0, which decreases along the
    exact-model closed loop when that module's ``certificate(..., s=0.0)`` holds.
    """
    if any(g.is_directed for g in all_graphs(r.scenario)):
        return _weighted_lyapunov(r, k, p)
    sc = r.scenario
    e = r.q_rel - r.q0[:, None, None, :]  # (K+1, B, m, n)
    # ξ = (H⊗I)e through the sparse neighbour slots, (He)_i = b_i e_i + Σ_j a_ij (e_i − e_j):
    # O(m·degree) per sample, where the dense H costs O(m²) (minutes at m = 1000)
    index, weight, _mask, pinning = graph_in_force(r)  # the graph in force at each sample
    xi = pinning[:, None, :, None] * e
    for slot in range(index.shape[1]):
        xi += weight[:, None, :, slot, None] * (e - e[:, :, index[:, slot], :])
    z = r.qd - (r.qd0[:, None, None, :] - np.asarray(k)[:, None] * xi)
    M = sc.model.mass_matrix(r.q, sc.plant_params)
    kinetic = np.einsum("kbmi,kbmij,kbmj->kbm", z, M, z) / (2.0 * np.asarray(p))
    return 0.5 * np.sum(e * xi, axis=(-1, -2)) + np.sum(kinetic, axis=-1)


def _weighted_lyapunov(r: Rollout, k: FloatArray, p: FloatArray) -> FloatArray:
    """:func:`lyapunov` on a digraph, through the dense Q (small graphs)."""
    sc = r.scenario
    graphs = all_graphs(sc)
    topo = core_topology(sc)
    active = 0 if topo is None else topo.active(np.rint(r.t / sc.dt).astype(np.int64))
    H = np.stack([g.h_matrix for g in graphs])[active]  # (m, m) or (K+1, m, m)
    Q = np.stack([g.lyapunov_matrix for g in graphs])[active]
    P = np.stack([g.lyapunov_weights for g in graphs])[active]
    e = r.q - r.q0[:, None, None, :]  # (K+1, B, m, n)
    if topo is None:
        xi = np.einsum("ij,kbjn->kbin", H, e)
        quad = np.einsum("kbin,ij,kbjn->kb", e, Q, e)
        weight = P / np.asarray(p)
    else:
        xi = np.einsum("kij,kbjn->kbin", H, e)
        quad = np.einsum("kbin,kij,kbjn->kb", e, Q, e)
        weight = (P / np.asarray(p))[:, None, :]
    z = r.qd - (r.qd0[:, None, None, :] - np.asarray(k)[:, None] * xi)
    M = sc.model.mass_matrix(r.q, sc.plant_params)
    kinetic = np.einsum("kbmi,kbmij,kbmj->kbm", z, M, z) * weight / 2.0
    return 0.5 * quad + np.sum(kinetic, axis=-1)


# ----------------------------------------------------------------------------- reductions


def sample_index(t: FloatArray, times: Sequence[float]) -> NDArray[np.int64]:
    """Index of the sample nearest to each time in ``times`` (s); raises outside the run."""
    t_arr = np.asarray(times, dtype=float)
    if np.any(t_arr < t[0] - 1e-12) or np.any(t_arr > t[-1] + 1e-9):
        raise ValueError(f"times {list(times)} s must lie within the run [{t[0]}, {t[-1]}] s")
    return np.clip(np.round((t_arr - t[0]) / (t[1] - t[0])).astype(np.int64), 0, len(t) - 1)


def value_at(t: FloatArray, signal: FloatArray, times: Sequence[float]) -> FloatArray:
    """``signal`` (K+1, ...) at the samples nearest ``times``: (len(times), ...)."""
    return signal[sample_index(t, times)]


def max_after(t: FloatArray, signal: FloatArray, t_start: float) -> FloatArray:
    """Largest value of ``signal`` (K+1, ...) from ``t_start`` (s) to the end: (...)."""
    return np.max(signal[sample_index(t, [t_start])[0] :], axis=0)


def window_mask(t: FloatArray, window: tuple[float, float]) -> NDArray[np.bool_]:
    lo, hi = window
    if not lo < hi:
        raise ValueError(f"window must be (start, end) with start < end, got {window}")
    mask = (t >= lo - 1e-12) & (t <= hi + 1e-12)
    if not mask.any():
        raise ValueError(f"window {window} s holds no sample of the run [{t[0]}, {t[-1]}] s")
    return mask


def rms_tracking(r: Rollout, window: tuple[float, float]) -> FloatArray:
    """RMS of q_i − q0 over the window's samples and joints, (B, m), rad."""
    d = (r.q_rel - r.q0[:, None, None, :])[window_mask(r.t, window)]
    return np.sqrt(np.mean(d * d, axis=(0, -1)))


def rms_velocity(r: Rollout, window: tuple[float, float]) -> FloatArray:
    """RMS of q̇_i − q̇0 over the window, (B, m), rad/s."""
    d = (r.qd - r.qd0[:, None, None, :])[window_mask(r.t, window)]
    return np.sqrt(np.mean(d * d, axis=(0, -1)))


def rms_sync(r: Rollout, window: tuple[float, float]) -> FloatArray:
    """RMS of q_i − q_j over the window, i's neighbours j and joints, (B, m), rad."""
    diff, mask = _neighbour_differences(r)
    inside = window_mask(r.t, window)
    mask = np.broadcast_to(mask, (diff.shape[0], 1, *mask.shape[2:]))[inside]  # (W, 1, m, K_max)
    sq = np.mean(diff[inside] ** 2, axis=-1) * mask  # (W, B, m, K_max), joints averaged
    count = np.maximum(np.sum(mask, axis=(0, -1)), 1.0)  # neighbour-samples in the window
    return np.sqrt(np.sum(sq, axis=(0, -1)) / count)


def settling_time(t: FloatArray, err: FloatArray, tol: float) -> FloatArray:
    """First time after which ``err`` (K+1, ...) stays ≤ tol to the end, (...), s.

    0 if it never exceeds tol; inf if the last sample is above tol (or NaN: diverged).
    """
    if not tol > 0:
        raise ValueError(f"tolerance must be > 0, got {tol}")
    outside = ~(err <= tol)  # NaN counts as outside
    last = len(t) - 1 - np.argmax(outside[::-1], axis=0)  # last index outside
    settled = np.where(last + 1 < len(t), t[np.minimum(last + 1, len(t) - 1)], np.inf)
    return np.where(outside.any(axis=0), settled, t[0])


def peak_torque(r: Rollout) -> FloatArray:
    """max |τ| over time and joints, (B, m), N·m (applied torque)."""
    return np.nanmax(np.abs(r.tau), axis=(0, -1))


def effort(r: Rollout) -> FloatArray:
    """∫‖τ_i‖² dt, (B, m), N²·m²·s: the held torques' exact integral when stride = 1."""
    return np.nansum(np.sum(r.tau * r.tau, axis=-1), axis=0) * (r.dt * r.stride)


def clip_fraction(r: Rollout) -> FloatArray:
    """Fraction of recorded control steps in which follower i's torque was clipped, (B, m)."""
    return np.mean(r.clipped, axis=0)


def joint_clip_counts(r: Rollout) -> NDArray[np.int64]:
    """Recorded control steps in which joint k of follower i was clipped (its commanded
    torque differs from the applied one), (B, m, n)."""
    return np.sum(r.tau_cmd != r.tau, axis=0, where=np.isfinite(r.tau), dtype=np.int64)


def peak_torque_ratio(r: Rollout) -> FloatArray:
    """max |τ_k| / τ_max,k over time, per joint k, (B, m, n): how close each joint came
    to its torque limit (1: at it); NaN without a torque limit."""
    limits = r.scenario.torque_limits
    if limits is None:
        return np.full(r.tau.shape[1:], np.nan)
    return np.nanmax(np.abs(r.tau), axis=0) / limits


def outside_position_limits(r: Rollout) -> FloatArray:
    """Fraction of recorded samples in which some joint of follower i is outside the
    scenario's position limits, (B, m); 0 when it has none."""
    limits = r.scenario.position_limits
    if limits is None:
        return np.zeros(r.q.shape[1:3])
    low, high = limits
    with np.errstate(invalid="ignore"):  # a diverged env's NaN samples count as inside
        outside = np.any((r.q < low) | (r.q > high), axis=-1)
    return np.mean(outside, axis=0)


# Below this the fit of decay_rate stops, rad: 14x the ≈ 7e-7 rad floor that the 1 kHz
# zero-order hold leaves in the paper case, so sampling effects do not bend the fit.
RATE_FLOOR = 1e-5


def decay_rate(
    t: FloatArray, err: FloatArray, floor: float = RATE_FLOOR, min_samples: int = 10
) -> FloatArray:
    """The measured convergence rate of ``err`` (K+1, ...), (...), 1/s: −slope of the
    least-squares line through ln err against t over the decaying part's second half.

    The decaying part runs from the error's peak to the first later sample at or below
    ``floor`` (rad; the end of the run if it never gets there). Its first half is left
    out so that the faster modes have died away and the slowest one dominates: for
    err ∝ exp(−rate·t) the fit returns rate exactly. NaN where the part has fewer than
    ``min_samples`` samples, or the run diverged (a non-finite error). A run that does
    not decay gives a rate near 0 (or negative: growing).
    """
    if not floor > 0:
        raise ValueError(f"floor must be > 0 rad, got {floor}")
    if min_samples < 2:
        raise ValueError(f"min_samples must be >= 2, got {min_samples}")
    flat = np.asarray(err, dtype=float).reshape(len(t), -1)
    out = np.full(flat.shape[1], np.nan)
    for col in range(flat.shape[1]):
        e = flat[:, col]
        if not np.all(np.isfinite(e)):
            continue
        start = int(np.argmax(e))
        below = np.flatnonzero(e[start:] <= floor)
        end = start + (int(below[0]) if len(below) else len(e) - start - 1)
        lo = start + (end - start) // 2
        if end + 1 - lo < min_samples or np.any(e[lo : end + 1] <= 0):
            continue
        slope = np.polyfit(t[lo : end + 1], np.log(e[lo : end + 1]), 1)[0]
        out[col] = -slope
    return out.reshape(np.shape(err)[1:])


# ----------------------------------------------------------------------------- summary


def summarize(
    r: Rollout,
    times: Sequence[float] = (1.0, 2.0, 5.0),
    window: tuple[float, float] | None = None,
    tol: float = 1e-3,
) -> dict[str, FloatArray]:
    """The standard metrics of each env, name -> (B,) (keys in :data:`METRICS`, with
    the time or tolerance appended, e.g. "tracking_at_1s", "settling_time_0.001").

    Errors are the worst follower's, RMS values the RMS over followers, peak torque
    the largest, effort the sum and clip fraction the mean over followers.

    Args:
        times: s, where to report the tracking error (and from where its maximum).
        window: (start, end) s for the RMS errors; default the second half of the run.
        tol: settling tolerance, rad.
    """
    out = _metrics(r, times, window, tol, over_followers=True)
    out["diverged"] = r.diverged.astype(float)
    out["return"] = np.mean(r.returns, axis=-1)
    return out


def follower_summary(
    r: Rollout,
    times: Sequence[float] = (1.0, 2.0, 5.0),
    window: tuple[float, float] | None = None,
    tol: float = 1e-3,
) -> dict[str, FloatArray]:
    """The same metrics per follower, name -> (B, m)."""
    return _metrics(r, times, window, tol, over_followers=False)


def _metrics(
    r: Rollout,
    times: Sequence[float],
    window: tuple[float, float] | None,
    tol: float,
    over_followers: bool,
) -> dict[str, FloatArray]:
    """The metrics per follower (B, m), or reduced over the followers to (B,)."""
    window = (r.t[-1] / 2, r.t[-1]) if window is None else window
    track = tracking_error(r)  # (K+1, B, m)
    if over_followers:
        track = network(track)
    out: dict[str, FloatArray] = {}
    for tt, v in zip(times, value_at(r.t, track, times), strict=True):
        out[f"tracking_at_{tt:g}s"] = v
    for tt in times:
        out[f"tracking_max_after_{tt:g}s"] = max_after(r.t, track, tt)
    out[f"settling_time_{tol:g}"] = settling_time(r.t, track, tol)
    per = {  # each (B, m)
        "rms_tracking": rms_tracking(r, window),
        "rms_sync": rms_sync(r, window),
        "rms_velocity": rms_velocity(r, window),
        "peak_torque": peak_torque(r),
        "effort": effort(r),
        "clip_fraction": clip_fraction(r),
    }
    if over_followers:
        for key in ("rms_tracking", "rms_sync", "rms_velocity"):
            per[key] = np.sqrt(np.mean(per[key] ** 2, axis=-1))
        per["peak_torque"] = np.max(per["peak_torque"], axis=-1)
        per["effort"] = np.sum(per["effort"], axis=-1)
        per["clip_fraction"] = np.mean(per["clip_fraction"], axis=-1)
    out.update(per)
    return out


def metric_unit(key: str) -> str:
    """The unit of a summarize() key ("" if dimensionless or unknown)."""
    if key.startswith("settling_time"):
        return "s"
    for name, (unit, _) in METRICS.items():
        if key.startswith(name):
            return unit
    return ""
