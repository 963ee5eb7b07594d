"""The single-agent Gymnasium view with its scripted team law chosen by name.

``gym.make("sync-env/SingleAgent-v1", ...)`` (registered by ``import sync_env``) calls
:func:`single_agent_env`. It lives here, above ``sync_env``, because naming a law means
knowing the laws.
"""

from __future__ import annotations

from typing import Any

from sync_env.agents.registry import law as registered_law

from sync_env import Scenario, SingleAgentEnv, describe_agents, make_scenario


def single_agent_env(
    scenario: str | Scenario = "rl",
    follower: int = 0,
    law: str = "backstepping",
    residual_scale: float | None = None,
    obs_dtype: str | type = "float32",
    render_mode: str | None = None,
    law_kwargs: dict[str, Any] | None = None,
    max_cycles: int | None = None,
    **overrides: Any,
) -> SingleAgentEnv:
    """One learned follower (index ``follower``) in a team driven by the scripted law
    ``law`` (a name of ``agents.CONTROLLERS``, with the gain preset named like the
    scenario preset when it has one, and ``law_kwargs`` on top); the law is also
    the base of a residual policy when ``residual_scale`` (N·m) is given. The other
    arguments are :class:`sync_env.SingleAgentEnv`'s; ``max_cycles`` sets the episode
    length in steps."""
    sc = make_scenario(scenario, max_cycles=max_cycles, **overrides)
    entry = registered_law(law)
    # a preset scenario selects the law's gain preset of the same name (``rl``: tuned for 100 Hz)
    preset = entry.scenario_options(scenario if isinstance(scenario, str) else None)
    scripted = entry.build(describe_agents(sc), **{**preset, **(law_kwargs or {})})
    return SingleAgentEnv(sc, follower, scripted, residual_scale, obs_dtype, render_mode)
