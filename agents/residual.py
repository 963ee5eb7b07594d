"""The scripted law, by name, under a residual policy or beside learned followers.

A residual policy adds a bounded learned correction to a scripted law
(:class:`sync_env.team_actions.TeamActions` defines τ = τ_law + s·a); in a team where
only some followers are learned, the others run a scripted law. Training
(``sync-env train --law``) and evaluation (``sync-env evaluate``) name the law the
same way, and a saved model's ``model.json`` records the name and the scenario
preset, so the law under a residual is rebuilt exactly as it was trained.

Names are those of :data:`agents.CONTROLLERS`. A law takes the gain preset named
after the scenario preset when it has one (the "rl" gains of the backstepping, RBF
and PD laws are stable under the rl preset's 100 Hz hold; the paper-case gains are
not), else its defaults.
"""

from __future__ import annotations

import importlib
from typing import Any

from agents.base import Controller, SpecsLike


def law_names() -> list[str]:
    """Every law name :func:`make_law` accepts."""
    from agents import CONTROLLERS

    return sorted(CONTROLLERS)


# law name prefix -> (module, its preset table, the keyword that selects a preset);
# "rbf-paper" is not here: it fixes its own preset
_PRESET_KEYWORD: dict[str, tuple[str, str, str, frozenset[str]]] = {
    # law: (module, preset table, keyword, scenario names not to map to a preset)
    "backstepping": ("agents.backstepping", "GAIN_PRESETS", "gains", frozenset()),
    # RBF's "paper" preset is the paper's switched-off network (it needs q0 everywhere),
    # a reproduction case rather than gains for the paper scenario: that gets the default
    "rbf": ("agents.rbf", "PRESETS", "preset", frozenset({"paper"})),
    "pd": ("agents.pd", "PRESETS", "preset", frozenset()),
}


def preset_options(name: str, scenario: str | None) -> dict[str, Any]:
    """The keyword arguments that select law ``name``'s gain preset for ``scenario``."""
    key = "backstepping" if name.startswith("backstepping") else name
    if key not in _PRESET_KEYWORD:
        return {}
    module, table, keyword, skip = _PRESET_KEYWORD[key]
    presets = getattr(importlib.import_module(module), table)
    return {keyword: scenario} if scenario in presets and scenario not in skip else {}


def make_law(name: str, specs: SpecsLike, scenario: str | None = None) -> Controller:
    """Scripted law ``name`` for these agents, with scenario preset ``scenario``'s gains."""
    from agents import make_controller

    return make_controller(name, specs, **preset_options(name, scenario))
