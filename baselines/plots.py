"""Figures of recorded rollouts (matplotlib, imported lazily, no pyplot global state).

Every function takes :class:`sync_env.baselines.rollout.Rollout` objects (env 0 is plotted) and
returns a ``matplotlib.figure.Figure``; :func:`sync_env.baselines.output.save_figure` writes it as
PNG atomically. One colour per follower throughout, the leader in dashed black; error
plots are on a log scale because the errors span many decades.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from sync_env.baselines import metrics
from sync_env.baselines.rollout import Rollout

from sync_env.extras import MissingExtraError, install_hint

if TYPE_CHECKING:  # matplotlib is imported only when a figure is drawn
    from matplotlib.figure import Figure

LEADER_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.2}
FLOOR = 1e-16  # rad: errors below this are drawn at the floor of the log axis


def _figure(rows: int, cols: int, width: float = 5.2, height: float = 3.0) -> Figure:
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MissingExtraError(f"figures need matplotlib: {install_hint('plot')}") from exc
    fig = Figure(figsize=(width * cols, height * rows), layout="constrained")
    fig.set_dpi(110)
    return fig


def follower_colour(i: int) -> str:
    return f"C{i % 10}"


def _titles(labels: Sequence[str], n: int) -> list[str]:
    return list(labels) if labels else [""] * n


def joint_panels(
    rollouts: Sequence[Rollout],
    labels: Sequence[str],
    quantity: str,
    title: str,
    zoom: float | None = 1.5,
) -> Figure:
    """Joint angles (``quantity="q"``) or velocities ("qd") of every follower against
    the leader: one row per joint, one column per rollout, each with a narrow panel
    zoomed on the first ``zoom`` seconds (the start transient; None: no zoom)."""
    if quantity not in ("q", "qd"):
        raise ValueError(f"quantity must be 'q' or 'qd', got {quantity!r}")
    n = rollouts[0].q.shape[-1]
    zoomed = zoom is not None and rollouts[0].t[-1] > 2 * zoom
    per = 2 if zoomed else 1
    fig = _figure(n, len(rollouts), width=6.4 if zoomed else 5.2)
    ratios = [3.0, 1.2] * len(rollouts) if zoomed else [1.0] * len(rollouts)
    axes = fig.subplots(n, per * len(rollouts), squeeze=False, gridspec_kw={"width_ratios": ratios})
    unit, symbol = ("rad", "q") if quantity == "q" else ("rad/s", "q̇")
    for c, (r, label) in enumerate(zip(rollouts, _titles(labels, len(rollouts)), strict=True)):
        data = getattr(r, quantity)[:, 0]  # (K+1, m, n)
        leader = r.q0 if quantity == "q" else r.qd0
        for j in range(n):
            for z in range(per):
                ax = axes[j, per * c + z]
                sel = slice(None) if z == 0 else r.t <= zoom
                for i in range(data.shape[1]):
                    ax.plot(
                        r.t[sel],
                        data[sel, i, j],
                        color=follower_colour(i),
                        linewidth=1.0,
                        label=f"follower {i + 1}",
                    )
                ax.plot(r.t[sel], leader[sel, j], label="leader", **LEADER_STYLE)
                ax.grid(alpha=0.3)
                if z == 0:
                    ax.set_ylabel(f"{symbol}{j + 1} [{unit}]")
                if j == 0:
                    ax.set_title(label if z == 0 else f"first {zoom:g} s", fontsize=10)
                if j == n - 1:
                    ax.set_xlabel("time t [s]")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncol=len(names), fontsize=9)
    fig.suptitle(title)
    return fig


def error_panels(
    rollouts: Sequence[Rollout],
    labels: Sequence[str],
    kind: str,
    title: str,
) -> Figure:
    """Per-follower error on a log scale, one column per rollout.

    ``kind``: "tracking" (‖q_i − q0‖∞), "sync" (max_j ‖q_i − q_j‖∞ over neighbours) or
    "velocity" (‖q̇_i − q̇0‖∞).
    """
    fn = {"tracking": metrics.tracking_error, "sync": metrics.sync_error, "velocity": metrics.velocity_error}
    if kind not in fn:
        raise ValueError(f"kind must be one of {sorted(fn)}, got {kind!r}")
    ylabel = {
        "tracking": "‖q_i − q0‖∞ [rad]",
        "sync": "max_j ‖q_i − q_j‖∞ [rad]",
        "velocity": "‖q̇_i − q̇0‖∞ [rad/s]",
    }[kind]
    fig = _figure(1, len(rollouts), height=3.4)
    axes = fig.subplots(1, len(rollouts), squeeze=False, sharey=True)[0]
    for ax, r, label in zip(axes, rollouts, _titles(labels, len(rollouts)), strict=True):
        err = fn[kind](r)[:, 0]  # (K+1, m)
        for i in range(err.shape[1]):
            ax.semilogy(
                r.t,
                np.maximum(err[:, i], FLOOR),
                color=follower_colour(i),
                linewidth=1.0,
                label=f"follower {i + 1}",
            )
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("time t [s]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_ylabel(ylabel)
    fig.suptitle(title)
    return fig


def network_error(
    rollouts: Sequence[Rollout], labels: Sequence[str], title: str, tol: float | None = None
) -> Figure:
    """The network's tracking error max_i ‖q_i − q0‖∞ of several rollouts on one log
    axis (one colour per rollout here: the curves are controllers, not followers)."""
    fig = _figure(1, 1, width=7.5, height=4.0)
    ax = fig.subplots()
    for c, (r, label) in enumerate(zip(rollouts, labels, strict=True)):
        err = metrics.network(metrics.tracking_error(r))[:, 0]
        ax.semilogy(r.t, np.maximum(err, FLOOR), color=f"C{c % 10}", linewidth=1.0, label=label)
    if tol is not None:
        ax.axhline(tol, color="grey", linestyle=":", linewidth=1.0, label=f"tolerance {tol:g} rad")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("max_i ‖q_i − q0‖∞ [rad]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title)
    return fig


def signal_panels(
    rollouts: Sequence[Rollout],
    labels: Sequence[str],
    signal: str,
    ylabel: str,
    title: str,
    log: bool = True,
) -> Figure:
    """A recorded internal signal (``rollout.signals[signal]``), one column per rollout.
    Signals of shape (K+1, B) are drawn as one network curve, (K+1, B, m) per follower."""
    fig = _figure(1, len(rollouts), height=3.4)
    axes = fig.subplots(1, len(rollouts), squeeze=False)[0]
    for ax, r, label in zip(axes, rollouts, _titles(labels, len(rollouts)), strict=True):
        if signal not in r.signals:
            raise KeyError(f"the rollout recorded no signal {signal!r}; it has {sorted(r.signals)}")
        data = r.signals[signal][:, 0]
        plot: Any = ax.semilogy if log else ax.plot
        if data.ndim == 1:
            plot(r.t, np.maximum(data, FLOOR) if log else data, color="C0", linewidth=1.0, label="network")
        else:
            for i in range(data.shape[1]):
                y = np.maximum(data[:, i], FLOOR) if log else data[:, i]
                plot(r.t, y, color=follower_colour(i), linewidth=1.0, label=f"follower {i + 1}")
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("time t [s]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(title)
    return fig


def torque_share(rollout: Rollout, title: str, signal: str = "estimate") -> Figure:
    """Applied torque τ_i (solid) against the part a controller signal carries (dashed,
    e.g. the RBF network's Ŵᵀφ), one row per joint, one colour per follower. The y axis
    spans the second half of the run (the start transient goes off scale)."""
    if signal not in rollout.signals:
        raise KeyError(f"the rollout recorded no signal {signal!r}; it has {sorted(rollout.signals)}")
    part = rollout.signals[signal][1:, 0]  # sample k+1 holds the value of step k, (K, m, n)
    tau = rollout.tau[:, 0]
    t = rollout.t[:-1]
    n = tau.shape[-1]
    fig = _figure(n, 1, width=9.0, height=2.8)
    axes = fig.subplots(n, 1, squeeze=False, sharex=True)[:, 0]
    for j, ax in enumerate(axes):
        for i in range(tau.shape[1]):
            ax.plot(t, tau[:, i, j], color=follower_colour(i), linewidth=1.0, label=f"τ, follower {i + 1}")
            ax.plot(
                t,
                part[:, i, j],
                color=follower_colour(i),
                linewidth=1.0,
                linestyle="--",
                label=f"Ŵᵀφ, follower {i + 1}",
            )
        ax.set_ylabel(f"joint {j + 1} torque [N·m]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time t [s]")
    late = tau[t >= t[-1] / 2]  # scale to the second half: the start transient would hide it
    for j, ax in enumerate(axes):
        lo, hi = np.nanmin(late[..., j]), np.nanmax(late[..., j])
        pad = max(0.5 * (hi - lo), 1.0)
        ax.set_ylim(lo - pad, hi + pad)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncol=tau.shape[1], fontsize=8)
    fig.suptitle(title)
    return fig
