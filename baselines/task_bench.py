"""Side-by-side cost of a task's reward: the built-in compiled task against the same
terms in plain numpy and against the built-in task plus a user's numpy term.

    python -m sync_env.baselines.task_bench [--preset rl] [--num-envs 4096 1] [--repeats 7] [--budget 0.3]

Each contender is a core stepping with zero torques (resetting what ends); the three
are timed alternating in each repeat (:func:`sync_env.baselines.bench.time_alternating`),
so a shared machine's slow phases fall on all of them alike. Prints median wall and CPU
time per step and each one's ratio to the compiled task, with the load average. The
numpy form of the built-in terms is what a user's task that names them runs
(``FormationTask`` with zero offsets: the same terms on q − 0).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from typing import Any

import numpy as np
from sync_env.baselines.bench import time_alternating

from sync_env.core import SyncCore
from sync_env.scenario import Scenario, make_scenario
from sync_env.tasks import ConsensusTask, FormationTask, RewardTerm


def _calm(ctx: Any) -> np.ndarray:
    """A user's term: −min(1, ‖q̇_i‖² / 100) (B, m), a penalty on speed."""
    return -np.minimum((ctx.qd**2).sum(-1) / 100.0, 1.0)


CALM = RewardTerm("calm_bench", _calm, scale=0.1, bounds=(-1.0, 0.0))


def stepper(scenario: Scenario, num_envs: int) -> Callable[[], Any]:
    core = SyncCore(scenario, num_envs=num_envs)
    core.reset(seed=0)
    tau = np.zeros((num_envs, core.m, core.n))

    def step() -> None:
        core.restart_done(core.step_checked(tau))

    return step


def contenders(preset: str, num_envs: int) -> dict[str, Callable[[], Any]]:
    base = make_scenario(preset)
    zero = np.zeros((base.num_followers, base.n_dof))
    return {
        "built-in task (compiled)": stepper(base, num_envs),
        "its terms in numpy": stepper(base.replace(task=FormationTask(offsets_rad=zero)), num_envs),
        "built-in + a user's numpy term": stepper(
            base.replace(task=ConsensusTask(extra_terms=(CALM,))), num_envs
        ),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m sync_env.baselines.task_bench", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--preset", default="rl")
    ap.add_argument("--num-envs", type=int, nargs="+", default=[4096, 1])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--budget", type=float, default=0.3, help="seconds per block of calls")
    args = ap.parse_args(argv)
    print(
        f"load average {os.getloadavg()[0]:.2f}; preset {args.preset!r}; median over {args.repeats} repeats"
    )
    for B in args.num_envs:
        timings = time_alternating(contenders(args.preset, B), args.repeats, args.budget)
        ref = timings["built-in task (compiled)"]
        print(f"\nnum_envs = {B}")
        print(
            f"{'contender':<34} {'wall µs/step':>13} {'cpu µs/step':>12} {'wall ratio':>11} {'cpu ratio':>10}"
        )
        for name, t in timings.items():
            wall, cpu = float(np.median(t.wall)), float(np.median(t.cpu))
            ratio_w = wall / float(np.median(ref.wall))
            ratio_c = cpu / float(np.median(ref.cpu))
            print(f"{name:<34} {wall * 1e6:>13.1f} {cpu * 1e6:>12.1f} {ratio_w:>10.2f}x {ratio_c:>9.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
