"""Side-by-side timing of the ParallelEnv step (B = 1) against another git revision's.

    python -m sync_env.baselines.lean_bench [--rev main] [--repeats 9] [--budget 0.2] [--preset paper]

Imports ``sync_env`` as of ``--rev`` as a separate package
(:func:`sync_env.baselines.kernel_bench.import_revision`) and times ``env.step`` of the old and
the new ``SyncParallelEnv`` on the same preset with zero torques (float32 actions, as a
policy hands them), alternating the two in each repeat
(:func:`sync_env.baselines.bench.time_alternating`); prints the medians (wall and CPU time per
step, steps/s) and their ratio, with the load average. Read the ratio, not the rates:
the machine is shared.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

import numpy as np
from sync_env.baselines.bench import time_alternating
from sync_env.baselines.kernel_bench import import_revision

from sync_env.fronts.parallel_env import SyncParallelEnv


def stepper(env_class: Any, preset: str) -> Any:
    """A zero-argument step of a fresh env of ``env_class`` on ``preset`` (resets when
    the episode ends, as a training loop does; one reset per 20,000 steps on ``paper``)."""
    env = env_class(preset)
    env.reset(seed=0)
    actions = {a: np.zeros(env.core.n, dtype=np.float32) for a in env.possible_agents}

    def step() -> None:
        env.step(actions)
        if not env.agents:
            env.reset()

    return step


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="main")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--budget", type=float, default=0.2, help="seconds per block of calls")
    ap.add_argument("--preset", default="paper")
    args = ap.parse_args(argv)
    old = import_revision(args.rev)
    old_env = importlib_env(old)
    fns = {f"{args.rev}": stepper(old_env, args.preset), "this tree": stepper(SyncParallelEnv, args.preset)}
    t = time_alternating(fns, args.repeats, args.budget)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"ParallelEnv step, {args.preset}, B = 1; load average {load}")
    for name, timing in t.items():
        wall, cpu = float(np.median(timing.wall)), float(np.median(timing.cpu))
        print(f"  {name:>10}: {wall * 1e6:6.2f} µs wall ({1 / wall:8,.0f} steps/s), {cpu * 1e6:6.2f} µs cpu")
    old_t, new_t = t[args.rev], t["this tree"]
    ratio_wall = np.median(old_t.wall / new_t.wall)  # per repeat: both ran in the same phase
    ratio_cpu = np.median(old_t.cpu / new_t.cpu)
    print(f"  speed-up (median of per-repeat ratios): {ratio_wall:.2f}x wall, {ratio_cpu:.2f}x cpu")


def importlib_env(package: Any) -> Any:
    """The ``SyncParallelEnv`` class of an imported revision package."""
    import importlib

    return importlib.import_module(f"{package.__name__}.fronts.parallel_env").SyncParallelEnv


if __name__ == "__main__":
    main()
