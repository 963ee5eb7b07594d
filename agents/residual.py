"""The scripted law, by name, under a residual policy or beside learned followers.

A residual policy adds a bounded learned correction to a scripted law
(:class:`sync_env.team_actions.TeamActions` defines τ = τ_law + s·a); in a team where
only some followers are learned, the others run a scripted law. Training
(``sync-env train --law``) and evaluation (``sync-env evaluate``) name the law the
same way, and a saved model's ``model.json`` records the name and the scenario
preset, so the law under a residual is rebuilt exactly as it was trained.

Names are those of :data:`sync_env.agents.registry.LAWS` (also :data:`sync_env.agents.CONTROLLERS`). A
law takes the gain preset named after the scenario preset when it has one (the "rl"
gains of the backstepping, RBF and PD laws are stable under the rl preset's 100 Hz
hold; the paper-case gains are not), else its defaults.
"""

from __future__ import annotations

from typing import Any

from sync_env.agents.base import Controller, SpecsLike
from sync_env.agents.registry import LAWS, make_controller


def law_names() -> list[str]:
    """Every law name :func:`make_law` accepts."""
    return sorted(LAWS)


def preset_options(name: str, scenario: str | None) -> dict[str, Any]:
    """The keyword arguments that select law ``name``'s gain preset for ``scenario``
    (:meth:`sync_env.agents.registry.Law.scenario_options`; empty for an unknown name)."""
    return LAWS[name].scenario_options(scenario) if name in LAWS else {}


def make_law(name: str, specs: SpecsLike, scenario: str | None = None) -> Controller:
    """Scripted law ``name`` for these agents, with scenario preset ``scenario``'s gains."""
    return make_controller(name, specs, **preset_options(name, scenario))
