"""The RBF law's cost against the env step it drives (issue 13's "RBF act / env step").

``python -m sync_env.baselines.rbf_bench [--batches 1 64 1024] [--network working]`` times, in one
process, the RBF law's call on a ``paper`` vector env's observations and that env's step
(:class:`sync_env.fronts.vector_env.SyncVectorEnv`), alternating the two in blocks
(:func:`sync_env.baselines.bench.time_alternating`), and prints the median ratio per batch size
with its spread over the repeats. The law runs on its compiled backend when numba is
available (``SYNC_ENV_DISABLE_JIT=1`` for numpy). Target: ≤ 10x at 1024 envs.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
from sync_env.agents.rbf import RBFAdaptiveController
from sync_env.agents.rbf_network import NETWORKS
from sync_env.baselines.bench import time_alternating

from sync_env.fronts.vector_env import SyncVectorEnv

TARGET = 10.0  # ≤, RBF act time / env step time at 1024 envs


def measure(batch: int, network: str = "working", repeats: int = 7, budget: float = 0.3) -> dict[str, float]:
    """Seconds per call (medians) of the law and of the env step at ``batch`` envs, and
    their ratio (median of the per-repeat ratios, with its min and max)."""
    env = SyncVectorEnv("paper", num_envs=batch)
    obs, _ = env.reset(seed=0)
    law = RBFAdaptiveController(env.agent_specs, network=network)
    law.reset(num_envs=batch)
    rng = np.random.default_rng(batch)
    pool = [rng.uniform(-50.0, 50.0, (batch, env.num_agents, env.scenario.n_dof)) for _ in range(16)]
    count = [0]

    def step() -> None:
        count[0] += 1
        env.step(pool[count[0] % len(pool)])

    t = time_alternating({"law": lambda: law(obs), "step": step}, repeats, budget)
    ratio = t["law"].wall / t["step"].wall
    return {
        "law_s": float(np.median(t["law"].wall)),
        "step_s": float(np.median(t["step"].wall)),
        "ratio": float(np.median(ratio)),
        "ratio_min": float(ratio.min()),
        "ratio_max": float(ratio.max()),
        "features": float(law.network.num_features),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--network", choices=sorted(NETWORKS), default="working")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    for B in args.batches:
        r = measure(B, args.network, args.repeats)
        met = "met" if r["ratio"] <= TARGET else "not met"
        verdict = f" (target ≤ {TARGET:g}: {met})" if B == 1024 else ""
        print(
            f"B={B:5d} {args.network} N={r['features']:.0f}: law {r['law_s'] * 1e3:.3f} ms, "
            f"step {r['step_s'] * 1e3:.3f} ms, law/step {r['ratio']:.1f}x "
            f"[{r['ratio_min']:.1f}, {r['ratio_max']:.1f}]{verdict}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
