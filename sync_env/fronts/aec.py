"""The AEC view: PettingZoo's parallel_to_aec over the ParallelEnv, with each action
checked when it is given.

PettingZoo's wrapper stores each agent's action and hands them all to the ParallelEnv
after the last agent's turn; a bad action from an earlier agent is refused only then,
and stays stored, so the cycle can never complete. Here the action is checked (by
:func:`sync_env.validation.real_array`, as every front checks it) before it is stored:
a refused action leaves the env exactly as it was, and the same agent acts again.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from sync_env.fronts.parallel_env import SyncParallelEnv
from sync_env.validation import real_array


class SyncAECEnv(parallel_to_aec_wrapper):
    """:class:`SyncParallelEnv` as an AEC env (agents act in turn, one step per cycle)."""

    def __init__(self, parallel_env: SyncParallelEnv) -> None:
        super().__init__(parallel_env)
        self._action_shape = (parallel_env.core.n,)

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if action is not None or not (self.terminations[agent] or self.truncations[agent]):
            action = real_array(action, self._action_shape, f"action of {agent}", "joints", "N·m")
        super().step(action)
