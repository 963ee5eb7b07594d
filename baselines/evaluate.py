"""``sync-env evaluate``: scripted and learned policies on the same seeds, one table.

Each ``--policy`` is ``[label=]SPEC`` where SPEC is

- a scripted law by name (``backstepping``, ``rbf``, ``pd``, ...; :data:`sync_env.agents.CONTROLLERS`),
  built with the scenario's gain preset where it has one (:func:`sync_env.agents.residual.make_law`);
- a model trained by ``sync-env train``: its run folder, a checkpoint folder or a
  ``model.zip`` (loaded with :meth:`agents.LearnedPolicy.load`; one shared network
  drives every follower, a residual model on the law it was trained on);
- the run folder of ``sync-env train --engine rllib`` (its final checkpoint, loaded
  with :meth:`sync_env.agents.rllib_policy.RLlibPolicy.load`);
- a mixed team, follower by follower: m of the above joined by commas, e.g.
  ``runs/ppo,backstepping,pd`` (follower_1 learned, follower_2 backstepping, ...).

Policies given the same label are one configuration trained from several seeds
(``--policy ppo=runs/ppo_s0 --policy ppo=runs/ppo_s1 ...``): its row reports the
mean ± std over the training runs of each run's mean over the evaluation seeds. A
single policy's ± is the std over the evaluation seeds. The ``return`` column is the
env's own episode return per follower (:mod:`sync_env.reward`), so a reader can check
that it ranks the policies as their errors do.

A model folder is code (its pickles run when loaded): it is checked against the sizes,
sha256 and settings digest its ``model.json`` records before anything in it is loaded,
and refused, by file, if it fails; ``--trust-model`` loads it anyway, with a warning.

Every policy runs from the same initial states: seed s resets the env with
``reset(seed=s)``. Rollouts go through the shared runner (:mod:`sync_env.baselines.runner`) and
the numbers through the shared metrics module (:mod:`sync_env.baselines.metrics`). The output
folder (never overwritten; written whole into a temporary folder beside it and renamed
into place, so a full disk or a kill leaves no folder that looks complete) gets
``table.md``, ``results.json`` (every seed's values;
NaN and infinities as "nan", "inf", "-inf", see :mod:`sync_env.baselines.output`) and
``errors.png`` (tracking and synchronisation errors over time, one panel per follower,
all policies overlaid).
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sync_env.agents import Controller
from sync_env.agents.base import NetworkPolicy
from sync_env.agents.learned import LearnedPolicy, MixedTeam
from sync_env.agents.residual import law_names, make_law
from sync_env.agents.rllib_policy import RLlibPolicy, is_rllib_run
from sync_env.baselines import metrics
from sync_env.baselines.arguments import CommandParser, folder_path, nonneg_float, nonneg_int, positive_float
from sync_env.baselines.output import (
    json_text,
    png_bytes,
    require_new_folder,
    write_folder,
)
from sync_env.baselines.progress import bar as progress_bar
from sync_env.baselines.progress import wanted as progress_wanted
from sync_env.baselines.rollout import Rollout
from sync_env.baselines.runner import control_steps, run
from sync_env.baselines.scenarios import build_scenario
from sync_env.baselines.task_score import add_task_options, evaluate_task

from sync_env import describe_agents
from sync_env.extras import require
from sync_env.scenario import PRESETS, Scenario
from sync_env.tasks import Task


@dataclass
class Entry:
    """One evaluated policy: its label, the policy and its training budget (learned only)."""

    label: str
    spec: str
    policy: Controller
    training: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- policies


def parse_policy(text: str, scenario: Scenario, preset: str, trust: bool = False) -> Entry:
    """``[label=]SPEC`` -> an Entry (see the module docstring for SPEC); ``trust`` loads
    a model folder that fails its check (:meth:`LearnedPolicy.load`) with a warning."""
    label, _, spec = text.rpartition("=")
    spec = spec.strip()
    if not spec:
        raise ValueError(f"empty policy spec in {text!r}")
    specs = describe_agents(scenario)
    parts = [p.strip() for p in spec.split(",")]
    cache: dict[str, Controller] = {}

    def one(item: str) -> Controller:
        if item not in cache:
            if item in law_names():
                cache[item] = make_law(item, specs, scenario=preset)
            elif is_rllib_run(item):
                cache[item] = RLlibPolicy.load(item, specs)
            elif Path(item).exists():
                cache[item] = LearnedPolicy.load(item, specs, trust=trust)
            else:
                raise ValueError(
                    f"policy {item!r} is neither a scripted law ({', '.join(law_names())}) nor an "
                    "existing model (a run folder, checkpoint folder or model.zip)"
                )
        return cache[item]

    if len(parts) == 1:
        policy = one(parts[0])
    elif len(parts) == len(specs):
        policy = MixedTeam(specs, [one(p) for p in parts])
    else:
        raise ValueError(
            f"a mixed team lists one policy per follower ({len(specs)}), got {len(parts)} in {spec!r}"
        )
    learned = [p for p in cache.values() if isinstance(p, LearnedPolicy)]
    training = {}
    if learned:
        info = learned[0].info
        training = {
            "timesteps": info.get("timesteps"),
            "wall_clock_s": info.get("wall_clock_s"),
            "throughput_steps_per_s": info.get("throughput_steps_per_s"),
        }
    return Entry(label=label.strip() or spec, spec=spec, policy=policy, training=training)


def check_repeated_labels(entries: Sequence[Entry]) -> None:
    """A label given to several policies names the training runs of one configuration:
    model folders whose ``train_config`` (SB3's) differs in the seed alone. ValueError naming
    the label otherwise (``A=pd --policy A=backstepping`` would average two laws)."""
    by_label: dict[str, list[Entry]] = {}
    for e in entries:
        by_label.setdefault(e.label, []).append(e)
    for label, group in by_label.items():
        if len(group) < 2:
            continue
        configs = []
        for e in group:
            if not isinstance(e.policy, NetworkPolicy):  # a scripted law or a mixed team
                raise ValueError(
                    f"policy label {label!r} is given to {[g.spec for g in group]}: a repeated label names "
                    f"the training runs of one learned configuration, and {e.spec!r} is not a model "
                    "folder; give each policy its own label"
                )
            config = e.policy.info.get("train_config")  # SB3's record; an RLlib run's is its own
            config = config if isinstance(config, dict) else {}
            configs.append({k: v for k, v in config.items() if k != "seed"})
        if any(c != configs[0] for c in configs[1:]):
            keys = sorted({k for c in configs for k in c if any(c.get(k) != o.get(k) for o in configs)})
            raise ValueError(
                f"policy label {label!r} is given to models trained with different settings ({keys}), "
                f"not only other seeds: {[g.spec for g in group]}; give each configuration its own label"
            )


# ----------------------------------------------------------------------------- evaluation


def evaluate(
    entries: Sequence[Entry],
    scenario: Scenario,
    seeds: Sequence[int],
    tol: float,
    window: tuple[float, float] | None,
    horizon: float | None = None,
    progress: bool = True,
) -> tuple[dict[str, dict[str, list[float]]], dict[str, list[Rollout]]]:
    """Run every policy from every seed for ``horizon`` s (default the scenario's);
    returns (label -> metric -> per-seed values, label -> rollouts)."""
    values: dict[str, dict[str, list[float]]] = {}
    rollouts: dict[str, list[Rollout]] = {}
    steps = control_steps(scenario, horizon)
    bar = progress_bar(progress, total=len(entries) * len(seeds) * steps, unit="step")
    try:
        for entry in entries:
            per_metric = values.setdefault(entry.label, {})  # a repeated label: one more training run
            for seed in seeds:
                r = run(entry.policy, scenario, num_envs=1, horizon=horizon, seed=int(seed), progress=bar)
                times = tuple(t for t in REPORT_TIMES if t <= r.t[-1]) or (float(r.t[-1]),)
                for key, v in metrics.summarize(r, times=times, window=window, tol=tol).items():
                    per_metric.setdefault(key, []).append(float(v[0]))
                for name, value in r.term_returns.items():  # the task's terms, then divergence
                    per_metric.setdefault(f"{TERM_PREFIX}{name}", []).append(float(np.mean(value[0])))
                rollouts.setdefault(entry.label, []).append(r)
    finally:
        bar.close()
    return values, rollouts


REPORT_TIMES = (1.0, 2.0, 5.0)  # s: tracking error at these times (those within the run) in results.json
TERM_PREFIX = "return_"  # per_seed keys of each reward term's episode return per follower


def table(
    entries: Sequence[Entry], values: dict[str, dict[str, list[float]]], tol: float, n_seeds: int
) -> str:
    """A markdown table, a row per label: mean ± std over the evaluation seeds (one run)
    or over the training runs of each run's seed mean (a label given several runs),
    plus the training budget (per run)."""
    settle_key = f"settling_time_{tol:g}"
    head = [
        "policy",
        "runs",
        f"RMS tracking ({metrics.metric_unit('rms_tracking')})",
        f"RMS sync ({metrics.metric_unit('rms_sync')})",
        "return per follower",
        "return by term",
        f"settling time to {tol:g} rad (s)",
        f"peak torque ({metrics.metric_unit('peak_torque')})",
        f"effort ({metrics.metric_unit('effort')})",
        "diverged",
        "training steps",
        "training wall-clock (s)",
        "throughput (steps/s)",
    ]
    rows = []
    groups: dict[str, list[Entry]] = {}
    for e in entries:
        groups.setdefault(e.label, []).append(e)
    for label, group in groups.items():
        v = values[label]
        runs = len(group)

        def stat(key: str, v: dict[str, list[float]] = v, runs: int = runs) -> str:
            per_run = np.asarray(v[key], dtype=float).reshape(runs, n_seeds)
            return _pm(per_run.mean(axis=1) if runs > 1 else per_run[0])

        settle = np.array(v[settle_key])
        done = np.isfinite(settle)
        settle_text = f"{settle.mean():.2f}" if done.all() else f"not settled ({done.sum()}/{settle.size})"
        training = [e.training for e in group]
        rows.append(
            [
                label,
                str(runs),
                stat("rms_tracking"),
                stat("rms_sync"),
                stat("return"),
                "; ".join(
                    f"{key[len(TERM_PREFIX) :]} {np.mean(v[key]):.4g}"
                    for key in v
                    if key.startswith(TERM_PREFIX)
                ),
                settle_text,
                f"{np.mean(v['peak_torque']):.1f}",
                f"{np.mean(v['effort']):.4g}",
                f"{int(np.sum(v['diverged']))}/{settle.size}",
                _num(_mean(tr.get("timesteps") for tr in training), "{:,.0f}"),
                _num(_mean(tr.get("wall_clock_s") for tr in training), "{:.0f}"),
                _num(_mean(tr.get("throughput_steps_per_s") for tr in training), "{:.0f}"),
            ]
        )
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _mean(xs: Any) -> float | None:
    known = [float(x) for x in xs if x is not None]
    return float(np.mean(known)) if known else None


def _pm(xs: Sequence[float]) -> str:
    a = np.asarray(xs, dtype=float)
    return f"{a.mean():.3g} ± {a.std():.2g}"


def _num(x: Any, fmt: str) -> str:
    return "—" if x is None else fmt.format(x)


def plot(rollouts: dict[str, list[Rollout]], tol: float) -> bytes:
    """Tracking and sync errors over time, as PNG bytes: one column per follower, one
    line per policy (median over seeds, band from the best to the worst seed), log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(rollouts.values()))[0]
    m = first.q.shape[2]
    fig, axes = plt.subplots(2, m, figsize=(4.2 * m, 6.5), sharex=True, sharey="row", squeeze=False)
    colours = plt.get_cmap("tab10")
    for c, (label, rs) in enumerate(rollouts.items()):
        t = rs[0].t
        for row, signal in enumerate((metrics.tracking_error, metrics.sync_error)):
            err = np.stack([signal(r)[:, 0, :] for r in rs])  # (seeds, K+1, m)
            err = np.maximum(err, 1e-12)  # log axis
            for i in range(m):
                ax = axes[row, i]
                ax.plot(t, np.nanmedian(err[:, :, i], axis=0), color=colours(c % 10), label=label, lw=1.2)
                ax.fill_between(
                    t, np.nanmin(err[:, :, i], axis=0), np.nanmax(err[:, :, i], axis=0),
                    color=colours(c % 10), alpha=0.15, lw=0,
                )  # fmt: skip
    for i in range(m):
        axes[0, i].set_title(f"follower_{i + 1}")
        axes[1, i].set_xlabel("time t (s)")
        axes[0, i].axhline(tol, color="grey", ls=":", lw=0.8)
        for row in range(2):
            axes[row, i].set_yscale("log")
            axes[row, i].grid(True, which="major", alpha=0.3)
    axes[0, 0].set_ylabel("tracking error ‖q_i − q0‖∞ (rad)")
    axes[1, 0].set_ylabel("sync error max_j ‖q_i − q_j‖∞ (rad)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    n_seeds = len(next(iter(rollouts.values())))
    fig.suptitle(f"scenario {first.scenario.name!r}: median over {n_seeds} seeds, band best to worst seed")
    fig.tight_layout()
    png = png_bytes(fig, dpi=120)
    plt.close(fig)
    return png


# ----------------------------------------------------------------------------- CLI


def load_task(text: str) -> Task:
    """The task named ``MODULE:NAME`` (a Task, or a function returning one)."""
    module_name, sep, attr = text.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"--task must be MODULE:NAME (e.g. my_tasks:task), got {text!r}")
    try:
        found = getattr(importlib.import_module(module_name), attr)
    except ImportError as exc:
        raise ValueError(f"--task {text!r}: cannot import {module_name!r}: {exc}") from exc
    except AttributeError as exc:
        raise ValueError(f"--task {text!r}: module {module_name!r} has no {attr!r}") from exc
    task = found() if callable(found) and not isinstance(found, Task) else found
    if not isinstance(task, Task):
        raise TypeError(f"--task {text!r} must name a sync_env.tasks.Task (or a function returning one)")
    return task


def build_parser() -> argparse.ArgumentParser:
    p = CommandParser(
        prog="sync-env evaluate",
        description="Evaluate scripted laws, trained models and mixed teams on the same seeds.",
    )
    p.add_argument(
        "--policy",
        action="append",
        required=True,
        metavar="[LABEL=]SPEC",
        help="a law (backstepping, rbf, pd), a trained run folder / model.zip, or m of those "
        "joined by commas (a mixed team, follower by follower); repeat for each policy",
    )
    p.add_argument("--scenario", default="rl", choices=sorted(PRESETS), help="scenario preset (default rl)")
    add_task_options(p)
    p.add_argument(
        "--task",
        metavar="MODULE:NAME",
        help="the scenario's task from your code: a sync_env.tasks.Task, or a function returning one "
        "(importing MODULE runs its code, e.g. its register_term calls)",
    )
    p.add_argument(
        "--mass-mismatch",
        type=float,
        default=0.0,
        help="plant masses = nominal × (1 + this); 0.3: the laws' model is 30%% too light",
    )
    p.add_argument(
        "--seeds", type=nonneg_int, nargs="+", default=[0, 1, 2, 3, 4], help="reset seeds (default 0..4)"
    )
    p.add_argument("--horizon", type=positive_float, help="seconds to run (default: the scenario's episode)")
    p.add_argument("--tol", type=positive_float, default=1e-2, help="settling tolerance, rad (default 0.01)")
    p.add_argument(
        "--window",
        type=nonneg_float,
        nargs=2,
        metavar=("START", "END"),
        help="RMS window, s (default: second half)",
    )
    p.add_argument("--out", type=folder_path, required=True, help="results folder to create (must not exist)")
    p.add_argument("--no-plot", action="store_true", help="skip errors.png")
    p.add_argument(
        "--trust-model",
        action="store_true",
        help="load model folders that fail their check against model.json (or predate it), with a "
        "warning; a model folder's pickles run as code",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.rl_task is not None:  # the RL benchmark's score on a task's evaluation episodes
        return evaluate_task(args)
    if not args.no_plot:  # the extras first: a missing one fails before any rollout
        require("plot", ["matplotlib"], "errors.png", "pass --no-plot")
    try:
        require_new_folder(args.out, "choose a new --out (results are never overwritten)")
        if not (math.isfinite(args.mass_mismatch) and args.mass_mismatch > -1):
            raise ValueError(f"--mass-mismatch must be a relative error > -1, got {args.mass_mismatch}")
        if args.window is not None and not args.window[0] < args.window[1]:
            raise ValueError(
                f"--window START END needs START < END, got {args.window[0]:g} {args.window[1]:g}"
            )
        scenario = build_scenario(args.scenario, mass_mismatch=args.mass_mismatch)
        if args.task is not None:
            scenario = scenario.replace(task=load_task(args.task))
        run_s = control_steps(scenario, args.horizon) * scenario.dt
        if args.window is not None and args.window[1] > run_s * (1 + 1e-9):
            raise ValueError(
                f"--window {args.window[0]:g} {args.window[1]:g} ends after the run ({run_s:g} s): "
                "give a window within it, or a longer --horizon"
            )
        entries = [parse_policy(text, scenario, args.scenario, args.trust_model) for text in args.policy]
        specs_by_label: dict[str, list[str]] = {}
        for e in entries:
            specs_by_label.setdefault(e.label, []).append(e.spec)
        for label, given in specs_by_label.items():
            if len(set(given)) != len(given):
                raise ValueError(f"policy {label!r} is given the same spec twice: {given}")
        check_repeated_labels(entries)
        repeated = sorted({s for s in args.seeds if args.seeds.count(s) > 1})
        if repeated:
            raise ValueError(
                f"--seeds repeats {repeated}: each seed is one evaluation episode, and a repeat would "
                "count it twice in every mean; give distinct seeds"
            )
    except (ValueError, TypeError, FileExistsError, FileNotFoundError) as exc:
        print(f"sync-env evaluate: {exc}", file=sys.stderr)
        return 2
    window = None if args.window is None else (float(args.window[0]), float(args.window[1]))
    show_progress = progress_wanted("sync-env evaluate", not args.no_progress)
    values, rollouts = evaluate(
        entries, scenario, args.seeds, args.tol, window, args.horizon, progress=show_progress
    )
    text = table(entries, values, args.tol, len(args.seeds))
    span = "the second half of the run" if window is None else f"{window[0]:g}–{window[1]:g} s"
    caption = (
        f"Scenario {args.scenario!r}, plant mass error {args.mass_mismatch:+.0%}, seeds {args.seeds}; "
        f"mean ± std over the evaluation seeds, or over the training runs where runs > 1; RMS errors "
        f"over {span}; return: the env's episode return per follower; return by term: its mean "
        f"split into the task's reward terms ({scenario.task.name})."
    )
    print(caption + "\n\n" + text)
    results = {
        "scenario": args.scenario,
        "mass_mismatch": args.mass_mismatch,
        "seeds": list(args.seeds),
        "tol": args.tol,
        "window": window,
        "policies": {
            label: {
                "specs": [e.spec for e in entries if e.label == label],
                "config": [e.policy.config() for e in entries if e.label == label],
                "training": [e.training for e in entries if e.label == label],
                "per_seed": values[label],  # run-major: run 0's seeds, then run 1's, ...
            }
            for label in specs_by_label
        },
        "command": ["sync-env", "evaluate", *(argv if argv is not None else sys.argv[1:])],
    }
    files = {
        "table.md": (caption + "\n\n" + text + "\n").encode("utf-8"),
        "results.json": (json_text(results) + "\n").encode("utf-8"),
    }
    if not args.no_plot:
        files["errors.png"] = plot(rollouts, args.tol)
    write_folder(args.out, files, overwrite=False)  # all or nothing: a temporary folder, renamed
    print(f"\nwritten to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
