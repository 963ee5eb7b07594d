"""Scripted policies: the paper's control laws (corrected) and a model-free baseline.

Every controller is built from the env's public agent description and acts on
observations only (see :mod:`agents.base`):

>>> import sync_env, agents
>>> env = sync_env.parallel_env("paper")
>>> policy = agents.BacksteppingController(env.agent_specs)
>>> obs, _ = env.reset(seed=0)
>>> actions = policy.act(obs)  # {agent: torque (2,)}, N·m

``make_controller(name, specs, **kwargs)`` builds one by name (:data:`CONTROLLERS`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from agents.backstepping import GAIN_PRESETS, BacksteppingController, BacksteppingGains, sampling_ratio
from agents.base import Controller, SpecsLike
from agents.pd import PDController, quasi_static_bound
from agents.rbf import RBFAdaptiveController, RBFNetwork, grid_network, paper_network, working_network

# name -> (factory(specs, **kwargs), one-line description)
CONTROLLERS: dict[str, tuple[Callable[..., Controller], str]] = {
    "backstepping": (BacksteppingController, "neighbour-only backstepping law (DESIGN.md §3), Table 1 gains"),
    "backstepping-paper": (
        lambda specs, **kw: BacksteppingController(specs, variant="paper", **kw),
        "the paper's eq. 9 (g sign corrected); needs broadcast={'position': 'all'}",
    ),
    "rbf": (RBFAdaptiveController, "RBF adaptive law, working network (learns H online)"),
    "rbf-paper": (
        lambda specs, **kw: RBFAdaptiveController(specs, preset="paper", variant="paper", **kw),
        "the paper's Case 2: Table 2, two Gaussians at 100 (network off); needs q0 everywhere",
    ),
    "pd": (PDController, "model-free distributed PD on the consensus errors"),
}


def make_controller(name: str, specs: SpecsLike, **kwargs: Any) -> Controller:
    """Build controller ``name`` (a key of :data:`CONTROLLERS`) from agent specs."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    return CONTROLLERS[name][0](specs, **kwargs)


__all__ = [
    "CONTROLLERS",
    "GAIN_PRESETS",
    "BacksteppingController",
    "BacksteppingGains",
    "Controller",
    "PDController",
    "RBFAdaptiveController",
    "RBFNetwork",
    "grid_network",
    "make_controller",
    "paper_network",
    "quasi_static_bound",
    "sampling_ratio",
    "working_network",
]
