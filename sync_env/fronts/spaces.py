"""The spaces every front shares, built from a core (one definition of each box)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from sync_env.core import SyncCore


def observation_space(core: SyncCore) -> spaces.Box:
    """One agent's observation box: the layout's bounds under the scenario's limits."""
    t = core.tables
    low, high = core.layout.bounds(
        core.scenario.speed_bound, t.position_bound, t.leader_bound, t.weight_bound
    )
    return spaces.Box(low.astype(core.obs_dtype), high.astype(core.obs_dtype), dtype=core.obs_dtype)


def action_space(core: SyncCore) -> spaces.Box:
    """One agent's torque box, N·m, per joint: ±the joint's torque limit (unbounded
    without a torque limit)."""
    limit = np.full(core.n, np.inf) if core.torque_limit is None else core.torque_limit
    return spaces.Box(-limit.astype(core.obs_dtype), limit.astype(core.obs_dtype), dtype=core.obs_dtype)


def state_space(core: SyncCore) -> spaces.Box:
    """The global state box (``core.state()``), in the observation dtype."""
    low, high = core.state_bounds()
    return spaces.Box(low.astype(core.obs_dtype), high.astype(core.obs_dtype), dtype=core.obs_dtype)
