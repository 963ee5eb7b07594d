"""``sync-env rl-benchmark``: the RL benchmark's table, resumable run by run.

A *run* is one row-entry: a scripted law, the zero-torque or the random policy on a task,
or one training seed of a learned configuration (SB3 PPO / MAPPO, BenchMARL MAPPO, IPPO,
MASAC, IDDPG) trained on a task and evaluated on a task's evaluation episodes
(:mod:`sync_env.baselines.score`). Each finished run writes one JSON file,
``OUT/runs/<task>/<label>/seed_<k>.json``, atomically (its episodes' metrics and scores,
the compute it took, its configuration); a run whose file exists is skipped, so the
command resumes where it was stopped and loses at most the run in flight (an SB3 run
even continues from its last checkpoint). ``--report-only`` rebuilds ``tables.md``,
``summary.json`` and ``performance_profile.png`` from the run files.

Budgets come from a *profile* (:data:`PROFILES`): ``quick`` is what a few CPU-minutes
per run allow, ``standard`` 5 SB3 seeds at 3M agent-steps and BenchMARL as a pipeline check
(3 seeds at 30k / 15k frames), ``full`` the committed table (the same SB3 rows, BenchMARL at
240k / 150k frames and 5 seeds: about 2 hours of this machine's two cores);
``--benchmarl-frames`` replaces a profile's BenchMARL budgets;
``--plan`` prints the runs and, with ``--fps FILE`` (written by ``--measure-fps``), the
estimated CPU time of each (docs/RL-benchmark.md gives the measured costs).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from sync_env.baselines import score as scoring
from sync_env.baselines.arguments import CommandParser, folder_path, positive_int
from sync_env.baselines.output import write_atomic, write_json

from sync_env.extras import require
from sync_env.rl_tasks import TASK_IDS, TASK_OVERRIDES, TASKS
from sync_env.validation import NonFiniteError

SCRIPTED = ("backstepping", "rbf", "computed-torque", "pd", "zero", "random")
"""The scripted rows of every task (the laws with the rl gains, zero torque, uniform random)."""

COMMITTED_MODELS = Path(__file__).resolve().parent.parent / "docs" / "models"
PRETRAINED: dict[str, tuple[str, tuple[str, ...]]] = {
    "sb3-ppo-3M-committed": ("ppo_plain_s{seed}", ("nominal", "mismatch", "network", "network-severe")),
    "sb3-mappo-3M-committed": ("mappo_s{seed}", ("nominal", "mismatch", "network", "network-severe")),
    "sb3-ppo-residual-committed": ("ppo_residual_s{seed}", ("nominal", "mismatch")),
    "sb3-ppo-residual-mass130-committed": ("ppo_residual_mass130_s{seed}", ("nominal", "mismatch")),
}
"""The models of docs/RL.md's tables (seeds 0–2, trained by docs/rl/train_all.sh on the nominal
task, the last on +30% mass), scored on the tasks their 3-follower observation fits: rows
that cost an evaluation only. Row -> (folder under docs/models, tasks)."""


@dataclass(frozen=True)
class Run:
    """One run of the table.

    Args:
        task: the task whose evaluation episodes score it (a key of :data:`TASKS`).
        label: the row it belongs to.
        kind: "law", "zero", "random", "sb3" or "benchmarl".
        seed: the training seed (0 for the scripted rows).
        train_task: what a learned run trains on: a task name, or "nominal-aggregated"
            (the nominal task with aggregated neighbours, for the generalisation row).
        options: the law's name, or the learner's settings (SB3 TrainConfig fields,
            or the BenchMARL algorithm and :class:`BenchmarlBudget` fields).
    """

    task: str
    label: str
    kind: str
    seed: int = 0
    train_task: str = ""
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.label or any(c in self.label for c in "/\\ "):
            raise ValueError(f"a row label names a folder: no '/', '\\' or spaces, got {self.label!r}")

    @property
    def key(self) -> str:
        return f"{self.task}/{self.label}/seed_{self.seed}"

    def result_path(self, out: Path) -> Path:
        return out / "runs" / self.task / self.label / f"seed_{self.seed}.json"

    def train_folder(self, out: Path) -> Path:
        return out / "train" / self.train_task / self.label / f"seed_{self.seed}"

    def frames(self) -> int:
        """Training budget in team steps (0 for the scripted rows)."""
        if self.kind == "sb3":
            return int(self.options["total_timesteps"]) // _followers(self.train_task)
        if self.kind == "benchmarl":
            return int(self.options["frames"])
        return 0


def _followers(train_task: str) -> int:
    return _train_scenario_overrides(train_task)[1]


def _preset(train_task: str) -> str:
    """The scenario preset of a training task (each task is registered as one)."""
    if train_task == "nominal-aggregated":
        return "rl-aggregated"
    if train_task not in TASKS:
        raise ValueError(f"SB3 runs train on a task preset, one of {sorted(TASKS)}; got {train_task!r}")
    return "rl" if train_task == "nominal" else f"rl-{train_task}"


def _train_scenario_overrides(train_task: str) -> tuple[dict[str, Any], int]:
    """(Scenario overrides of the ``rl`` preset, followers) of a training task."""
    if train_task == "nominal-aggregated":
        return {"neighbour_obs": "aggregated"}, 3
    overrides = dict(TASK_OVERRIDES[train_task])
    return overrides, TASKS[train_task]().num_followers


# ----------------------------------------------------------------------------- profiles


@dataclass(frozen=True)
class Sb3Row:
    """One SB3 row: trained on ``train_task``, scored on each of ``eval_tasks``."""

    label: str
    train_task: str
    eval_tasks: tuple[str, ...]
    seeds: int
    options: dict[str, Any]  # TrainConfig fields (total_timesteps included)


def _sb3_rows(timesteps: int, seeds: int, mismatch_trained: bool) -> tuple[Sb3Row, ...]:
    """PPO (local critic) and MAPPO (central critic) trained on the nominal task and scored on
    it and on the mismatch task (robustness), the residual PPO of docs/RL.md, and, if asked,
    MAPPO trained on the mismatch task itself."""
    both = ("nominal", "mismatch")
    residual = {
        "mode": "residual",
        "residual_scale": 0.5,
        "gae_lambda": 1.0,
        "net_arch": (64, 64),
        "total_timesteps": min(timesteps, 500_000),
    }
    rows = [
        Sb3Row("sb3-ppo-residual", "nominal", both, seeds, residual),
        Sb3Row("sb3-mappo", "nominal", both, seeds, {"critic": "central", "total_timesteps": timesteps}),
        Sb3Row("sb3-ppo", "nominal", both, seeds, {"critic": "local", "total_timesteps": timesteps}),
    ]
    if mismatch_trained:
        opts = {"critic": "central", "total_timesteps": timesteps}
        rows.append(Sb3Row("sb3-mappo-trained-on-mismatch", "mismatch", ("mismatch",), seeds, opts))
    # generalisation: 3 followers with aggregated neighbours, scored on the 10-follower graphs
    rows.append(Sb3Row("sb3-ppo-residual-m3-aggregated", "nominal-aggregated", ("graph",), seeds, residual))
    return tuple(rows)


@dataclass(frozen=True)
class Profile:
    """Budgets and seeds of one version of the table."""

    sb3_rows: tuple[Sb3Row, ...]
    benchmarl_frames: dict[str, int]  # algorithm -> team steps
    benchmarl_tasks: tuple[str, ...]
    benchmarl_seeds: int
    generalisation: tuple[str, ...]  # BenchMARL algorithms trained on nominal-aggregated, scored on graph


# SB3 at the 3M agent-steps that learn, 5 seeds; BenchMARL at 30k / 15k frames, 3 seeds: a
# check that each algorithm runs end to end on every task (the previous round's table)
STANDARD = Profile(
    sb3_rows=_sb3_rows(3_000_000, seeds=5, mismatch_trained=True),
    benchmarl_frames={"mappo": 30_000, "ippo": 30_000, "masac": 15_000, "iddpg": 15_000},
    benchmarl_tasks=("nominal", "mismatch"),
    benchmarl_seeds=3,
    generalisation=("mappo",),
)

PROFILES = {
    # what a few CPU-minutes per run buy on this 2-core machine (docs/RL-benchmark.md)
    "quick": Profile(
        sb3_rows=_sb3_rows(600_000, seeds=3, mismatch_trained=False),
        benchmarl_frames={"mappo": 12_000, "ippo": 12_000, "masac": 6_000, "iddpg": 6_000},
        benchmarl_tasks=("nominal", "mismatch"),
        benchmarl_seeds=3,
        generalisation=("mappo",),
    ),
    "standard": STANDARD,
    # the committed table (docs/RL-benchmark.md): BenchMARL at 240k / 150k frames, 5 seeds;
    # about 4 CPU-hours in all (2 hours of this machine with two instances)
    "full": replace(
        STANDARD,
        benchmarl_frames={"mappo": 240_000, "ippo": 240_000, "masac": 150_000, "iddpg": 150_000},
        benchmarl_seeds=5,
    ),
}


def plan(profile: Profile, tasks: Sequence[str]) -> list[Run]:
    """Every run of the table, cheapest first: scripted rows on every task, SB3 row by row
    (each seed scored on each of its tasks: one training, several evaluations), BenchMARL
    seed by seed (seed 0 of every algorithm before seed 1), then the generalisation rows."""
    runs: list[Run] = []
    for task in tasks:
        for name in SCRIPTED:
            kind = name if name in ("zero", "random") else "law"
            runs.append(Run(task, name, kind, options={"law": name} if kind == "law" else {}))
    for label, (pattern, on) in PRETRAINED.items():
        for task in (t for t in on if t in tasks):
            for seed in range(3):
                runs.append(Run(task, label, "model", seed, options={"folder": pattern.format(seed=seed)}))
    for row in profile.sb3_rows:
        if row.train_task.removesuffix("-aggregated") not in tasks:
            continue
        for seed in range(row.seeds):
            for task in (t for t in row.eval_tasks if t in tasks):
                runs.append(Run(task, row.label, "sb3", seed, row.train_task, dict(row.options)))
    for seed in range(profile.benchmarl_seeds):
        for task in (t for t in profile.benchmarl_tasks if t in tasks):
            for algo, frames in profile.benchmarl_frames.items():
                opts = {"algorithm": algo, "frames": frames}
                runs.append(Run(task, f"benchmarl-{algo}", "benchmarl", seed, task, opts))
        if "graph" in tasks:
            for algo in profile.generalisation:
                opts = {"algorithm": algo, "frames": profile.benchmarl_frames[algo]}
                label = f"benchmarl-{algo}-m3-aggregated"
                runs.append(Run("graph", label, "benchmarl", seed, "nominal-aggregated", opts))
    return runs


# ----------------------------------------------------------------------------- compute


def cpu_seconds() -> float:
    """User + system CPU time of this process (all its threads), s."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


