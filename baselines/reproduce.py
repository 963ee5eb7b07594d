"""``sync-env reproduce``: the paper's Section 4 simulation with the corrected laws.

Runs Case 1 (backstepping, Table 1) and Case 2 (RBF adaptive law, Table 2), each as
the paper prints it (eq. 9 / eq. 31 with the sign errors corrected, q0 broadcast to
every follower as they need) and as the corrected neighbour-only default, plus the
checks that explain the numbers: the default without sample-and-hold compensation,
the adaptive law with its network switched off (Γ = 0), a model-free PD baseline,
and the default at a 10 kHz control rate (≈ continuous evaluation, the reference of
docs/theory/index.md §Backstepping). Writes PNG figures equivalent to the paper's Figs. 5–12 plus V(t) and
‖Ŵ(t)‖, and the metrics table as Markdown, CSV and JSON.

    sync-env reproduce                      # full run, results/reproduce/
    sync-env reproduce --quick --out /tmp/r # 2 s smoke run
    sync-env reproduce --scenario ur5       # 4 UR5s (urdf extra), results/reproduce-ur5/

``--scenario ur5`` / ``planar10`` run the same laws (backstepping, PD, the RBF adaptive
law) on a network of URDF or ten-link planar arms (:data:`ROBOT_CASES`) and write their
figures and table; an RBF network too large to build for that many joints is reported
as not run, with the reason, instead of exhausting memory.

An existing non-empty output folder is never overwritten silently: the run goes to a
new timestamped folder beside it unless ``--overwrite`` is given.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sync_env.agents import (
    BacksteppingController,
    ComputedTorqueController,
    Controller,
    PDController,
    RBFAdaptiveController,
)
from sync_env.agents.rbf_network import leader_region_network
from sync_env.agents.registry import law, make_controller
from sync_env.baselines import metrics, plots, progress
from sync_env.baselines.arguments import CommandParser, UsageError, folder_path, positive_float
from sync_env.baselines.output import json_text, png_bytes, stamped_sibling, write_folder
from sync_env.baselines.rollout import Rollout
from sync_env.baselines.runner import control_steps, run
from sync_env.baselines.scenarios import build_scenario

from sync_env import presets
from sync_env.extras import require
from sync_env.spec import AgentSpec, describe_agents

DEFAULT_OUT = Path("results/reproduce")
BROADCAST_ALL = {"position": "all"}  # the paper variants need q0 at every follower
TOL = 1e-3  # rad, settling tolerance of the reference (docs/theory/index.md §Backstepping)
ZOH_CHECK_HORIZON = 6.0  # s: the 10 kHz run is 10x the steps; 6 s covers the 1, 2, 5 s figures

# The reference behaviour of Case 1 (exact model, controller evaluated continuously), as
# the theory page states it. Quoted, not measured: the table prints it for comparison.
REFERENCE_SOURCE = "docs/theory/index.md §Backstepping"
REFERENCE = {
    "tracking_at_1s": 7e-4,
    "tracking_at_2s": 3e-6,
    "tracking_max_after_5s": 1e-8,  # "below 1e-8 from 5 s on"
    f"settling_time_{TOL:g}": 0.94,
    "peak_torque": 737.0,
}

Build = Callable[[tuple[AgentSpec, ...]], Controller]


@dataclass(frozen=True)
class Case:
    """One run of the reproduction.

    Attributes:
        key: file-name-safe id.
        group: "Case 1", "Case 2" or "baseline".
        label: what is run, for the table and legends.
        build: controller factory from the agent specs.
        overrides: Scenario overrides on the ``scenario`` preset.
        horizon: run length in s (None: the command's horizon).
        scenario: the preset the case runs on.
    """

    key: str
    group: str
    label: str
    build: Build
    overrides: dict[str, Any] = field(default_factory=dict)
    horizon: float | None = None
    scenario: str = "paper"


class CaseUnavailableError(Exception):
    """A case that cannot run here; the table reports the reason instead of numbers."""


CASES: tuple[Case, ...] = (
    Case(
        "case1-paper",
        "Case 1",
        "eq. 9 as printed (g sign fixed, e = q − q0), Table 1",
        lambda s: BacksteppingController(s, variant="paper"),
        {"broadcast": BROADCAST_ALL},
    ),
    Case(
        "case1-default",
        "Case 1",
        "neighbour-only backstepping (corrected), Table 1",
        lambda s: BacksteppingController(s),
    ),
    Case(
        "case1-plain-hold",
        "Case 1",
        "neighbour-only, no hold compensation (plain ZOH)",
        lambda s: BacksteppingController(s, hold_compensation=False),
    ),
    Case(
        "case1-10khz",
        "Case 1",
        "neighbour-only at dt = 0.1 ms (≈ continuous), 0–6 s",
        lambda s: BacksteppingController(s),
        {"dt": 1e-4},
        horizon=ZOH_CHECK_HORIZON,
    ),
    Case(
        "case2-paper",
        "Case 2",
        "eq. 31 (update sign fixed), Table 2, paper's 2 Gaussians",
        lambda s: RBFAdaptiveController(s, preset="paper", variant="paper"),
        {"broadcast": BROADCAST_ALL},
    ),
    Case(
        "case2-default",
        "Case 2",
        "neighbour-only adaptive, working RBF network",
        lambda s: RBFAdaptiveController(s),
    ),
    Case(
        "case2-no-learning",
        "Case 2",
        "neighbour-only adaptive, network off (Γ = 0)",
        lambda s: RBFAdaptiveController(s, gamma=0.0),
    ),
    Case("pd", "baseline", "model-free distributed PD (K_p = 400, K_d = 40)", lambda s: PDController(s)),
)
QUICK_SKIP = ("case1-10khz",)  # the dt → 0 check is the slow one

MAX_RBF_FEATURES = 20_000  # beyond this a 1-env step costs milliseconds per follower
RBF_BUILD_MEMORY = 2 * 2**30  # bytes the RBF network may allocate while it is built


@contextlib.contextmanager
def memory_cap(extra: int) -> Iterator[None]:
    """Limit this process's address space to its current size plus ``extra`` bytes, so
    that an oversized allocation raises MemoryError instead of exhausting the machine
    (Linux; elsewhere no limit is set)."""
    try:
        import resource

        with open("/proc/self/statm") as f:
            used = int(f.read().split()[0]) * resource.getpagesize()
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        yield
        return
    cap = used + extra if hard == resource.RLIM_INFINITY else min(used + extra, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def tractable_rbf(specs: tuple[AgentSpec, ...], **kwargs: Any) -> RBFAdaptiveController:
    """``RBFAdaptiveController(specs, **kwargs)``, or :class:`CaseUnavailableError` when its
    network is too large for the robot's joint count: it is built under a
    :data:`RBF_BUILD_MEMORY` cap and refused above :data:`MAX_RBF_FEATURES` features."""
    n = specs[0].n_dof
    try:
        with memory_cap(RBF_BUILD_MEMORY):
            controller = RBFAdaptiveController(specs, **kwargs)
    except MemoryError:
        raise CaseUnavailableError(
            f"the RBF network for n = {n} joints needs more than {RBF_BUILD_MEMORY / 2**30:g} GB"
        ) from None
    features = controller.network.num_features
    if features > MAX_RBF_FEATURES:
        raise CaseUnavailableError(f"the RBF network for n = {n} joints has {features:,} features")
    return controller


def leader_rbf(scenario: str, structured: bool = False, **kwargs: Any) -> Build:
    """A Build of :func:`tractable_rbf` on :func:`sync_env.agents.rbf_network.leader_network` (or,
    with ``structured``, :func:`sync_env.agents.rbf_network.leader_structured_network`) placed on
    the named scenario preset's leader (:func:`leader_region_network`). ``kwargs``: the
    controller's gains."""

    def build(specs: tuple[AgentSpec, ...]) -> Controller:
        kind = "leader-structured" if structured else "leader"
        net = leader_region_network(build_scenario(scenario, {}), kind)
        return tractable_rbf(specs, network=net, **kwargs)

    return build


# The RBF law on the robot scenarios (measured on ur5, RMS tracking over 4–8 s): the
# working network (paper arm's ±1 rad grid) with Γ = 5000 diverges within 2 s; on the
# leader's region Γ is bounded by the learning loop M s² + k_z s + Γ‖φ‖², sampled at dt:
# Γ‖φ‖²·dt²/λmin(M) ≪ 1, with ‖φ‖² ≈ 68 for the UR5's 534 features (24 for the paper
# arm's 178), so Γ = 20 (ratio 0.09); Γ = 40, 80: 0.020, 0.029 rad at k = 50, p = 40,
# k_z = 10, Γ = 500+ drives the wrists past 1 rad. Without the model's gravity term the
# arms sag while Ŵ is still 0 (Γ = 0: 1.4 rad at k = 10, p = 40, k_z = 5; 0.06 at k = 50,
# k_z = 10), so k = 80 and p = 200 stiffen the position loop; k_z = 14 (dt·k_z/λmin = 0.89)
# beat 10 (0.0070 against 0.0090 at Γ = 80). The working preset's learn_limit 0.1 rad/s
# stays (1 rad/s: 0.21 against 0.020 rad at Γ = 40, k = 50); σ = 0 (no leak). The error
# left (0.0044 rad) is the shoulder's (joint 2 carries the gravity, M_22 = 2.9 against the
# last wrist's 0.017 kg·m²): its learning loop has ζ = k_z/(2√(Γ‖φ‖²M_cc)) ≈ 0.1 at the
# k_z the wrist allows, so a larger Γ there rings (gamma_joint 8, 16, 4, 1, 1, 1: 0.022
# rad) and a smaller one damps it: gamma_joint 0.25, 0.25, 0.5, 1, 1, 1: 0.0026 rad.
UR5_RBF = {
    "k": 80.0,
    "p": 200.0,
    "k_z": 14.0,
    "gamma": 20.0,
    "gamma_joint": (0.25, 0.25, 0.5, 1.0, 1.0, 1.0),
    "sigma": 0.0,
    "learn_limit": 0.1,
}

# Composite learning on the robots (sync_env.agents.rbf, errata 24): the structured network on
# the leader's region without its Coriolis terms (126 features for the UR5, 330 for the
# ten-link arm); Γ = 0; λ = 0.9999 forgets over 10 s at 1 kHz; each robot's
# backstepping gains. Measured (10 s): ur5 at most 5.7e-4 rad from 5 s on, RMS 7.1e-5,
# peak 46 N·m (with the Coriolis terms, 774 features: 4.9e-4 rad, 100 N·m, 5x the
# time), against the gradient law's 0.014; planar10 7.1e-4 rad, RMS 1.0e-4, against 0.105.
COMPOSITE_RBF = {
    "gamma": 0.0,
    "sigma": 0.0,
    "learning": "composite",
    "covariance": 1000.0,
    "forgetting": 0.9999,
    "clip_estimate": True,
    "anti_windup": False,
}
UR5_RBF_COMPOSITE = {"k": 10.0, "p": 40.0, "k_z": 5.0, **COMPOSITE_RBF}
PLANAR10_RBF_COMPOSITE = {"k": 10.0, "p": 200.0, "k_z": 40.0, **COMPOSITE_RBF}


def preset_gains_text(law_name: str, scenario: str) -> str:
    """The gains scenario preset ``scenario`` names for ``law_name`` (sync_env.presets.LAWS),
    as the table writes them: "k = 10, p = 40, k_z = 5" or "K_p = 400, K_d = 3"."""
    options = presets.LAWS[scenario][law_name]
    entry = law(law_name)
    chosen = entry.presets[options[entry.preset_keyword]]
    if law_name == "pd":
        return f"K_p = {chosen.kp:g}, K_d = {chosen.kd:g}"
    return ", ".join(f"{name} = {getattr(chosen, name)[0]:g}" for name in ("k", "p", "k_z"))


def composite_case(robot: str, options: dict[str, Any]) -> Case:
    """The robot scenario's RBF row with composite learning on its leader-region
    structured network."""
    gains = ", ".join(f"{name} = {options[name]:g}" for name in ("k", "p", "k_z"))
    return Case(
        f"{robot}-rbf-composite",
        robot,
        f"neighbour-only adaptive, composite least squares, structured network, {gains}",
        leader_rbf(robot, structured=True, **options),
        scenario=robot,
    )


# planar10 (RMS tracking over 4–8 s, k = 10, p = 200, k_z = 40): the working network
# with Γ = 5000, 0.56 rad over 5–10 s; on the leader's region Γ = 20: 0.107 (Γ = 0: 0.16,
# 5, 10, 60: 0.21, 0.19, 0.22); k = 20, p = 400: 0.099 with the 500 N·m limit reached;
# Γ cut on the heavy base joints (gamma_joint ∝ 1/M_cc or 1/√M_cc): 0.21. A weak result:
# the ten-link chain's learning is limited by more than the sampled loop.
PLANAR10_RBF = {"k": 10.0, "p": 200.0, "k_z": 40.0, "gamma": 20.0, "sigma": 0.0, "learn_limit": 0.1}

# Other robots: the same laws on the ur5 and planar10 presets (sync_env.scenario). Gains
# are set by the sampled-data limit dt·(k_z/λmin(M) + k·d_i) < 1 (sync_env.agents.backstepping):
# λmin(M) is 0.0158 kg·m² for the UR5 (its last wrist link), 0.051 for the ten-link arm
# (its armature), d_i = 3 on the pinned ring.
ROBOT_CASES: dict[str, tuple[Case, ...]] = {
    "ur5": (
        Case(
            "ur5-backstepping",
            "ur5",
            f"neighbour-only backstepping, {preset_gains_text('backstepping', 'ur5')}",
            lambda s: make_controller("backstepping", s),
            scenario="ur5",
        ),
        Case(
            "ur5-pd",
            "ur5",
            f"model-free distributed PD, {preset_gains_text('pd', 'ur5')}",
            lambda s: make_controller("pd", s),
            scenario="ur5",
        ),
        Case(
            "ur5-computed-torque",
            "ur5",
            "nominal-model computed-torque consensus (default gains)",
            lambda s: ComputedTorqueController(s),
            scenario="ur5",
        ),
        Case(
            "ur5-rbf",
            "ur5",
            "neighbour-only adaptive, leader-region RBF network, k = 80, p = 200, k_z = 14, Γ = 5–20",
            leader_rbf("ur5", **UR5_RBF),
            scenario="ur5",
        ),
        composite_case("ur5", UR5_RBF_COMPOSITE),
    ),
    "planar10": (
        Case(
            "planar10-backstepping",
            "planar10",
            f"neighbour-only backstepping, {preset_gains_text('backstepping', 'planar10')}",
            lambda s: make_controller("backstepping", s),
            scenario="planar10",
        ),
        Case(
            "planar10-pd",
            "planar10",
            f"model-free distributed PD, {preset_gains_text('pd', 'planar10')}",
            lambda s: make_controller("pd", s),
            scenario="planar10",
        ),
        Case(
            "planar10-rbf",
            "planar10",
            "neighbour-only adaptive, leader-region RBF network, k = 10, p = 200, k_z = 40, Γ = 20",
            leader_rbf("planar10", **PLANAR10_RBF),
            scenario="planar10",
        ),
        composite_case("planar10", PLANAR10_RBF_COMPOSITE),
    ),
}


# ----------------------------------------------------------------------------- running


def run_cases(
    cases: Sequence[Case], horizon: float, progress: bool = True, skipped: dict[str, str] | None = None
) -> dict[str, Rollout]:
    """Run every case (one env each, the scenario's fixed start) with one progress bar;
    a case whose controller raises :class:`CaseUnavailableError` is left out, its reason put
    in ``skipped`` (key -> reason) when given."""
    scenarios = {c.key: build_scenario(c.scenario, c.overrides) for c in cases}
    horizons = {c.key: min(horizon, c.horizon) if c.horizon else horizon for c in cases}
    total = sum(control_steps(scenarios[c.key], horizons[c.key]) for c in cases)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="step", desc="reproduce", dynamic_ncols=True)
    out: dict[str, Rollout] = {}
    try:
        for c in cases:
            sc = scenarios[c.key]
            if bar is not None:
                bar.set_description(c.key)
            try:
                controller = c.build(describe_agents(sc))
            except CaseUnavailableError as exc:
                if skipped is not None:
                    skipped[c.key] = str(exc)
                if bar is not None:
                    bar.update(control_steps(sc, horizons[c.key]))
                continue
            out[c.key] = run(controller, sc, horizon=horizons[c.key], progress=bar)
    finally:
        if bar is not None:
            bar.close()
    return out


