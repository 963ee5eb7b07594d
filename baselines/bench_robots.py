"""Step rates of the robot presets (issue 14): control steps per second of one env.

    python -m sync_env.baselines.bench_robots                  # ur5 and planar10, both backends
    python -m sync_env.baselines.bench_robots --rounds 7 --steps 400

For each preset and backend ("numba": the compiled kernels, with the planar arm's own
RK4 kernel; "numpy") it times ``steps`` control steps of a one-env :class:`SyncCore`,
once with zero torques (the simulator alone) and once with the backstepping law in the
loop (law + simulator). The contenders alternate within each round and the table gives
the median over rounds, so a shared machine's noise hits them alike. On "numba" the
UR5 steps its URDF chain with the compiled ABA and RK4 of :mod:`sync_env.chain_dynamics`
and both presets' rewards run compiled; on "numpy" the UR5's dynamics are Pinocchio's.
The backstepping law's M, C and g are the model's numpy methods on both backends.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence

import numpy as np
from sync_env.agents import BacksteppingController

from sync_env.core import SyncCore
from sync_env.scenario import make_scenario
from sync_env.spec import describe_agents

# the gains reproduce --scenario uses (sync_env.baselines.reproduce.ROBOT_CASES)
LAWS: dict[str, dict[str, object]] = {
    "ur5": {"gains": "rl"},
    "planar10": {"k": 10.0, "p": 200.0, "k_z": 40.0},
}


def contenders(preset: str, backends: Sequence[str]) -> dict[str, Callable[[int], float]]:
    """name -> timer(steps) returning the seconds ``steps`` control steps took."""
    sc = make_scenario(preset)
    out: dict[str, Callable[[int], float]] = {}
    for backend in backends:
        core = SyncCore(sc, num_envs=1, obs_dtype=np.float64, backend=backend)
        law = BacksteppingController(describe_agents(sc), **LAWS[preset])  # type: ignore[arg-type]
        zero = np.zeros((1, core.m, core.n))

        def bare(steps: int, core: SyncCore = core, zero: np.ndarray = zero) -> float:
            core.reset(seed=0)
            start = time.perf_counter()
            for _ in range(steps):
                core.step(zero)
            return time.perf_counter() - start

        def closed(steps: int, core: SyncCore = core, law: BacksteppingController = law) -> float:
            obs = core.reset(seed=0)
            law.reset(num_envs=1)
            start = time.perf_counter()
            for _ in range(steps):
                obs = core.step(law(obs)).obs
            return time.perf_counter() - start

        out[f"{preset} {backend} env only"] = bare
        out[f"{preset} {backend} env + backstepping"] = closed
    return out


def measure(presets: Sequence[str], steps: int, rounds: int) -> dict[str, float]:
    """name -> median control steps per second over ``rounds`` alternating rounds."""
    timers: dict[str, Callable[[int], float]] = {}
    for preset in presets:
        timers.update(contenders(preset, ("numba", "numpy")))
    for timer in timers.values():  # compile and warm the caches
        timer(5)
    rates: dict[str, list[float]] = {name: [] for name in timers}
    for _ in range(rounds):
        for name, timer in timers.items():
            rates[name].append(steps / timer(steps))
    return {name: statistics.median(values) for name, values in rates.items()}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m sync_env.baselines.bench_robots", description=__doc__.split("\n")[0]
    )
    ap.add_argument(
        "--presets", default="ur5,planar10", help="comma-separated presets (default ur5,planar10)"
    )
    ap.add_argument("--steps", type=int, default=300, help="control steps per timing (default 300)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds, median taken (default 5)")
    args = ap.parse_args(argv)
    rates = measure([p.strip() for p in args.presets.split(",") if p.strip()], args.steps, args.rounds)
    print(f"| case | control steps/s (1 env, median of {args.rounds} rounds of {args.steps} steps) |")
    print("|---|---|")
    for name, rate in rates.items():
        print(f"| {name} | {rate:,.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