@dataclass
class Meter:
    """Wall-clock and CPU seconds since it was made."""

    wall: float = field(default_factory=time.perf_counter)
    cpu: float = field(default_factory=cpu_seconds)

    def read(self) -> dict[str, float]:
        return {
            "wall_s": round(time.perf_counter() - self.wall, 2),
            "cpu_s": round(cpu_seconds() - self.cpu, 2),
        }


# ----------------------------------------------------------------------------- executing a run


def references(out: Path, task: str, episodes: list[scoring.EvalEpisode]) -> list[dict[str, float]]:
    """The task's per-episode references, computed once and kept in OUT/references/."""
    path = out / "references" / f"{task}.json"
    seeds = [ep.seed for ep in episodes]
    if path.is_file():
        saved = json.loads(path.read_text())
        if [r["seed"] for r in saved["references"]] == seeds:
            return saved["references"]
    refs = scoring.references(episodes)
    write_json(path, {"task": task, "references": refs})
    return refs


def _factory(run: Run, out: Path, progress: bool) -> tuple[scoring.PolicyFactory | None, dict[str, Any]]:
    """The run's policy factory and its training record (trains a learned run); None for a
    training that failed (its record says why)."""
    if run.kind == "law":
        return scoring.law(run.options["law"]), {}
    if run.kind == "zero":
        return scoring.zero_torque, {}
    if run.kind == "random":
        return (lambda sc: scoring.RandomPolicy(sc, seed=run.seed)), {}
    if run.kind == "model":
        return _committed_model(run)
    if run.kind == "sb3":
        return _train_sb3(run, out, progress)
    if run.kind == "benchmarl":
        return _train_benchmarl(run, out, progress)
    raise ValueError(f"unknown run kind {run.kind!r}")