def case_metrics(r: Rollout) -> tuple[dict[str, float], dict[str, list[float]]]:
    """(network metrics, per-follower metrics) of a single-env rollout, JSON-ready."""
    end = float(r.t[-1])
    times = tuple(t for t in (1.0, 2.0, 5.0) if t <= end + 1e-9)
    window = (end / 2, end)
    overall = metrics.summarize(r, times=times, window=window, tol=TOL)
    per = metrics.follower_summary(r, times=times, window=window, tol=TOL)
    return ({k: float(v[0]) for k, v in overall.items()}, {k: v[0].tolist() for k, v in per.items()})


# ----------------------------------------------------------------------------- table

COLUMNS: tuple[tuple[str, str], ...] = (
    ("tracking_at_1s", "err @1 s [rad]"),
    ("tracking_at_2s", "err @2 s [rad]"),
    ("tracking_at_5s", "err @5 s [rad]"),
    ("tracking_max_after_5s", "max err ≥5 s [rad]"),
    (f"settling_time_{TOL:g}", f"settle {TOL:g} rad [s]"),
    ("rms_tracking", "RMS err, 2nd half [rad]"),
    ("rms_sync", "RMS sync, 2nd half [rad]"),
    ("peak_torque", "peak |τ| [N·m]"),
    ("effort", "∫‖τ‖² dt [N²·m²·s]"),
)


