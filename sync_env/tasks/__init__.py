"""Tasks: what the followers must achieve and how it is scored (see :mod:`sync_env.tasks.base`).

- :class:`ConsensusTask` (the default): track the leader, stay in step with the
  neighbours; tracking + sync + effort, compiled where it can be.
- :class:`FormationTask`: track the leader plus a per-follower offset δ_i.
- :class:`RewardTerm` and :func:`register_term`: a reward term of your own, by name.
"""

from sync_env.tasks.base import (
    TERMS,
    ObservationEntry,
    RewardTerm,
    StepContext,
    Task,
    register_term,
    resolve_term,
)
from sync_env.tasks.consensus import BUILT_IN_TERMS, ConsensusTask
from sync_env.tasks.formation import FormationTask, formation_bias

__all__ = [
    "BUILT_IN_TERMS",
    "TERMS",
    "ConsensusTask",
    "FormationTask",
    "ObservationEntry",
    "RewardTerm",
    "StepContext",
    "Task",
    "formation_bias",
    "register_term",
    "resolve_term",
]
