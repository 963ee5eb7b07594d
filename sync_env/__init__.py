"""sync-env: networked robot manipulators synchronising with a leader, as a
PettingZoo parallel environment.

>>> import sync_env
>>> env = sync_env.parallel_env("paper")
>>> obs, infos = env.reset(seed=0)

The registered ids (PettingZoo: :data:`PAPER_ID`, :data:`RL_ID`; Gymnasium:
:data:`GYMNASIUM_ID`) are listed, with their version history, in
:data:`sync_env.registration.ENV_IDS`.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import wrappers

from sync_env import graph, presets  # presets: registers the catalogue make_scenario reads
from sync_env.core import StepResult, SyncCore
from sync_env.fronts.aec import SyncAECEnv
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
from sync_env.registration import ENV_IDS, GYMNASIUM_ID, PAPER_ID, RL_ID, RetiredEnvError, register_all
from sync_env.reward import Reward
from sync_env.robot import TWO_LINK_ARM, LagrangianModel, TwoLinkArm, TwoLinkParams
from sync_env.scenario import (
    PRESETS,
    Broadcast,
    InitialState,
    Scenario,
    make_scenario,
)
from sync_env.spec import AgentSpec, AgentSpecs, describe_agents
from sync_env.tasks import ConsensusTask, FormationTask, RewardTerm, Task, register_term
from sync_env.topology import TopologySchedule

__version__ = "0.1.0"


def parallel_env(scenario: str | Scenario = "paper", **overrides: Any) -> SyncParallelEnv:
    """The ParallelEnv for a preset or Scenario; see :class:`SyncParallelEnv` for the
    keyword arguments (``render_mode``, ``obs_dtype`` and any Scenario field)."""
    return SyncParallelEnv(scenario, **overrides)


def raw_env(scenario: str | Scenario = "paper", **overrides: Any) -> Any:
    """The AEC version of :func:`parallel_env` (PettingZoo's parallel_to_aec, with each
    action checked when it is given: :class:`sync_env.fronts.aec.SyncAECEnv`)."""
    return SyncAECEnv(parallel_env(scenario, **overrides))


def env(scenario: str | Scenario = "paper", **overrides: Any) -> Any:
    """:func:`raw_env` with PettingZoo's standard order-enforcing wrapper."""
    return wrappers.OrderEnforcingWrapper(raw_env(scenario, **overrides))


# the registered ids (sync_env.registration.ENV_IDS); the Gymnasium entry point names
# sync_env.agents as a string, imported by gym.make only, so this package never imports it
register_all()

__all__ = [
    "ENV_IDS",
    "ENV_NAME",
    "GYMNASIUM_ID",
    "PAPER_ID",
    "PRESETS",
    "RL_ID",
    "TWO_LINK_ARM",
    "AgentSpec",
    "AgentSpecs",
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
    "RetiredEnvError",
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