def _fmt(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if math.isinf(v):
        return "never"
    return f"{v:.3g}"


def network_share(r: Rollout) -> float:
    """1 − RMS(τ − Ŵᵀφ) / RMS(τ) over the second half of the run: how much of the
    applied torque the adaptive law's network supplies (1: all of it)."""
    late = r.t[:-1] >= r.t[-1] / 2
    tau = r.tau[late, 0]
    rest = tau - r.signals["estimate"][1:][late, 0]  # sample k+1 holds step k's estimate
    return float(1.0 - np.sqrt(np.mean(rest**2)) / np.sqrt(np.mean(tau**2)))


def build_rows(
    cases: Sequence[Case], rollouts: dict[str, Rollout], skipped: dict[str, str] | None = None
) -> list[dict[str, Any]]:
    rows = []
    for c in cases:
        if c.key not in rollouts:  # not run: a row that says why
            reason = (skipped or {}).get(c.key, "not run")
            rows.append({"key": c.key, "group": c.group, "label": c.label, "metrics": {}, "not_run": reason})
            continue
        r = rollouts[c.key]
        overall, per = case_metrics(r)
        if "estimate" in r.signals:
            overall["network_share"] = network_share(r)
        if r.scenario.position_limits is not None:
            overall["outside_position_limits"] = float(metrics.outside_position_limits(r)[0].max())
        rows.append(
            {
                "key": c.key,
                "group": c.group,
                "label": c.label,
                "dt": r.dt,
                "horizon": float(r.t[-1]),
                "metrics": overall,
                "per_follower": per,
                "controller": r.config,
                "diverged": bool(r.diverged[0]),
                **_limit_entries(r),
            }
        )
    return rows


def _limit_entries(r: Rollout) -> dict[str, Any]:
    """Per joint, for a scenario with a torque limit: the recorded steps clipped (summed
    over the followers), the largest max |τ_k| / τ_max,k over the followers, the limits."""
    limits = r.scenario.torque_limits
    if limits is None:
        return {}
    return {
        "torque_limits": limits.tolist(),
        "recorded_steps": int(r.tau.shape[0]) * r.tau.shape[2],  # control steps × followers
        "clipped_steps_per_joint": metrics.joint_clip_counts(r)[0].sum(axis=0).tolist(),
        "peak_torque_ratio_per_joint": metrics.peak_torque_ratio(r)[0].max(axis=0).tolist(),
    }


def limits_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: per law, each joint's clipped steps (over all followers) and its peak
    |τ| against its torque limit; "" when no row has a torque limit."""
    rows = [row for row in rows if "torque_limits" in row]
    if not rows:
        return ""
    limits = rows[0]["torque_limits"]
    head = ["run (follower-steps)", *(f"joint {k + 1} ({v:g} N·m)" for k, v in enumerate(limits))]
    lines = [
        "Clipped steps per joint, summed over the followers, and (in brackets) the peak |τ| / τ_max:",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        cells = [
            f"{c:,} ({p:.2f})"
            for c, p in zip(row["clipped_steps_per_joint"], row["peak_torque_ratio_per_joint"], strict=True)
        ]
        lines.append("| " + " | ".join([f"{row['key']} ({row['recorded_steps']:,})", *cells]) + " |")
    return "\n".join(lines) + "\n"


def markdown_table(rows: Sequence[dict[str, Any]], reference: bool = True) -> str:
    head = ["run", "law", *(name for _, name in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        label = row["label"] + (f" (not run: {row['not_run']})" if "not_run" in row else "")
        label += " (diverged)" if row.get("diverged") else ""
        cells = [row["key"], label, *(_fmt(row["metrics"].get(k)) for k, _ in COLUMNS)]
        lines.append("| " + " | ".join(cells) + " |")
    if reference:
        cells = ["theory reference", f"Case 1, continuous evaluation (quoted, {REFERENCE_SOURCE})"]
        cells += [
            ("< " if k == "tracking_max_after_5s" else "≈ ") + _fmt(REFERENCE[k]) if k in REFERENCE else ""
            for k, _ in COLUMNS
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def csv_table(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    extra = dict.fromkeys(k for row in rows for k in row["metrics"] if k not in dict(COLUMNS))
    keys = [k for k, _ in COLUMNS] + list(extra)
    writer = csv.writer(buf)
    writer.writerow(["key", "group", "label", "dt_s", "horizon_s", *keys])
    for row in rows:
        writer.writerow(
            [row["key"], row["group"], row["label"], row.get("dt", ""), row.get("horizon", "")]
            + [row["metrics"].get(k, "") for k in keys]
        )
    return buf.getvalue()


# ----------------------------------------------------------------------------- figures


PAPER_LABEL = "paper's law as printed (corrected signs)"
DEFAULT_LABEL = "neighbour-only law (default)"
PAPER_FIGURES = (
    ("case1", "Case 1 (backstepping, Table 1)", 5),
    ("case2", "Case 2 (RBF adaptive, Table 2)", 9),
)
# file name, title, {case: legend}: the network error of several runs on one axis
COMPARISONS: tuple[tuple[str, str, dict[str, str]], ...] = (
    (
        "zoh_effect_case1.png",
        "Case 1 default law: effect of the zero-order hold",
        {
            "case1-plain-hold": "1 kHz, plain zero-order hold",
            "case1-default": "1 kHz, hold-compensated (default)",
            "case1-10khz": "10 kHz, hold-compensated (≈ continuous)",
        },
    ),
    (
        "controllers_compared.png",
        "Paper case: what each law buys",
        {
            "case1-default": "backstepping (model known)",
            "case2-default": "RBF adaptive (model unknown, learning)",
            "case2-no-learning": "RBF adaptive, Γ = 0 (network off)",
            "pd": "model-free PD",
        },
    ),
)


def robot_figures(name: str, cases: Sequence[Case], rollouts: dict[str, Rollout]) -> dict[str, Any]:
    """The figures of a ``--scenario`` other than paper: every law's network error on one
    axis, each law's per-follower tracking and synchronisation errors, and the joint
    angles under the first law (backstepping) against the leader."""
    present = [c for c in cases if c.key in rollouts]
    if not present:
        return {}
    runs, labels = [rollouts[c.key] for c in present], [c.label for c in present]
    return {
        f"{name}_controllers_compared.png": plots.network_error(
            runs, labels, f"{name}: network tracking error of each law", tol=TOL
        ),
        f"{name}_tracking_error.png": plots.error_panels(runs, labels, "tracking", f"{name}: tracking error"),
        f"{name}_sync_error.png": plots.error_panels(
            runs, labels, "sync", f"{name}: synchronisation error with neighbours"
        ),
        f"{name}_joint_angles.png": plots.joint_panels(
            runs[:1], labels[:1], "q", f"{name}: joint angles vs leader, {labels[0]}"
        ),
    }


def make_figures(rollouts: dict[str, Rollout]) -> dict[str, Any]:
    """File name -> Figure, for the runs present (a subset of cases is fine)."""
    figs: dict[str, Any] = {}
    for prefix, title, first in PAPER_FIGURES:
        figs.update(_paper_figures(rollouts, prefix, title, first))
    figs.update(_signal_figures(rollouts))
    for name, title, legends in COMPARISONS:
        present = [k for k in legends if k in rollouts]
        if len(present) > 1:
            figs[name] = plots.network_error(
                [rollouts[k] for k in present], [legends[k] for k in present], title, tol=TOL
            )
    return figs


def _paper_figures(rollouts: dict[str, Rollout], prefix: str, title: str, first: int) -> dict[str, Any]:
    """The paper's four figures of one case (from Fig. ``first``): the printed law and
    the default side by side."""
    keys = [k for k in (f"{prefix}-paper", f"{prefix}-default") if k in rollouts]
    if not keys:
        return {}
    runs = [rollouts[k] for k in keys]
    labels = [PAPER_LABEL if k.endswith("paper") else DEFAULT_LABEL for k in keys]
    return {
        f"fig{first:02d}_{prefix}_joint_angles.png": plots.joint_panels(
            runs, labels, "q", f"{title}: joint angles vs leader (paper Fig. {first})"
        ),
        f"fig{first + 1:02d}_{prefix}_joint_velocities.png": plots.joint_panels(
            runs, labels, "qd", f"{title}: joint velocities vs leader (paper Fig. {first + 1})"
        ),
        f"fig{first + 2:02d}_{prefix}_tracking_error.png": plots.error_panels(
            runs, labels, "tracking", f"{title}: tracking error (paper Fig. {first + 2})"
        ),
        f"fig{first + 3:02d}_{prefix}_sync_error.png": plots.error_panels(
            runs, labels, "sync", f"{title}: synchronisation error with neighbours (paper Fig. {first + 3})"
        ),
    }


def _signal_figures(rollouts: dict[str, Rollout]) -> dict[str, Any]:
    """V(t) of Case 1, ‖Ŵ(t)‖ of Case 2 and the network's torque share."""
    figs: dict[str, Any] = {}
    lyap = [k for k in ("case1-paper", "case1-default") if k in rollouts]
    if lyap:
        figs["lyapunov_case1.png"] = plots.signal_panels(
            [rollouts[k] for k in lyap],
            [PAPER_LABEL if k.endswith("paper") else DEFAULT_LABEL for k in lyap],
            "V",
            "V(t) [rad²]",
            "Case 1: V = ½ eᵀ(H⊗I)e + Σ z_iᵀM_i z_i/(2p_i) (theory page §Backstepping)",
        )
    wn = [k for k in ("case2-paper", "case2-default") if k in rollouts]
    if wn:
        figs["weight_norm_case2.png"] = plots.signal_panels(
            [rollouts[k] for k in wn],
            ["paper's network (φ ≈ 1e-259)" if k.endswith("paper") else "working network" for k in wn],
            "weight_norm",
            "‖Ŵ_i‖_F [N·m]",
            "Case 2: norm of the learned RBF weights",
            log=False,
        )
    if "case2-default" in rollouts:
        figs["torque_share_case2.png"] = plots.torque_share(
            rollouts["case2-default"],
            "Case 2, working network: torque τ (solid) and the network's part Ŵᵀφ (dashed)",
        )
    return figs


# ----------------------------------------------------------------------------- output


REPRODUCE_SUFFIXES = {".png", ".md", ".json", ".csv"}


def foreign_entries(out: Path) -> list[str]:
    """What in ``out`` is not an earlier output of ``sync-env reproduce`` (empty: it is one).

    An earlier output has a table.json whose "command" is "sync-env reproduce" (with or
    without ``--scenario``) and holds only files it writes (figures and tables);
    --overwrite replaces nothing else."""
    table = out / "table.json"
    try:
        command = json.loads(table.read_text()).get("command")
    except (OSError, ValueError, AttributeError):
        command = None
    ours = isinstance(command, str) and command.split(" --scenario ")[0] == "sync-env reproduce"
    foreign = sorted(
        entry.name + ("/" if entry.is_dir() else "")
        for entry in out.iterdir()
        if entry.is_dir() or entry.suffix not in REPRODUCE_SUFFIXES or not ours
    )
    if not ours:
        foreign.append("no table.json written by sync-env reproduce")
    return foreign


def choose_output(out: Path, overwrite: bool) -> Path:
    """``out`` if it is absent or empty, or (with ``overwrite``) an earlier reproduce
    output; else a new timestamped folder beside it (results are never overwritten
    silently). ``overwrite`` on a folder holding anything else is an error."""
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return out
    if overwrite:
        if not out.is_dir():
            raise UsageError(f"--out {out} is a file, not a results folder")
        foreign = foreign_entries(out)
        if foreign:
            raise UsageError(
                f"--overwrite only replaces an earlier output of sync-env reproduce, "
                f"and {out} holds {', '.join(foreign[:5])}{' ...' if len(foreign) > 5 else ''}; "
                "nothing was changed: choose another --out"
            )
        return out
    return stamped_sibling(out)


# ----------------------------------------------------------------------------- CLI


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = CommandParser(
        prog="sync-env reproduce",
        description="Reproduce the paper's Section 4 simulation (Cases 1 and 2) with the corrected laws.",
    )
    ap.add_argument(
        "--scenario",
        default="paper",
        choices=["paper", *ROBOT_CASES],
        help="paper (default: Section 4) or another robot network: ur5 (4 UR5s; the urdf extra), planar10",
    )
    ap.add_argument(
        "--out",
        type=folder_path,
        default=None,
        help=f"output folder (default {DEFAULT_OUT}, or {DEFAULT_OUT}-SCENARIO)",
    )
    ap.add_argument(
        "--overwrite", action="store_true", help="replace an earlier output of sync-env reproduce in --out"
    )
    ap.add_argument(
        "--horizon",
        type=positive_float,
        default=None,
        help="simulated seconds per run (default 20; the scenario's horizon for --scenario)",
    )
    ap.add_argument(
        "--quick", action="store_true", help="test mode: 2 s runs, no 10 kHz check (about 10 s in all)"
    )
    ap.add_argument(
        "--cases",
        default=None,
        help=f"comma-separated subset of: {', '.join(c.key for c in CASES)} (or of the --scenario's cases)",
    )
    ap.add_argument("--no-figures", action="store_true", help="write the table only")
    ap.add_argument(
        "--animation",
        action="store_true",
        help="write animation_case1.mp4, the first 5 s of the paper case under backstepping (extra video)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap.parse_args(argv)


def select_cases(spec: str | None, quick: bool, scenario: str = "paper") -> list[Case]:
    available = CASES if scenario == "paper" else ROBOT_CASES[scenario]
    if spec is None:
        return [c for c in available if not (quick and c.key in QUICK_SKIP)]
    wanted = [s.strip() for s in spec.split(",") if s.strip()]
    known = {c.key: c for c in available}
    unknown = [w for w in wanted if w not in known]
    if unknown or not wanted:
        raise UsageError(f"unknown case(s) {unknown}; choose from {sorted(known)}")
    return [known[w] for w in wanted]


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    # the extras first: a missing one fails here, not after minutes of simulation
    if not args.no_figures:
        require("plot", ["matplotlib"], "the figures", "pass --no-figures")
    if args.animation:
        require("video", ["moviepy", "matplotlib"], "--animation")
    show_progress = progress.wanted("sync-env reproduce", not args.no_progress)
    paper = args.scenario == "paper"
    default_horizon = 20.0 if paper else build_scenario(args.scenario, {}).horizon
    horizon = args.horizon if args.horizon is not None else (2.0 if args.quick else default_horizon)
    if not (math.isfinite(horizon) and horizon >= 0.01):
        raise UsageError(f"--horizon must be at least 0.01 s, got {horizon}")
    if args.animation and not paper:
        raise UsageError("--animation is the paper case's video: leave out --scenario or --animation")
    cases = select_cases(args.cases, args.quick, args.scenario)
    requested = (
        args.out
        if args.out is not None
        else (DEFAULT_OUT if paper else Path(f"{DEFAULT_OUT}-{args.scenario}"))
    )
    out = choose_output(requested, args.overwrite)
    started = time.perf_counter()
    skipped: dict[str, str] = {}
    rollouts = run_cases(cases, horizon, progress=show_progress, skipped=skipped)
    rows = build_rows(cases, rollouts, skipped)
    table = markdown_table(rows, reference=paper)
    if not paper:
        table += "\n" + limits_table(rows)
    elapsed = time.perf_counter() - started
    meta = {
        "command": "sync-env reproduce" + ("" if paper else f" --scenario {args.scenario}"),
        "horizon_s": horizon,
        "settling_tolerance_rad": TOL,
        "reference": REFERENCE,
        "reference_source": REFERENCE_SOURCE,
        "notes": (
            "errors are ∞-norms over joints, max over followers; RMS over the second half of each run; "
            "the paper variants run with the leader's position broadcast to every follower"
        ),
        "rows": rows,
        "simulation_seconds": round(elapsed, 2),
    }
    files: dict[str, bytes] = {
        "table.md": table.encode(),
        "table.csv": csv_table(rows).encode(),
        "table.json": json_text(meta).encode(),
    }
    if not args.no_figures:
        figures = make_figures(rollouts) if paper else robot_figures(args.scenario, cases, rollouts)
        for name, fig in figures.items():
            files[name] = png_bytes(fig)
    if args.animation:
        from sync_env.baselines.animation import animation_mp4

        files["animation_case1.mp4"] = animation_mp4("paper", "backstepping", seconds=min(horizon, 5.0))
    write_folder(out, files, args.overwrite)
    print(table)
    if out != requested:
        print(f"{requested} already holds results; this run went to a new folder instead")
    print(f"wrote {len(files)} files to {out} in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