def _committed_model(run: Run) -> tuple[scoring.PolicyFactory, dict[str, Any]]:
    from sync_env.agents.learned import LearnedPolicy

    from sync_env import describe_agents

    folder = COMMITTED_MODELS / run.options["folder"]
    if not (folder / "model.json").is_file():
        raise FileNotFoundError(f"{folder} holds no trained model (model.json)")
    model = json.loads((folder / "model.json").read_text())
    record = {
        "frames": int(model["timesteps"]) // 3,
        "agent_steps": int(model["timesteps"]),
        "train_wall_s": float(model["wall_clock_s"]),
        "train_cpu_s": None,  # not recorded when these were trained (two runs at a time on 2 cores)
        "model": f"docs/models/{run.options['folder']}",
    }
    return (lambda sc: LearnedPolicy.load(folder, describe_agents(sc))), record


def _train_sb3(run: Run, out: Path, progress: bool) -> tuple[scoring.PolicyFactory, dict[str, Any]]:
    from sync_env.agents.learned import LearnedPolicy
    from sync_env.baselines.rl_config import TrainConfig
    from sync_env.baselines.train import train

    from sync_env import describe_agents

    folder = run.train_folder(out)
    options = {k: tuple(v) if isinstance(v, list) else v for k, v in run.options.items()}  # JSON lists
    cfg = TrainConfig(scenario=_preset(run.train_task), seed=run.seed, checkpoint_every=100_000, **options)
    meter = Meter()
    code = train(cfg, folder, resume=(folder / "config.json").is_file(), progress=progress)
    if code == 130:  # stopped by a signal: it checkpointed; stop the whole command, not just this run
        raise KeyboardInterrupt
    if code != 0:
        raise RuntimeError(f"sync-env train stopped with exit code {code} in {folder}")
    model = json.loads((folder / "model.json").read_text())
    record = {
        "frames": int(model["timesteps"]) // _followers(run.train_task),
        "agent_steps": int(model["timesteps"]),
        "train_wall_s": float(model["wall_clock_s"]),
        "train_cpu_s": meter.read()["cpu_s"],
        "model": str(folder.relative_to(out)),
    }
    return (lambda sc: LearnedPolicy.load(folder, describe_agents(sc))), record


