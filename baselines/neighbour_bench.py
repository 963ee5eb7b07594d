"""Padded against aggregated neighbour observations, timed side by side (issue 13).

``python -m sync_env.baselines.neighbour_bench`` times, in one process, alternating the two
modes in every repeat (:func:`sync_env.baselines.bench.time_alternating`) and printing medians:

- one env (the vector env at B = 1, as ``sync-env bench``'s scale section), the paper's
  arm and rates at rest on a star of m = 1000 followers (999 slots per agent padded,
  1998 arcs) and on a ring of m = 10 000: ms per step and agent-steps/s;
- the backstepping law on the star's observations (one call, B = 1): ms per act.

The target of issue 13 is a star step of at most 0.5 ms in the aggregated mode.
"""

from __future__ import annotations

import argparse
import json
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from sync_env.agents import BacksteppingController
from sync_env.baselines.bench import time_alternating

from sync_env import describe_agents, make_scenario
from sync_env import graph as graphs
from sync_env.fronts.vector_env import SyncVectorEnv

STAR_TARGET_MS = 0.5
MODES = ("padded", "aggregated")


def _scenario(g: graphs.Graph, mode: str) -> Any:
    """The paper's arm, leader and rates (1 ms, 1 substep) on ``g``, at rest at 0."""
    return make_scenario("paper", graph=g, initial={"q": np.zeros(2)}, neighbour_obs=mode)


def _pool(shape: tuple[int, ...], seed: int, size: int = 16) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.normal(0.0, 1.0, shape) for _ in range(size)]


def bench_steps(g: graphs.Graph, repeats: int, budget: float) -> dict[str, float]:
    """Median seconds per one-env step of each mode on graph ``g``."""
    m = g.num_followers
    pool = _pool((1, m, 2), seed=m)
    fns = {}
    for mode in MODES:
        env = SyncVectorEnv(_scenario(g, mode), num_envs=1)
        env.reset(seed=0)
        state = {"k": 0}

        def step(env: SyncVectorEnv = env, state: dict[str, int] = state) -> None:
            state["k"] += 1
            env.step(pool[state["k"] % len(pool)])

        fns[mode] = step
    t = time_alternating(fns, repeats, budget)
    return {mode: float(np.median(t[mode].wall)) for mode in MODES}


def bench_act(g: graphs.Graph, repeats: int, budget: float) -> dict[str, float]:
    """Median seconds per backstepping call (B = 1) on each mode's observations of ``g``."""
    fns = {}
    for mode in MODES:
        sc = _scenario(g, mode)
        env = SyncVectorEnv(sc, num_envs=1)
        obs, _ = env.reset(seed=0)
        with warnings.catch_warnings():  # the hub's gains are past the sampling limit: timed, not run
            warnings.simplefilter("ignore", UserWarning)
            law = BacksteppingController(describe_agents(sc))
        fns[mode] = lambda law=law, obs=obs: law(obs)
    t = time_alternating(fns, repeats, budget)
    return {mode: float(np.median(t[mode].wall)) for mode in MODES}


def run(repeats: int = 7, budget: float = 0.2, ring_m: int = 10_000, star_m: int = 1000) -> dict[str, Any]:
    star, ring = graphs.star(star_m, pinned=[0]), graphs.ring(ring_m, pinned=[0])
    star_step = bench_steps(star, repeats, budget)
    ring_step = bench_steps(ring, repeats, budget)
    star_act = bench_act(star, repeats, budget)
    return {
        "config": {"repeats": repeats, "budget_s": budget, "star_m": star_m, "ring_m": ring_m, "num_envs": 1},
        "star_step_ms": {k: v * 1e3 for k, v in star_step.items()},
        "star_step_target_ms": STAR_TARGET_MS,
        "star_step_target_met": star_step["aggregated"] * 1e3 <= STAR_TARGET_MS,
        "ring_agent_steps_per_s": {k: ring_m / v for k, v in ring_step.items()},
        "ring_step_ms": {k: v * 1e3 for k, v in ring_step.items()},
        "star_backstepping_act_ms": {k: v * 1e3 for k, v in star_act.items()},
        "ratios_padded_over_aggregated": {
            "star_step": star_step["padded"] / star_step["aggregated"],
            "ring_step": ring_step["padded"] / ring_step["aggregated"],
            "star_act": star_act["padded"] / star_act["aggregated"],
        },
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--budget", type=float, default=0.2, help="seconds per timed block")
    args = parser.parse_args(argv)
    print(json.dumps(run(args.repeats, args.budget), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
