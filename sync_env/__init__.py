"""sync-env: networked robot manipulators synchronising with a leader, as a
PettingZoo parallel environment.

>>> import sync_env
>>> env = sync_env.parallel_env("paper")
>>> obs, infos = env.reset(seed=0)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from pettingzoo.utils import parallel_to_aec, wrappers

from sync_env import graph, presets  # presets: registers the catalogue make_scenario reads
from sync_env.core import StepResult, SyncCore
from sync_env.fronts.parallel_env import ENV_NAME, SyncParallelEnv
from sync_env.fronts.single_agent import SingleAgentEnv
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.leader import PaperLeader, PointToPointLeader, SinusoidLeader
from sync_env.observation import ObservationLayout
from sync_env.options import CommDelay, MeasurementNoise, PacketLoss
from sync_env.perturbations import (
    ImpulseDisturbance,
    ModelMismatch,
    NoiseDisturbance,
    SinusoidDisturbance,
    StepDisturbance,
    ViscousFriction,
)
from sync_env.planar_arm import PlanarArm, PlanarArmParams
from sync_env.reward import Reward
from sync_env.robot import TWO_LINK_ARM, LagrangianModel, TwoLinkArm, TwoLinkParams
from sync_env.scenario import (
    PRESETS,
    Broadcast,
    InitialState,
    Scenario,
    make_scenario,
)
from sync_env.spec import AgentSpec, describe_agents
from sync_env.tasks import ConsensusTask, FormationTask, RewardTerm, Task, register_term
from sync_env.topology import TopologySchedule

__version__ = "0.1.0"


def parallel_env(scenario: str | Scenario = "paper", **overrides: Any) -> SyncParallelEnv:
    """The ParallelEnv for a preset or Scenario; see :class:`SyncParallelEnv` for the
    keyword arguments (``render_mode``, ``obs_dtype`` and any Scenario field)."""
    return SyncParallelEnv(scenario, **overrides)


def raw_env(scenario: str | Scenario = "paper", **overrides: Any) -> Any:
    """The AEC version of :func:`parallel_env` (PettingZoo's parallel_to_aec)."""
    return parallel_to_aec(parallel_env(scenario, **overrides))


def env(scenario: str | Scenario = "paper", **overrides: Any) -> Any:
    """:func:`raw_env` with PettingZoo's standard order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(scenario, **overrides))


PETTINGZOO_ID = "sync-env/Sync-v0"
"""The id in PettingZoo's parallel and AEC registries: ``pettingzoo.make(PETTINGZOO_ID, ...)``."""
GYMNASIUM_ID = "sync-env/SingleAgent-v0"
"""The single-agent view in Gymnasium's registry: ``gym.make(GYMNASIUM_ID, law="backstepping")``."""


def _register() -> None:
    """Register the envs with Gymnasium and (≥ 1.27, which has registries) PettingZoo.

    The Gymnasium entry point names a factory in ``agents`` (it builds the scripted team
    law by name); it is a string, imported by ``gym.make`` only, so this package never
    imports ``agents``."""
    if GYMNASIUM_ID not in gym.registry:
        gym.register(GYMNASIUM_ID, entry_point="sync_env.agents.single_agent_env:single_agent_env")
    try:
        from pettingzoo import aec_registry, parallel_registry, register
    except ImportError:  # older PettingZoo: no registry
        return
    if PETTINGZOO_ID not in parallel_registry:
        register("parallel", PETTINGZOO_ID, entry_point="sync_env:parallel_env")
    if PETTINGZOO_ID not in aec_registry:
        register("aec", PETTINGZOO_ID, entry_point="sync_env:env")


_register()

__all__ = [
    "ENV_NAME",
    "GYMNASIUM_ID",
    "PETTINGZOO_ID",
    "PRESETS",
    "TWO_LINK_ARM",
    "AgentSpec",
    "Broadcast",
    "CommDelay",
    "ConsensusTask",
    "FormationTask",
    "ImpulseDisturbance",
    "InitialState",
    "LagrangianModel",
    "MeasurementNoise",
    "ModelMismatch",
    "NoiseDisturbance",
    "ObservationLayout",
    "PacketLoss",
    "PaperLeader",
    "PlanarArm",
    "PlanarArmParams",
    "PointToPointLeader",
    "Reward",
    "RewardTerm",
    "Scenario",
    "SingleAgentEnv",
    "SinusoidDisturbance",
    "SinusoidLeader",
    "StepDisturbance",
    "StepResult",
    "SyncCore",
    "SyncParallelEnv",
    "SyncVectorEnv",
    "Task",
    "TopologySchedule",
    "TwoLinkArm",
    "TwoLinkParams",
    "ViscousFriction",
    "describe_agents",
    "env",
    "graph",
    "make_scenario",
    "parallel_env",
    "presets",
    "raw_env",
    "register_term",
]