def _train_benchmarl(
    run: Run, out: Path, progress: bool
) -> tuple[scoring.PolicyFactory | None, dict[str, Any]]:
    require("torchrl", ["torchrl", "benchmarl"], "the BenchMARL rows")
    from sync_env.baselines.rl_benchmarl import BenchmarlBudget, train_benchmarl

    opts = dict(run.options)
    algorithm = opts.pop("algorithm")
    overrides, _ = _train_scenario_overrides(run.train_task)
    meter = Meter()
    folder = run.train_folder(out)
    try:
        policy, info = train_benchmarl(
            algorithm, overrides, run.seed, BenchmarlBudget(**opts), folder, progress
        )
    except NonFiniteError as exc:  # the algorithm's own instability: a result of this seed, not a crash
        spent = meter.read()
        failed = f"the policy acted with non-finite torques during training ({exc})"
        print(f"{run.key}: {failed}; its episodes score the floor", flush=True)
        return None, {"failed": failed, "frames": None, "train_wall_s": spent["wall_s"],
                      "train_cpu_s": spent["cpu_s"], "model": None}  # fmt: skip
    spent = meter.read()
    record = {**info, "train_wall_s": spent["wall_s"], "train_cpu_s": spent["cpu_s"]}
    record["model"] = str(folder.relative_to(out))
    return (lambda sc: policy), record


def _nanmean(values: Sequence[float]) -> float:
    """The mean of the finite values (a failed training's episodes have no return), NaN if none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _fmt_return(value: float) -> str:
    return f"{value:.1f}" if math.isfinite(value) else "—"


def is_stale(run: Run, out: Path) -> bool:
    """Whether the run's file exists but was made with other settings (another profile's
    budget, say), so it is not this run's result."""
    path = run.result_path(out)
    if not path.is_file():
        return False
    try:
        recorded = json.loads(path.read_text())["run"]
    except (ValueError, KeyError, TypeError):
        recorded = None
    return recorded != json.loads(json.dumps(asdict(run)))


def _free_name(path: Path, tag: str) -> Path:
    """``seed_<k>.<tag>-<n>.json`` beside the run file ``path``, the first n not taken."""
    n = 0
    while (free := path.with_name(f"{path.stem}.{tag}-{n}.json")).exists():
        n += 1
    return free


def set_aside_if_stale(run: Run, out: Path) -> Path | None:
    """A stale run file (:func:`is_stale`) is renamed to ``seed_<k>.stale-<n>.json`` (never
    deleted), said so, and its new path returned, so the run is redone. None if the file
    is this run's or there is none."""
    if not is_stale(run, out):
        return None
    path = run.result_path(out)
    aside = _free_name(path, "stale")
    path.rename(aside)
    print(
        f"{run.key}: its file was made with other settings; set aside as {aside.name}, redoing it", flush=True
    )
    return aside


def execute(run: Run, out: Path, episodes: int, progress: bool = False) -> dict[str, Any]:
    """Train (if learned) and evaluate one run; writes and returns its result."""
    eps = scoring.evaluation_episodes(run.task, episodes)
    refs = references(out, run.task, eps)
    factory, training = _factory(run, out, progress)
    meter = Meter()
    results = None
    if factory is not None:
        try:
            results = scoring.run_episodes(factory, eps)
        except NonFiniteError as exc:  # e.g. a last update left NaN weights: the training's result
            training = {**training, "failed": f"the trained policy acted with non-finite torques ({exc})"}
            print(f"{run.key}: {training['failed']}; its episodes score the floor", flush=True)
    if results is None:  # no usable policy (see _train_benchmarl): every episode at the floor
        nan = float("nan")
        results = [
            {"seed": ep.seed, "steady": nan, "transient": nan, "return": nan, "diverged": 1.0} for ep in eps
        ]
    spent = meter.read()
    result = {
        "run": asdict(run),
        "task_id": TASK_IDS[run.task],
        "episodes": results,
        "scores": scoring.scores(results, refs).tolist(),
        "training": training,
        "evaluation": {"episodes": len(eps), "eval_wall_s": spent["wall_s"], "eval_cpu_s": spent["cpu_s"]},
    }
    path = run.result_path(out)
    if path.exists():  # another instance finished this run meanwhile: keep its file
        path = _free_name(path, "duplicate")
        print(f"{run.key}: another instance wrote this run meanwhile; this result is {path.name}", flush=True)
    write_json(path, result)
    return result


