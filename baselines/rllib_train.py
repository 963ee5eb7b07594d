"""``sync-env train --engine rllib``: PPO from Ray RLlib, for scale-out over env runners.

The env is the plain ParallelEnv under RLlib's own ``ParallelPettingZooEnv``; the
policy is shared by every follower (``--policies shared``) or one per follower
(``--policies per-follower``). RLlib runs on a local Ray instance by default, or on an
existing cluster given by ``--address`` (there every node needs sync-env installed).
Each iteration's metrics are written atomically to ``progress.json`` as it ends, and
the algorithm is checkpointed to ``checkpoint/`` at the end or on Ctrl-C. Needs the
extra ``ray`` (``pip install "lagrangian-sync-env[ray]"``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sync_env.baselines.arguments import CommandParser, UsageError, nonneg_int, positive_int
from sync_env.baselines.output import write_json

from sync_env import PRESETS, parallel_env
from sync_env.extras import require
from sync_env.spec import agent_names

ENV_ID = "sync_env_parallel"


def build_parser() -> CommandParser:
    p = CommandParser(prog="sync-env train --engine rllib", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="run folder to create (must not exist)")
    p.add_argument("--scenario", default="rl", choices=sorted(PRESETS), help="scenario preset (default rl)")
    p.add_argument("--policies", choices=("shared", "per-follower"), default="shared")
    p.add_argument("--iterations", type=positive_int, default=10, help="PPO iterations (default 10)")
    p.add_argument("--num-env-runners", type=positive_int, default=2, help="RLlib env runners (default 2)")
    p.add_argument("--train-batch-size", type=positive_int, default=4000, help="agent-steps per iteration")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--address", default=None, help="an existing Ray cluster (default: start a local one)")
    p.add_argument("--no-progress", action="store_true", help="no per-iteration lines")
    return p


def _make_env(env_config: dict[str, Any]) -> Any:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(parallel_env(env_config["scenario"]))


def build_config(args: Any) -> Any:
    """The PPOConfig of a run (RLlib's new API stack)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    names = agent_names(parallel_env(args.scenario).scenario.num_followers)
    policies = {"shared"} if args.policies == "shared" else set(names)

    def mapping(agent_id: str, episode: Any, **kwargs: Any) -> str:
        return "shared" if args.policies == "shared" else agent_id

    batch = args.train_batch_size
    return (
        PPOConfig()
        .environment(ENV_ID, env_config={"scenario": args.scenario})
        .framework("torch")
        .env_runners(num_env_runners=args.num_env_runners, sample_timeout_s=600.0)
        .multi_agent(policies=policies, policy_mapping_fn=mapping)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs={p: RLModuleSpec() for p in sorted(policies)})
        )
        .training(train_batch_size_per_learner=batch, minibatch_size=max(batch // 8, 1), num_epochs=2)
        .learners(num_learners=0)  # the learner in the driver: the CPUs go to the env runners
        .debugging(seed=args.seed, log_level="ERROR")
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    require("ray", ["ray", "torch"], "--engine rllib")
    if args.out.exists():
        raise UsageError(f"{args.out} already exists; choose a new --out (results are never overwritten)")
    import ray
    from ray.tune.registry import register_env

    started = not ray.is_initialized()
    if started:
        local = {"num_cpus": args.num_env_runners + 1} if args.address is None else {}
        ray.init(address=args.address or "local", include_dashboard=False, log_to_driver=False, **local)
    register_env(ENV_ID, _make_env)
    args.out.mkdir(parents=True)
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    write_json(args.out / "config.json", {"engine": "rllib", "ray": ray.__version__, **config})
    algo = build_config(args).build_algo()
    progress: list[dict[str, Any]] = []
    try:
        for i in range(args.iterations):
            start = time.perf_counter()
            runners = algo.train().get("env_runners", {})
            row = {
                "iteration": i + 1,
                "seconds": time.perf_counter() - start,
                "episode_return_mean": runners.get("episode_return_mean"),
                "episode_len_mean": runners.get("episode_len_mean"),
                "env_steps_sampled": runners.get("num_env_steps_sampled_lifetime"),
            }
            progress.append(row)
            write_json(args.out / "progress.json", progress)
            if not args.no_progress:
                print(f"iteration {i + 1}/{args.iterations}: return {row['episode_return_mean']}", flush=True)
    finally:  # an interrupt keeps what was learnt so far
        algo.save_to_path(str((args.out / "checkpoint").resolve()))
        algo.stop()
        if started:
            ray.shutdown()
    print(f"wrote {args.out / 'progress.json'} and {args.out / 'checkpoint'}")
    return 0
