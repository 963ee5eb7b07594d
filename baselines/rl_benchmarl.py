"""BenchMARL training for the RL benchmark, and its trained actor as a team policy.

:func:`train_benchmarl` runs one BenchMARL experiment (MAPPO, IPPO, MASAC, IDDPG, ...) on
a task of :mod:`sync_env.rl_tasks` through :class:`sync_env.fronts.benchmarl_task.SyncEnvTask`
and returns a :class:`BenchmarlPolicy`: the deterministic actor (the Gaussian's mode, or
the DDPG actor without exploration noise) wrapped as ``policy(obs (B, m, dim)) -> torques
(B, m, n)`` N·m, so that the benchmark's runner evaluates it on the same episodes as the
scripted laws and the SB3 models. One parameter-shared actor drives every follower
(BenchMARL's ``share_policy_params``), so an actor trained on an aggregated-neighbour
observation also runs on a larger graph.

This module imports benchmarl; the benchmark imports it only when a BenchMARL run is due.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# third-party warnings only: torchrl deprecates a base class of its own, its PettingZoo
# wrapper names the PettingZoo version it was tested with, benchmarl builds a deprecated collector
THIRD_PARTY_WARNINGS: tuple[tuple[str, type[Warning]], ...] = (
    (r"Creating \w+ which inherits from WeightUpdaterBase is deprecated", DeprecationWarning),
    ("PettingZoo in TorchRL is tested", UserWarning),
    ("SyncDataCollector has been deprecated", DeprecationWarning),
)

ALGORITHMS = {"mappo": "MappoConfig", "ippo": "IppoConfig", "masac": "MasacConfig", "iddpg": "IddpgConfig"}
"""The benchmark's BenchMARL algorithms: its name -> benchmarl.algorithms class name."""

ON_POLICY = ("mappo", "ippo")


@dataclass(frozen=True)
class BenchmarlBudget:
    """The experiment settings the benchmark changes from BenchMARL's yaml defaults.

    Frames are team steps (one control period of every follower of one network), as
    BenchMARL counts them; SB3 counts agent-steps (m per team step).
    """

    frames: int = 300_000
    """Training budget, team steps."""
    frames_per_batch: int = 6_000
    """Frames collected per iteration (BenchMARL's default)."""
    n_envs: int = 10
    """Networks simulated per collector (BenchMARL's default)."""
    lr: float = 3e-4
    """Adam learning rate (BenchMARL's default 5e-5 learns nothing at these budgets)."""
    minibatch_size: int = 1_000
    minibatch_iters: int = 10
    """On-policy: minibatch size and passes over each batch: 60 gradient steps per 6000 frames,
    as SB3's PPO here (BenchMARL's 400 × 45, 675 steps, costs 11x more per frame)."""
    off_policy_optimizer_steps: int = 200
    """Off-policy: gradient steps per batch (BenchMARL's default 1000 costs 5x more here)."""
    off_policy_batch_size: int = 256
    memory_size: int = 300_000
    extra: dict[str, Any] = field(default_factory=dict)
    """Any other ExperimentConfig field."""


def _silence_third_party() -> None:
    for message, category in THIRD_PARTY_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)


def train_benchmarl(
    algorithm: str,
    overrides: dict[str, Any],
    seed: int,
    budget: BenchmarlBudget,
    folder: Path,
    progress: bool = False,
) -> tuple[BenchmarlPolicy, dict[str, Any]]:
    """Train ``algorithm`` (a key of :data:`ALGORITHMS`) on the ``rl`` preset with the task's
    Scenario ``overrides`` (:data:`sync_env.rl_tasks.TASK_OVERRIDES`); returns the
    deterministic team policy and {"frames", "iterations", "final_train_return"}."""
    if algorithm not in ALGORITHMS:
        raise ValueError(
            f"unknown BenchMARL algorithm {algorithm!r}; the benchmark runs {sorted(ALGORITHMS)}"
        )
    _silence_third_party()
    import torch

    from sync_env.fronts.benchmarl_task import SyncEnvTask

    task = SyncEnvTask.RL.get_task({"preset": "rl", "overrides": dict(overrides)})
    experiment = make_experiment(algorithm, task, seed, budget, folder)
    if not progress:  # BenchMARL draws a tqdm bar per iteration; the benchmark prints its own lines
        import benchmarl.experiment.experiment as bm

        bm.tqdm = _quiet_tqdm(bm.tqdm)
    experiment.run()
    info = {
        "frames": int(experiment.total_frames),
        "iterations": int(experiment.n_iters_performed),
        "final_train_return": float(experiment.mean_return),
    }
    policy = BenchmarlPolicy(experiment.policy, experiment.group_map)
    torch.save(experiment.policy.state_dict(), folder / "policy_state_dict.pt")
    return policy, info


