"""``sync-env evaluate --rl-task TASK``: the RL benchmark's score of given policies.

Each ``--policy`` (a law, a trained model folder or a mixed team, as for the rest of
``sync-env evaluate``) runs on the task's evaluation episodes
(:func:`sync_env.baselines.score.evaluation_episodes`); the table gives the normalised
score's IQM with its 95% bootstrap CI (rliable), whether it solves the task, and the
steady-state and transient errors. ``--out`` gets ``table.md`` and ``results.json``.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np
from sync_env.baselines import score as scoring
from sync_env.baselines.output import require_new_folder, write_atomic, write_json

from sync_env.rl_tasks import TASK_IDS, TASKS


def add_task_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--rl-task",
        choices=list(TASKS),
        help="score on this RL benchmark task's evaluation episodes (docs/RL-benchmark.md) "
        "instead of --scenario/--seeds",
    )
    p.add_argument(
        "--rl-episodes",
        type=int,
        default=scoring.EPISODES,
        help=f"--rl-task: evaluation episodes (default {scoring.EPISODES})",
    )


def evaluate_task(args: argparse.Namespace) -> int:
    from sync_env.baselines.evaluate import parse_policy
    from sync_env.baselines.rl_stats import iqm_ci

    try:
        require_new_folder(args.out, "choose a new --out (results are never overwritten)")
        if args.rl_episodes < 1:
            raise ValueError(f"--rl-episodes must be at least 1, got {args.rl_episodes}")
        episodes = scoring.evaluation_episodes(args.rl_task, args.rl_episodes)
        labels = [text.rpartition("=")[0].strip() or text.rpartition("=")[2].strip() for text in args.policy]
        if len(set(labels)) != len(labels):
            raise ValueError(f"--rl-task needs a distinct label per --policy, got {labels}")
        for text in args.policy:  # a bad spec fails here, before any rollout
            parse_policy(text, episodes[0].scenario, "rl")
    except (ValueError, TypeError, FileExistsError, FileNotFoundError) as exc:
        print(f"sync-env evaluate: {exc}", file=sys.stderr)
        return 2
    refs = scoring.references(episodes)
    per_policy: dict[str, Any] = {}
    for label, text in zip(labels, args.policy, strict=True):
        results = scoring.run_episodes(lambda sc, text=text: parse_policy(text, sc, "rl").policy, episodes)
        per_policy[label] = {
            "spec": text,
            "episodes": results,
            "scores": scoring.scores(results, refs).tolist(),
        }
    stats = iqm_ci({k: np.array(v["scores"]) for k, v in per_policy.items()})
    head = (
        "| policy | score IQM [95% CI] | solved | steady-state error (rad), median "
        "| transient error (rad), median |"
    )
    lines = [head, "|---|---|---|---|---|"]
    for label, v in per_policy.items():
        iqm, lo, hi = stats[label]
        steady = np.median([e["steady"] for e in v["episodes"]])
        transient = np.median([e["transient"] for e in v["episodes"]])
        solved = "yes" if iqm >= scoring.SOLVED else "no"
        lines.append(
            f"| {label} | {iqm:.3f} [{lo:.3f}, {hi:.3f}] | {solved} | {steady:.3g} | {transient:.3g} |"
        )
        v["score_iqm"], v["ci95"] = iqm, [lo, hi]
    caption = (
        f"Task {args.rl_task} ({TASK_IDS[args.rl_task]}), {len(episodes)} evaluation episodes (seeds "
        f"{episodes[0].seed}–{episodes[-1].seed}); score 0 = zero torque, 1 = exact-model backstepping "
        f"on a perfect network; solved: IQM ≥ {scoring.SOLVED}."
    )
    text = caption + "\n\n" + "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True)
    write_atomic(args.out / "table.md", text + "\n")
    write_json(args.out / "results.json", {"task": args.rl_task, "references": refs, "policies": per_policy})
    return 0
