"""How much CPU BenchMARL spends per frame on sync-env: the batched TorchRL env against the
SerialEnv of PettingZoo wrappers it replaces.

Two measurements, each in a fresh process per run, the two routes alternating run by run
(old, new, new, old, ...) so that a drift of the machine's speed hits both alike:

- ``collect``: TorchRL's own ``env.rollout`` of the ``rl`` task with random torques on
  ``--envs`` networks (BenchMARL's collection batch) after a warm-up rollout: frames
  (network steps) per CPU second.
- ``iteration``: ``--iterations`` MAPPO iterations of the RL benchmark's BenchMARL
  settings (:func:`sync_env.baselines.rl_benchmarl.make_experiment`, 6000 frames each)
  after one warm-up iteration: frames per CPU second of the whole iteration (collecting
  a batch and training on it) and of its collection part alone.

CPU time is the process's (``time.process_time``: all its threads; torch runs one). The
report gives each run, each pair's new/old ratio and the medians, and the load average.

    python -m sync_env.baselines.bench_benchmarl --pairs 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

MODULE = "sync_env.baselines.bench_benchmarl"
ROUTES = ("old", "new")
"""old: a SerialEnv of PettingZooWrappers (SerialSyncEnvClass); new: one batched env (SyncEnvClass)."""


def _task(route: str, overrides: dict[str, Any]) -> Any:
    from sync_env.fronts.benchmarl_task import SerialSyncEnvClass, SyncEnvClass

    cls = {"old": SerialSyncEnvClass, "new": SyncEnvClass}[route]
    return cls("RL", {"preset": "rl", "overrides": overrides, "obs_dtype": "float32"})


def _env(route: str, envs: int, seed: int) -> Any:
    """The env BenchMARL would collect from (without its RewardSum transform)."""
    from torchrl.envs import SerialEnv

    make = _task(route, {}).get_env_fun(envs, True, seed, "cpu")
    return SerialEnv(envs, make) if route == "old" else make()


def measure_collect(route: str, envs: int, steps: int) -> dict[str, float]:
    """Frames per CPU-s of ``env.rollout(steps)`` with random torques on ``envs`` networks."""
    import torch

    torch.set_num_threads(1)
    env = _env(route, envs, seed=0)
    env.rollout(50, break_when_any_done=False)  # warm-up: kernels, caches
    cpu = time.process_time()
    env.rollout(steps, break_when_any_done=False)
    cpu = time.process_time() - cpu
    return {"frames": float(steps * envs), "cpu_s": cpu, "frames_per_cpu_s": steps * envs / cpu}


class _TimedCollector:
    """A collector that notes the process's CPU time when each batch is handed over and
    how much of it went into collecting that batch."""

    def __init__(self, collector: Any) -> None:
        self._collector = collector
        self.handed: list[float] = []  # CPU s at each hand-over
        self.collect: list[float] = []  # CPU s collecting each batch

    def __iter__(self) -> Iterator[Any]:
        batches = iter(self._collector)
        while True:
            start = time.process_time()
            try:
                batch = next(batches)
            except StopIteration:
                return
            self.handed.append(time.process_time())
            self.collect.append(self.handed[-1] - start)
            yield batch

    def __getattr__(self, name: str) -> Any:
        return getattr(self._collector, name)


def measure_iteration(route: str, iterations: int, folder: Path) -> dict[str, float]:
    """Frames per CPU-s of ``iterations`` MAPPO iterations with the benchmark's BenchMARL
    settings, and of their collection part alone. One experiment collects iterations + 2
    batches; an iteration is the CPU time between two hand-overs (training on one batch,
    collecting the next), and the first (first batch, first training) is left out."""
    import benchmarl.experiment.experiment as bm
    from sync_env.baselines.rl_benchmarl import BenchmarlBudget, _quiet_tqdm, make_experiment

    bm.tqdm = _quiet_tqdm(bm.tqdm)
    per_batch = BenchmarlBudget().frames_per_batch
    budget = BenchmarlBudget(frames=(iterations + 2) * per_batch)
    experiment = make_experiment("mappo", _task(route, {}), 0, budget, folder)
    experiment.collector = timed = _TimedCollector(experiment.collector)
    experiment.run()
    if len(timed.handed) != iterations + 2:
        raise RuntimeError(f"expected {iterations + 2} batches, the experiment collected {len(timed.handed)}")
    cpu = timed.handed[-1] - timed.handed[1]
    collection = sum(timed.collect[2:])
    frames = iterations * per_batch
    return {
        "frames": float(frames),
        "cpu_s": cpu,
        "frames_per_cpu_s": frames / cpu,
        "collection_cpu_s": collection,
        "collection_frames_per_cpu_s": frames / collection,
    }


def _child(argv: Sequence[str]) -> None:
    route, kind, size = argv[0], argv[1], int(argv[2])
    from sync_env.baselines.rl_benchmarl import _silence_third_party

    _silence_third_party()
    if kind == "collect":
        result = measure_collect(route, envs=int(argv[3]), steps=size)
    else:
        with tempfile.TemporaryDirectory() as folder:
            result = measure_iteration(route, size, Path(folder))
    print(json.dumps(result))


def run_pairs(kind: str, pairs: int, size: int, envs: int) -> dict[str, Any]:
    """``pairs`` pairs of child runs, the order alternating; per-route runs and paired ratios."""
    runs: dict[str, list[dict[str, float]]] = {route: [] for route in ROUTES}
    for p in range(pairs):
        for route in ROUTES if p % 2 == 0 else ROUTES[::-1]:
            argv = [sys.executable, "-m", MODULE, "--child", route, kind, str(size), str(envs)]
            done = subprocess.run(argv, capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(argv)} failed:\n{done.stderr[-3000:]}")
            runs[route].append(json.loads(done.stdout.strip().splitlines()[-1]))
    keys = [k for k in runs["new"][0] if k.endswith("per_cpu_s")]
    ratios = {k: [n[k] / o[k] for n, o in zip(runs["new"], runs["old"], strict=True)] for k in keys}
    return {
        "kind": kind,
        "runs": runs,
        "median": {r: {k: statistics.median(x[k] for x in runs[r]) for k in keys} for r in ROUTES},
        "ratio_new_over_old": ratios,
        "median_ratio": {k: statistics.median(v) for k, v in ratios.items()},
        "loadavg": os.getloadavg(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "--child":
        _child(argv[1:])
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3, help="alternated old/new pairs per measurement")
    parser.add_argument("--steps", type=int, default=600, help="collect: rollout steps (frames / envs)")
    parser.add_argument("--envs", type=int, default=10, help="collect: networks in the batch")
    parser.add_argument("--iterations", type=int, default=2, help="iteration: timed MAPPO iterations")
    parser.add_argument("--only", choices=("collect", "iteration"), help="one measurement only")
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    args = parser.parse_args(argv)
    results = []
    for kind, size in (("collect", args.steps), ("iteration", args.iterations)):
        if args.only in (None, kind):
            result = run_pairs(kind, args.pairs, size, args.envs)
            results.append(result)
            for key, ratio in result["median_ratio"].items():
                old, new = result["median"]["old"][key], result["median"]["new"][key]
                print(f"{kind:9s} {key:30s} old {old:9.0f}  new {new:9.0f}  new/old {ratio:5.2f} (median)")
            print(f"{kind:9s} pairwise new/old: {result['ratio_new_over_old']}; load {result['loadavg']}")
    if args.out is not None:
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