def make_experiment(algorithm: str, task: Any, seed: int, budget: BenchmarlBudget, folder: Path) -> Any:
    """The BenchMARL ``Experiment`` of ``algorithm`` on ``task`` (a BenchMARL TaskClass) with
    the benchmark's settings: BenchMARL's yaml defaults with ``budget`` applied, on the CPU
    with one torch thread, no loggers, evaluation or checkpoints, saved under ``folder``."""
    _silence_third_party()
    import torch
    from benchmarl import algorithms
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    torch.set_num_threads(1)
    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_iters, cfg.max_n_frames = None, budget.frames
    cfg.lr = budget.lr
    cfg.on_policy_collected_frames_per_batch = cfg.off_policy_collected_frames_per_batch = (
        budget.frames_per_batch
    )
    cfg.on_policy_n_envs_per_worker = cfg.off_policy_n_envs_per_worker = budget.n_envs
    cfg.on_policy_minibatch_size, cfg.on_policy_n_minibatch_iters = (
        budget.minibatch_size,
        budget.minibatch_iters,
    )
    cfg.off_policy_n_optimizer_steps = budget.off_policy_optimizer_steps
    cfg.off_policy_train_batch_size = budget.off_policy_batch_size
    cfg.off_policy_memory_size = budget.memory_size
    cfg.loggers, cfg.create_json, cfg.render, cfg.evaluation = [], False, False, False
    cfg.checkpoint_interval, cfg.checkpoint_at_end = 0, False
    for key, value in budget.extra.items():
        if not hasattr(cfg, key):
            raise ValueError(f"BenchmarlBudget.extra: ExperimentConfig has no field {key!r}")
        setattr(cfg, key, value)
    folder.mkdir(parents=True, exist_ok=True)
    cfg.save_folder = str(folder)
    return Experiment(
        task=task,
        algorithm_config=getattr(algorithms, ALGORITHMS[algorithm]).get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=cfg,
    )


def _quiet_tqdm(tqdm: Any) -> Any:
    def make(*args: Any, **kwargs: Any) -> Any:
        return tqdm(*args, **{**kwargs, "disable": True})

    return make


class BenchmarlPolicy:
    """A BenchMARL actor as a team policy: obs (B, m, dim) -> torques (B, m, n), N·m.

    Deterministic: the TanhNormal's deterministic sample (PPO, SAC) or the actor's output
    without its exploration noise (DDPG), under TorchRL's ``ExplorationType.DETERMINISTIC``.
    Through TensorDict a call costs about 20 ms of CPU (20 episodes of 1000 steps: 400 s);
    for a shared-parameter TanhNormal actor the same action is computed from the MLP
    directly (≈ 0.05 ms), high·tanh-scaled as TanhNormal does, and used only if it
    reproduces the TensorDict path on a probe batch.
    """

    def __init__(self, actor: Any, group_map: dict[str, list[str]]) -> None:
        if list(group_map) != ["follower"]:
            raise ValueError(f"expected one agent group 'follower', got {list(group_map)}")
        self.actor = actor
        self.group = "follower"
        self.fast = _tanh_normal_mlp(actor)
        if self.fast is not None:  # keep it only if it gives the actor's own actions
            probe = np.random.default_rng(0).normal(size=(4, len(group_map["follower"]), self._obs_dim()))
            if not np.allclose(self._slow(probe), self.fast(probe), rtol=1e-5, atol=1e-5):
                self.fast = None

    def _obs_dim(self) -> int:
        for module in self.actor.modules():
            spec = getattr(module, "input_spec", None)
            if spec is not None and (self.group, "observation") in spec.keys(True):
                return int(spec[self.group, "observation"].shape[-1])
        raise ValueError("cannot find the actor's observation size")

    def _slow(self, obs: np.ndarray) -> np.ndarray:
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        td = TensorDict({(self.group, "observation"): x}, batch_size=[x.shape[0]])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = self.actor(td)
        return out.get((self.group, "action")).numpy().astype(np.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self._slow(obs) if self.fast is None else self.fast(obs)


def _tanh_normal_mlp(actor: Any) -> Any:
    """obs -> action from a shared, decentralised MLP and a TanhNormal head (BenchMARL's
    MAPPO/IPPO actor), or None when the actor is another kind."""
    import torch
    from torchrl.modules import TanhNormal
    from torchrl.modules.models.multiagent import MultiAgentNetBase

    heads = [m for m in actor.modules() if getattr(m, "distribution_class", None) is TanhNormal]
    nets = [m for m in actor.modules() if isinstance(m, MultiAgentNetBase)]
    if len(heads) != 1 or len(nets) != 1 or not nets[0].share_params or nets[0].centralized:
        return None
    net = nets[0].get_stateful_net()
    kwargs = heads[0].distribution_kwargs
    low = torch.as_tensor(kwargs["low"], dtype=torch.float32).reshape(-1, kwargs["low"].shape[-1])
    high = torch.as_tensor(kwargs["high"], dtype=torch.float32).reshape(-1, kwargs["high"].shape[-1])
    if not (torch.all(low == low[0]) and torch.all(high == high[0])):  # per-agent bounds: keep TensorDict
        return None
    low, high = low[0], high[0]  # one joint box for every follower: the actor then runs on any m

    def act(obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            logits = net(x)
            loc = logits[..., : logits.shape[-1] // 2]  # NormalParamExtractor: (loc, scale) halves
            action = low + (high - low) * (torch.tanh(loc) + 1) / 2
        return action.numpy().astype(np.float64)

    return act
