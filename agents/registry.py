"""The one registry of scripted laws: names, what each fixes, and its presets.

Every command reads the laws from here: ``sync-env simulate --controller``, training
and evaluation under a residual (:mod:`sync_env.agents.residual`), the benchmark suite's
``class = "<name>"``. A :class:`Law` names its controller class, the options the name
fixes (a variant, a preset) and the keyword that picks a gain preset with that
keyword's table. Which gains a law runs on a scenario is the scenario's own choice
(``Scenario.laws``, filled for the presets from :data:`sync_env.presets.LAWS`):
:func:`make_controller` uses it when no gains are given.

>>> from sync_env.agents.registry import LAWS
>>> LAWS["pd"].scenario_options("rl")
{'preset': 'rl'}
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

from sync_env.agents import backstepping, computed_torque, pd, pid, rbf, rbf_network
from sync_env.agents.base import Controller, SpecsLike, as_specs

from sync_env import presets


@dataclass(frozen=True)
class Law:
    """A scripted law under a name.

    Attributes:
        cls: the controller class, built as ``cls(specs, **options, **kwargs)``.
        description: one line for listings.
        options: keyword arguments the name fixes (e.g. ``variant="paper"``).
        preset_keyword: the keyword that selects a gain preset, or None when the name
            fixes its own preset.
        presets: that keyword's choices, name -> preset (the law module's table).
        name: its name in :data:`LAWS`.
    """

    cls: type[Controller]
    description: str
    options: Mapping[str, Any] = field(default_factory=dict)
    preset_keyword: str | None = None
    presets: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""

    @property
    def target(self) -> str:
        """The class as "module:Class" (for configuration files)."""
        return f"{self.cls.__module__}:{self.cls.__qualname__}"

    def build(self, specs: SpecsLike, **kwargs: Any) -> Controller:
        """The controller for these agents (``kwargs`` on top of the fixed options)."""
        return self.cls(specs, **self.options, **kwargs)

    def scenario_options(self, scenario: str | None) -> dict[str, Any]:
        """The keyword arguments that select this law's gains on scenario preset
        ``scenario`` (:data:`sync_env.presets.LAWS`; empty when it names none)."""
        return dict(presets.LAWS.get(scenario or "", {}).get(self.name, {}))

    def build_for(self, specs: SpecsLike, **kwargs: Any) -> Controller:
        """The controller with the gains the agents' scenario names for this law
        (``Scenario.laws``, carried by every spec) under ``kwargs``: a gain given in
        ``kwargs`` wins over the scenario's choice."""
        specs = as_specs(specs)
        chosen = dict(specs[0].laws.get(self.name, {})) if specs else {}
        return self.build(specs, **{**chosen, **kwargs})

    def unstable_reason(self, scenario: str | None) -> str | None:
        """Why this law has no stable gains on preset ``scenario``, or None."""
        return presets.UNSTABLE.get(scenario or "", {}).get(self.name)


_BACKSTEPPING_GAINS = {"preset_keyword": "gains", "presets": backstepping.GAIN_PRESETS}

_LAWS: dict[str, Law] = {
    "backstepping": Law(
        backstepping.BacksteppingController,
        "neighbour-only backstepping law (docs/theory/index.md §Backstepping), Table 1 gains",
        **_BACKSTEPPING_GAINS,
    ),
    "backstepping-paper": Law(
        backstepping.BacksteppingController,
        "the paper's eq. 9 (g sign corrected); needs broadcast={'position': 'all'}",
        options={"variant": "paper"},
        **_BACKSTEPPING_GAINS,
    ),
    "rbf": Law(
        rbf.RBFAdaptiveController,
        "RBF adaptive law, working network (learns H online)",
        preset_keyword="preset",
        presets=rbf.PRESETS,
    ),
    "rbf-paper": Law(
        rbf.RBFAdaptiveController,
        "the paper's Case 2: Table 2, two Gaussians at 100 (network off); needs q0 everywhere",
        options={"preset": "paper", "variant": "paper"},
    ),
    "pd": Law(
        pd.PDController,
        "model-free distributed PD on the consensus errors",
        preset_keyword="preset",
        presets=pd.PRESETS,
    ),
    "pid": Law(
        pid.PIDController,
        "model-free distributed consensus PID, anti-windup (conditional integration + clamp)",
        preset_keyword="preset",
        presets=pid.PRESETS,
    ),
    "computed-torque": Law(
        computed_torque.ComputedTorqueController,
        "nominal-model computed-torque consensus law, q̈0 − K_d ξ̇ − K_p ξ through M̂, Ĉ, ĝ",
        preset_keyword="preset",
        presets=computed_torque.PRESETS,
    ),
}
LAWS: Mapping[str, Law] = MappingProxyType({n: replace(law, name=n) for n, law in _LAWS.items()})

# Every table of named presets a command may list, by law module.
PRESET_TABLES: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "backstepping.gains": backstepping.GAIN_PRESETS,
        "rbf.preset": rbf.PRESETS,
        "rbf.network": rbf_network.NETWORKS,
        "pd.preset": pd.PRESETS,
        "pid.preset": pid.PRESETS,
        "computed_torque.preset": computed_torque.PRESETS,
    }
)


def law(name: str) -> Law:
    """The law registered as ``name``."""
    if name not in LAWS:
        raise ValueError(f"unknown controller {name!r}; choose one of {sorted(LAWS)}")
    return LAWS[name]


def make_controller(name: str, specs: SpecsLike, **kwargs: Any) -> Controller:
    """Build controller ``name`` (a key of :data:`LAWS`) from agent specs, with the gains
    their scenario names for it (``Scenario.laws``) unless ``kwargs`` gives them."""
    return law(name).build_for(specs, **kwargs)


def class_paths() -> dict[str, str]:
    """name -> "module:Class" of the laws whose name fixes no option (the benchmark
    suite's ``class`` aliases)."""
    return {name: entry.target for name, entry in LAWS.items() if not entry.options}


__all__ = ["LAWS", "PRESET_TABLES", "Law", "class_paths", "law", "make_controller"]
