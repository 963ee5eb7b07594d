"""A BenchMARL task for sync-env (needs benchmarl, torchrl and tensordict; see the README).

BenchMARL tasks are an Enum (``Task``) whose members name tasks, and a ``TaskClass`` that
builds the TorchRL env. :class:`SyncEnvClass` builds one batched env of all the networks a
collector asks for (:class:`sync_env.fronts.torchrl_env.SyncTorchRLEnv`, ``batch_size``
[num_envs]), laid out as TorchRL's ``PettingZooWrapper`` lays out ``sync_env.parallel_env``
(one group ``follower``, with the global state for MAPPO's critic). BenchMARL wraps an env
without a batch size in a ``SerialEnv`` of ``num_envs`` copies and takes a batched one as
it is (as for VMAS). :class:`SerialSyncEnvClass` is the same task through the wrapper, one
network per env in BenchMARL's ``SerialEnv``: the route the batched env replaces, kept to
check it against (it costs about 10x more CPU per frame).

>>> from sync_env.fronts.benchmarl_task import SyncEnvTask
>>> task = SyncEnvTask.RL.get_task()  # the "rl" preset
>>> task = SyncEnvTask.RL.get_task({"preset": "rl", "overrides": {"torque_limit": 30.0}})
>>> task = SyncEnvTask.RL.get_from_yaml()  # the shipped sync_env/fronts/conf/task/sync_env/rl.yaml

The task configs ship in the package (:data:`CONF`, laid out like BenchMARL's own
``conf/``), and importing this module registers the tasks where BenchMARL looks them up
by name: its ``task_config_registry`` ("sync_env/rl", "sync_env/paper"), its table of
task dataclasses and Hydra's ConfigStore (``sync_env_rl_config``). Hydra then composes
them into BenchMARL's config with ``task=sync_env/rl`` and the search path
``hydra.searchpath=[pkg://sync_env.fronts.conf]``, and
``benchmarl.hydra_config.load_task_config_from_hydra`` builds the task. BenchMARL's own
``benchmarl/run.py`` imports only BenchMARL's tasks, so a Hydra run script imports this
module first. This module imports benchmarl; ``import sync_env`` does not.
"""

from __future__ import annotations

import copy
import importlib.resources
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from benchmarl.environments import _task_class_registry, task_config_registry
from benchmarl.environments.common import Task
from benchmarl.environments.pettingzoo.common import PettingZooClass
from benchmarl.utils import _read_yaml_config
from torchrl.data import Composite
from torchrl.envs import EnvBase
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

from sync_env.fronts.parallel_env import SyncParallelEnv
from sync_env.fronts.torchrl_env import SyncTorchRLEnv
from sync_env.scenario import make_scenario


@dataclass
class TaskConfig:
    """The task's options (the keys a BenchMARL task yaml would hold)."""

    preset: str = "rl"  # a sync_env.PRESETS name
    overrides: dict[str, Any] = field(default_factory=dict)  # any Scenario field
    obs_dtype: str = "float32"  # MAPPO's critic needs the state in the observations' dtype


