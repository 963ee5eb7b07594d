"""Scripted policies: the paper's control laws (corrected) and a model-free baseline.

Every controller is built from the env's public agent description and acts on
observations only (see :mod:`sync_env.agents.base`):

>>> import sync_env, agents
>>> env = sync_env.parallel_env("paper")
>>> policy = agents.BacksteppingController(env.agent_specs)
>>> obs, _ = env.reset(seed=0)
>>> actions = policy.act(obs)  # {agent: torque (2,)}, N·m

``make_controller(name, specs, **kwargs)`` builds one by name from the one registry
(:data:`sync_env.agents.registry.LAWS`; :data:`CONTROLLERS` lists it as (factory, description)).
"""

from __future__ import annotations

from collections.abc import Callable

from sync_env.agents.backstepping import (
    GAIN_PRESETS,
    BacksteppingController,
    BacksteppingGains,
    sampling_ratio,
)
from sync_env.agents.base import Controller, State
from sync_env.agents.computed_torque import ComputedTorqueController
from sync_env.agents.pd import PDController, quasi_static_bound
from sync_env.agents.pid import PIDController
from sync_env.agents.rbf import RBFAdaptiveController
from sync_env.agents.rbf_network import (
    RBFNetwork,
    grid_network,
    leader_network,
    leader_structured_network,
    paper_network,
    working_network,
)
from sync_env.agents.registry import LAWS, make_controller

# name -> (factory(specs, **kwargs), one-line description): a view of sync_env.agents.registry.LAWS
CONTROLLERS: dict[str, tuple[Callable[..., Controller], str]] = {
    name: (law.build, law.description) for name, law in LAWS.items()
}


__all__ = [
    "CONTROLLERS",
    "GAIN_PRESETS",
    "LAWS",
    "BacksteppingController",
    "BacksteppingGains",
    "ComputedTorqueController",
    "Controller",
    "PDController",
    "PIDController",
    "RBFAdaptiveController",
    "RBFNetwork",
    "State",
    "grid_network",
    "leader_network",
    "leader_structured_network",
    "make_controller",
    "paper_network",
    "quasi_static_bound",
    "sampling_ratio",
    "working_network",
]