# ----------------------------------------------------------------------------- report


NON_FINITE = ("nan", "inf", "-inf")  # how write_json stores non-finite floats


def load_results(out: Path) -> list[dict[str, Any]]:
    """Every run file under OUT/runs, with the episodes' non-finite values as floats again."""
    found = []
    for path in sorted((out / "runs").glob("*/*/seed_*.json")):
        if not path.stem.removeprefix("seed_").isdigit():  # a set-aside seed_<k>.stale-<n>.json
            continue
        res = json.loads(path.read_text())
        for ep in res["episodes"]:
            for key, value in ep.items():
                if isinstance(value, str) and value in NON_FINITE:
                    ep[key] = float(value)
        found.append(res)
    return found


def _median(x: np.ndarray) -> float:
    """Median of the finite values (a diverged episode's error is NaN; the diverged column counts it)."""
    finite = x[np.isfinite(x)]
    return float(np.median(finite)) if finite.size else math.nan


def _fmt(x: float) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3g}"


def report(out: Path, results: list[dict[str, Any]], planned: list[Run] | None = None) -> str:
    """tables.md (one table per task), summary.json and performance_profile.png."""
    from sync_env.baselines.rl_stats import iqm_ci, performance_profile

    by_task: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for res in results:
        by_task.setdefault(res["run"]["task"], {}).setdefault(res["run"]["label"], []).append(res)
    # one model scored on several tasks: each run shows the training's CPU time, the
    # largest any of them recorded (a run that only reloaded the model records about 0)
    trained_cpu: dict[str, float] = {}
    for res in results:
        tr = res["training"] or {}
        if tr.get("model") and tr.get("train_cpu_s") is not None:
            trained_cpu[tr["model"]] = max(trained_cpu.get(tr["model"], 0.0), tr["train_cpu_s"])
    summary: dict[str, Any] = {}
    agreement: dict[str, float] = {}
    lines = []
    for task in [t for t in TASKS if t in by_task]:
        rows = by_task[task]
        stats = iqm_ci({label: np.concatenate([r["scores"] for r in rs]) for label, rs in rows.items()})
        lines += [
            f"### {task} ({TASK_IDS[task]})",
            "",
            "| policy | runs × episodes | score IQM [95% CI] | solved | steady-state error (rad), median | "
            "transient error (rad), median | return per follower, mean | diverged | training frames per run "
            "(team steps) | training CPU-s per run | training wall-s per run |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        summary[task] = {}
        failures: list[tuple[str, int]] = []
        order = sorted(rows, key=lambda label: -stats[label][0])
        for label in order:
            rs = rows[label]
            eps = [e for r in rs for e in r["episodes"]]
            iqm, lo, hi = stats[label]
            steady = np.array([e["steady"] for e in eps])
            transient = np.array([e["transient"] for e in eps])
            diverged = int(sum(e["diverged"] for e in eps))
            tr = [r["training"] for r in rs if r["training"]]
            counted = [t["frames"] for t in tr if t.get("frames") is not None]  # not a failed training
            frames = np.mean(counted) if counted else None
            failures += [(label, r["run"]["seed"]) for r in rs if (r["training"] or {}).get("failed")]
            cpus = [
                trained_cpu.get(t.get("model"), t["train_cpu_s"])
                for t in tr
                if t.get("train_cpu_s") is not None
            ]
            cpu = np.mean(cpus) if cpus else None
            wall = np.mean([t["train_wall_s"] for t in tr]) if tr else None
            lines.append(
                f"| {label} | {len(rs)} × {len(rs[0]['episodes'])} | {iqm:.3f} [{lo:.3f}, {hi:.3f}] | "
                f"{'yes' if iqm >= scoring.SOLVED else 'no'} | {_fmt(_median(steady))} | "
                f"{_fmt(_median(transient))} | {_fmt_return(_nanmean([e['return'] for e in eps]))} | "
                f"{diverged}/{len(eps)} | {'—' if frames is None else f'{frames:,.0f}'} | "
                f"{'—' if cpu is None else f'{cpu:.0f}'} | {'—' if wall is None else f'{wall:.0f}'} |"
            )
            summary[task][label] = {
                "runs": len(rs),
                "seeds": [r["run"]["seed"] for r in rs],
                "score_iqm": iqm,
                "ci95": [lo, hi],
                "per_run_mean_score": [float(np.mean(r["scores"])) for r in rs],
                "steady_median_rad": _median(steady),
                # for the rank agreement: a diverged episode's error counts as infinite
                "steady_median_all_rad": float(
                    np.median([np.inf if e["diverged"] else e["steady"] for e in eps])
                ),
                "transient_median_rad": _median(transient),
                "diverged": diverged,
                "episodes": len(eps),
                "train_frames_per_run": frames,
                "train_cpu_s_per_run": cpu,
                "train_wall_s_per_run": wall,
            }
        tau = kendall_tau(
            [stats[label][0] for label in order],
            [-summary[task][label]["steady_median_all_rad"] for label in order],
        )
        agreement[task] = tau
        if failures:
            which = ", ".join(f"{label} seed {seed}" for label, seed in failures)
            lines += [
                "",
                "Trainings that failed (the policy acted with non-finite torques in training or "
                f"evaluation; each of the run's episodes counted as diverged at the floor): {which}.",
            ]
        lines += [
            "",
            f"Rank agreement: Kendall's τ-b = {tau:.2f} between the rows' score IQMs and their median "
            "steady-state errors, a diverged episode's error counted as infinite (1: the score orders "
            "the rows exactly as their errors do; rows tied in both are not counted).",
            "",
        ]
    lines += targets(summary)
    if planned is not None:
        done = {
            res["run"]["task"] + "/" + res["run"]["label"] + "/seed_" + str(res["run"]["seed"])
            for res in results
        }
        missing = [r for r in planned if r.key not in done]
        lines += [
            f"Runs planned: {len(planned)}; done: {len(planned) - len(missing)}; missing: {len(missing)}."
        ]
        if missing:
            rows_missing: dict[str, list[int]] = {}
            for r in missing:
                rows_missing.setdefault(f"{r.task}/{r.label}", []).append(r.seed)
            lines += ["", "Missing (row: seeds):", ""]
            lines += [f"- {row}: {seeds}" for row, seeds in rows_missing.items()]
    text = "\n".join(lines) + "\n"
    write_atomic(out / "tables.md", text)
    write_json(out / "summary.json", {"tasks": summary, "rank_agreement_kendall_tau": agreement})
    profile_scores = {
        task: {label: np.concatenate([r["scores"] for r in rs]) for label, rs in by_task[task].items()}
        for task in TASKS
        if task in by_task
    }
    if profile_scores:
        performance_profile(profile_scores, out / "performance_profile.png")
    return text


def kendall_tau(a: Sequence[float], b: Sequence[float]) -> float:
    """Kendall's τ-b of two equally long sequences (ties count as neither order; ±inf are
    ordinary values, NaN is refused)."""
    if np.isnan(np.asarray(a, dtype=float)).any() or np.isnan(np.asarray(b, dtype=float)).any():
        raise ValueError("kendall_tau: NaN has no order")
    concordant = discordant = ties_a = ties_b = 0
    for i in range(len(a)):
        for j in range(i + 1, len(a)):
            da = (a[i] > a[j]) - (a[i] < a[j])  # not np.sign(a - b): inf - inf is NaN
            db = (b[i] > b[j]) - (b[i] < b[j])
            if da == 0 and db == 0:
                continue
            if da == 0:
                ties_a += 1
            elif db == 0:
                ties_b += 1
            elif da == db:
                concordant += 1
            else:
                discordant += 1
    n = concordant + discordant
    denom = math.sqrt((n + ties_a) * (n + ties_b))
    return (concordant - discordant) / denom if denom else float("nan")


MIN_SEEDS = 5
"""Training seeds a learned row needs to count for the targets (fewer: only if no row has them)."""

NOMINAL_TARGET = 3.0
"""The nominal task's target: the best learned row's median steady-state error within this
factor of backstepping's."""


def targets(summary: dict[str, Any]) -> list[str]:
    """The issue's two targets, met or not, from the rows present (learned rows: not scripted)."""

    def learned(task: str) -> dict[str, Any]:
        """The learned rows with at least MIN_SEEDS runs (all learned rows if none has)."""
        rows = {k: v for k, v in summary.get(task, {}).items() if k not in SCRIPTED}
        enough = {k: v for k, v in rows.items() if v["runs"] >= MIN_SEEDS}
        return enough or rows

    lines = ["### Targets", ""]
    nominal, ref = learned("nominal"), summary.get("nominal", {}).get("backstepping")
    if nominal and ref:
        best = min(nominal, key=lambda k: nominal[k]["steady_median_rad"])
        ratio = nominal[best]["steady_median_rad"] / ref["steady_median_rad"]
        word = "met" if ratio <= NOMINAL_TARGET else "not met"
        lines.append(
            f"- nominal: the best learned row ({best}, {nominal[best]['runs']} runs) tracks at {ratio:.2f}× "
            f"backstepping's median steady-state error (target ≤ {NOMINAL_TARGET:g}×): **{word}**"
        )
    mismatch, ref = learned("mismatch"), summary.get("mismatch", {}).get("backstepping")
    if mismatch and ref:
        best = max(mismatch, key=lambda k: mismatch[k]["score_iqm"])
        lo = mismatch[best]["ci95"][0]
        word = "met" if lo > ref["ci95"][1] else "not met"
        lines.append(
            f"- mismatch: the best learned row ({best}, {mismatch[best]['runs']} runs) scores "
            f"{mismatch[best]['score_iqm']:.3f} [{lo:.3f}, {mismatch[best]['ci95'][1]:.3f}] against "
            f"backstepping's {ref['score_iqm']:.3f} [{ref['ci95'][0]:.3f}, {ref['ci95'][1]:.3f}] "
            f"(target: above it, CIs apart): **{word}**"
        )
    return [*lines, ""]


# ----------------------------------------------------------------------------- frames/s


def measure_fps(out: Path, algorithms: Sequence[str], frames: int) -> dict[str, Any]:
    """Train each algorithm briefly on the nominal task; team frames per CPU-second."""
    from sync_env.baselines.rl_benchmarl import BenchmarlBudget, train_benchmarl
    from sync_env.baselines.rl_config import TrainConfig
    from sync_env.baselines.train import train

    found: dict[str, Any] = {}
    for algo in algorithms:
        meter = Meter()
        folder = out / "fps" / f"{algo}_{int(time.time())}"
        if algo in ("sb3-ppo", "sb3-mappo"):
            critic = "central" if algo == "sb3-mappo" else "local"
            cfg = TrainConfig(total_timesteps=3 * frames, critic=critic, checkpoint_every=10**9)
            train(cfg, folder, progress=False)
            done = int(json.loads((folder / "model.json").read_text())["timesteps"]) // 3
        else:
            _, info = train_benchmarl(
                algo.removeprefix("benchmarl-"), {}, 0, BenchmarlBudget(frames=frames), folder
            )
            done = info["frames"]
        spent = meter.read()
        found[algo] = {"frames": done, **spent, "frames_per_cpu_s": round(done / spent["cpu_s"], 1)}
        print(f"{algo}: {found[algo]}", flush=True)
    write_json(out / "fps.json", found)
    return found


def estimate(runs: Sequence[Run], fps: dict[str, Any], eval_cpu_s: float) -> list[tuple[Run, float | None]]:
    """Each run's estimated CPU-s: training frames / measured frames per CPU-s + evaluation.
    A training scored on several tasks is counted once, at its first run."""
    out = []
    trained: set[tuple[str, str, int]] = set()
    for r in runs:
        if r.kind not in ("sb3", "benchmarl"):
            out.append((r, 0.0 if r.kind != "model" else eval_cpu_s))
            continue
        once = (r.train_task, r.label, r.seed)
        if once in trained and r.kind == "sb3":  # the saved model is reloaded, not retrained
            out.append((r, eval_cpu_s))
            continue
        trained.add(once)
        name = (
            ("sb3-mappo" if r.options.get("critic") == "central" else "sb3-ppo")
            if r.kind == "sb3"
            else (f"benchmarl-{r.options.get('algorithm')}")
        )
        rate = fps.get(name, {}).get("frames_per_cpu_s")
        out.append((r, r.frames() / rate + eval_cpu_s if rate else None))
    return out


# ----------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    p = CommandParser(
        prog="sync-env rl-benchmark",
        description="The RL benchmark: every task, scripted and learned rows, resumable run by run.",
    )
    p.add_argument("--out", type=folder_path, required=True, help="results folder (created, or resumed)")
    p.add_argument("--profile", choices=sorted(PROFILES), default="quick", help="budgets (default quick)")
    p.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS), help="tasks (default all)")
    p.add_argument("--only", nargs="+", metavar="LABEL", help="run only these rows (labels)")
    p.add_argument("--max-seed", type=int, help="run only seeds below this")
    p.add_argument("--min-seed", type=int, help="run only seeds from this one on")
    p.add_argument(
        "--episodes", type=positive_int, default=scoring.EPISODES, help="evaluation episodes (default 20)"
    )
    p.add_argument(
        "--benchmarl-frames",
        nargs="+",
        type=_algorithm_frames,
        metavar="ALGO=FRAMES",
        help="the profile's BenchMARL budget of these algorithms (mappo, ippo, masac, iddpg), team steps",
    )
    p.add_argument(
        "--benchmarl-seeds",
        type=positive_int,
        help="training seeds of every BenchMARL row (the profile's: 5 in full)",
    )
    p.add_argument("--plan", action="store_true", help="print the runs (and their estimated cost) and exit")
    p.add_argument("--fps", type=Path, help="fps.json of --measure-fps, for --plan's estimates")
    p.add_argument("--report-only", action="store_true", help="rebuild the tables from the run files")
    p.add_argument(
        "--measure-fps",
        nargs="*",
        metavar="ALGO",
        help="train each algorithm briefly (sb3-ppo, sb3-mappo, benchmarl-mappo, ...) and write fps.json",
    )
    p.add_argument("--fps-frames", type=positive_int, default=12_000, help="team steps per --measure-fps run")
    p.add_argument(
        "--no-progress", action="store_true", help="no trainer progress bars (the per-run lines stay)"
    )
    return p