class SyncEnvClass(PettingZooClass):
    """sync-env as a BenchMARL task: one group ``follower``, continuous torques, a global
    state; ``num_envs`` networks in one batched env.

    The spec helpers are PettingZoo's (observation, info and state split by agent group)
    read from the unbatched specs, so they hold for a batched env and for one network."""

    def _options(self) -> dict[str, Any]:
        return {**asdict(TaskConfig()), **copy.deepcopy(self.config)}

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        options = self._options()

        def make() -> EnvBase:
            return SyncTorchRLEnv(
                options["preset"],
                num_envs=num_envs,
                obs_dtype=options["obs_dtype"],
                seed=seed,
                device=device,
                **options["overrides"],
            )

        return make

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._group_entries(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite:
        return self._group_entries(env, "info")

    def state_spec(self, env: EnvBase) -> Composite | None:
        spec = env.observation_spec_unbatched
        return Composite({"state": spec["state"].clone()}) if "state" in spec.keys() else None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None  # every torque is always allowed

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def _group_entries(self, env: EnvBase, entry: str) -> Composite:
        """The unbatched observation spec with only ``entry`` under each group."""
        spec = env.observation_spec_unbatched.clone()
        for group in self.group_map(env):
            for key in list(spec[group].keys()):
                if key != entry:
                    del spec[group][key]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        options = self._options()
        return make_scenario(options["preset"], **options["overrides"]).max_steps

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    @staticmethod
    def env_name() -> str:
        return "sync_env"


class SerialSyncEnvClass(SyncEnvClass):
    """The same task through TorchRL's ``PettingZooWrapper``, one network per env, which
    BenchMARL batches in a ``SerialEnv``: the route :class:`SyncEnvClass` replaces.

    Every env of that SerialEnv is seeded with the same seed, so its ``num_envs`` networks
    start every episode from the same state; the batched env draws a start per network."""

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        options = self._options()  # num_envs: BenchMARL batches these envs itself (SerialEnv)

        def make() -> EnvBase:
            env = SyncParallelEnv(options["preset"], obs_dtype=options["obs_dtype"], **options["overrides"])
            return PettingZooWrapper(
                env=env, return_state=True, use_mask=False, categorical_actions=True, seed=seed, device=device
            )

        return make


class SyncEnvTask(Task):
    """The presets as BenchMARL tasks."""

    RL = None
    PAPER = None

    @staticmethod
    def associated_class() -> type[SyncEnvClass]:
        return SyncEnvClass

    def get_task(self, config: dict[str, Any] | None = None) -> SyncEnvClass:
        """The task with ``config`` (keys of :class:`TaskConfig`; default: this preset)."""
        options = asdict(TaskConfig(preset=self.name.lower())) if config is None else config
        return self.associated_class()(name=self.name, config=TaskConfig(**options).__dict__)

    def get_from_yaml(self, path: str | None = None) -> SyncEnvClass:
        """The task with the config in ``path``, by default the shipped one
        (:func:`task_yaml`); its keys are checked against :class:`TaskConfig`.

        BenchMARL's own version reads only yaml files inside the benchmarl package."""
        file = task_yaml(self) if path is None else Path(path)
        if not file.is_file():
            raise FileNotFoundError(f"no task config at {file}")
        config = _read_yaml_config(str(file))  # BenchMARL's reader: drops Hydra's "defaults"
        try:
            return self.get_task(config)
        except TypeError as exc:  # an unknown key
            raise ValueError(f"{file}: {exc}; a task config has the keys of TaskConfig") from None


CONF = importlib.resources.files("sync_env.fronts.conf")
"""The shipped config folder (a Hydra search path: ``pkg://sync_env.fronts.conf``)."""


def task_yaml(task: SyncEnvTask) -> Path:
    """The shipped yaml of a task: ``CONF/task/sync_env/<task>.yaml``."""
    return Path(str(CONF / "task" / SyncEnvClass.env_name() / f"{task.name.lower()}.yaml"))


def _register() -> None:
    """Add the tasks where BenchMARL looks tasks up by name (its registries are plain
    dicts filled at its import, for its own tasks); idempotent."""
    for task in SyncEnvTask:
        full_name = f"{SyncEnvClass.env_name()}/{task.name.lower()}"
        task_config_registry.setdefault(full_name, task)
        _task_class_registry.setdefault(full_name.replace("/", "_"), TaskConfig)
    try:
        from hydra.core.config_store import ConfigStore
    except ImportError:  # BenchMARL runs without Hydra too (its Python API)
        return
    for task in SyncEnvTask:  # the schemas the yamls' "defaults" name, as BenchMARL stores its own
        ConfigStore.instance().store(
            name=f"{SyncEnvClass.env_name()}_{task.name.lower()}_config", group="task", node=TaskConfig
        )


_register()