def _algorithm_frames(text: str) -> tuple[str, int]:
    """``ALGO=FRAMES`` of --benchmarl-frames as (algorithm, team steps)."""
    algo, sep, frames = text.partition("=")
    known = sorted(STANDARD.benchmarl_frames)
    if not sep or algo not in known:
        raise argparse.ArgumentTypeError(f"give ALGO=FRAMES with ALGO one of {known}, got {text!r}")
    if not frames.isdigit() or int(frames) < 1:
        raise argparse.ArgumentTypeError(f"FRAMES must be a whole number >= 1 (team steps), got {text!r}")
    return algo, int(frames)


def _profile(args: argparse.Namespace) -> Profile:
    """The chosen profile, with --benchmarl-frames' budgets and --benchmarl-seeds in place of its own."""
    profile = PROFILES[args.profile]
    if args.benchmarl_frames:
        profile = replace(
            profile, benchmarl_frames={**profile.benchmarl_frames, **dict(args.benchmarl_frames)}
        )
    if args.benchmarl_seeds:
        profile = replace(profile, benchmarl_seeds=args.benchmarl_seeds)
    return profile


def _select(
    runs: list[Run], only: Sequence[str] | None, max_seed: int | None, min_seed: int | None = None
) -> list[Run]:
    if only:
        labels = {r.label for r in runs}
        unknown = sorted(set(only) - labels)
        if unknown:
            raise ValueError(f"--only names unknown rows {unknown}; rows are {sorted(labels)}")
        runs = [r for r in runs if r.label in only]
    if max_seed is not None:
        runs = [r for r in runs if r.seed < max_seed]
    if min_seed is not None:
        runs = [r for r in runs if r.seed >= min_seed]
    return runs


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out: Path = args.out
    if args.measure_fps is not None:
        algos = args.measure_fps or [
            "sb3-ppo",
            "sb3-mappo",
            *(f"benchmarl-{a}" for a in ("mappo", "ippo", "masac", "iddpg")),
        ]
        measure_fps(out, algos, args.fps_frames)
        return 0
    try:
        everything = plan(_profile(args), args.tasks)
        runs = _select(everything, args.only, args.max_seed, args.min_seed)
    except ValueError as exc:
        print(f"sync-env rl-benchmark: {exc}", file=sys.stderr)
        return 2
    if args.plan:
        fps = json.loads(args.fps.read_text()) if args.fps else {}
        total = 0.0
        for r, cost in estimate(runs, fps, eval_cpu_s=10.0):
            # stale: its file has other settings; the run will set it aside and redo it
            state = "stale" if is_stale(r, out) else "done" if r.result_path(out).is_file() else "todo"
            shown = _fmt(cost) if cost is not None else "?"
            print(f"{state:<5}  {r.key:<55} frames {r.frames():>9,}  est. CPU-s {shown}")
            total += (cost or 0.0) if state != "done" else 0.0
        print(f"{len(runs)} runs; estimated CPU time of those to run (todo, stale) with a rate: "
              f"{total / 60:.1f} min")  # fmt: skip
        return 0
    require("eval", ["rliable", "matplotlib"], "the benchmark's statistics and figure")
    if not args.report_only:
        for r in runs:
            set_aside_if_stale(r, out)
        todo = [r for r in runs if not r.result_path(out).is_file()]
        print(f"{len(runs)} runs, {len(runs) - len(todo)} already done, {len(todo)} to run", flush=True)
        failed = 0
        for k, r in enumerate(todo, 1):
            if r.result_path(out).is_file():  # another instance on this folder did it meanwhile
                print(f"[{k}/{len(todo)}] {r.key}: done meanwhile by another instance, skipped", flush=True)
                continue
            meter = Meter()
            print(f"[{k}/{len(todo)}] {r.key} (frames {r.frames():,}) ...", flush=True)
            try:
                res = execute(r, out, args.episodes, progress=not args.no_progress)
            except KeyboardInterrupt:
                print(f"\ninterrupted in {r.key}; rerun the same command to resume", file=sys.stderr)
                return 130
            except Exception as exc:  # a failing run must not stop the table; reported, left to rerun
                failed += 1
                print(
                    f"[{k}/{len(todo)}] {r.key} FAILED: {type(exc).__name__}: {exc}",
                    file=sys.stderr,
                    flush=True,
                )
                continue
            spent = meter.read()
            print(
                f"[{k}/{len(todo)}] {r.key}: mean score {np.mean(res['scores']):.3f}, "
                f"{spent['wall_s']:.0f} s wall, {spent['cpu_s']:.0f} CPU-s",
                flush=True,
            )
        if failed:
            print(f"{failed} run(s) failed; rerun the command to retry them", file=sys.stderr)
    text = report(out, load_results(out), everything)
    print(text)
    return 0


Main = Callable[[Sequence[str] | None], int]

if __name__ == "__main__":
    raise SystemExit(main())
