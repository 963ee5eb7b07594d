"""MAPPO's policy for stable-baselines3: a local actor and a centralised critic.

The training env (``SyncSB3VecEnv(critic_state=True)``) gives each sub-env the
vector [agent's observation (local_dim), global state ``state()``]. The critic reads
all of it; the actor reads only the first ``local_dim`` entries: the rest is
multiplied by zero before its network, so its weights on them never receive a
gradient and the deployed actor needs (and sees) only the agent's own observation.
With parameter sharing this is MAPPO (Yu et al., 2022) with an agent-specific
global state.

This module imports torch and stable-baselines3; ``import sync_env.agents`` does not import it.
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


class LocalView(BaseFeaturesExtractor):
    """The observation with every entry past ``local_dim`` set to zero (no parameters)."""

    def __init__(self, observation_space: spaces.Box, local_dim: int) -> None:
        dim = int(observation_space.shape[0])
        super().__init__(observation_space, features_dim=dim)
        if not 0 < local_dim <= dim:
            raise ValueError(f"local_dim must be in [1, {dim}], got {local_dim}")
        mask = torch.zeros(dim)
        mask[:local_dim] = 1.0
        self.register_buffer("mask", mask)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return observations.flatten(1) * self.mask


class CentralCriticPolicy(ActorCriticPolicy):
    """An ``ActorCriticPolicy`` whose actor sees the local part of the observation only.

    Args:
        local_dim: entries of the agent's own observation at the start of each vector.
        Others: as :class:`stable_baselines3.common.policies.ActorCriticPolicy`;
            ``share_features_extractor`` is always False.
    """

    def __init__(self, *args: Any, local_dim: int, **kwargs: Any) -> None:
        self.local_dim = int(local_dim)
        kwargs["share_features_extractor"] = False
        super().__init__(*args, **kwargs)
        # the actor's extractor: parameter-free, so the optimiser built above is unchanged
        self.pi_features_extractor = LocalView(self.observation_space, self.local_dim)  # type: ignore[arg-type]
        self.features_extractor = self.pi_features_extractor

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["local_dim"] = self.local_dim
        return data


def load_objects(train_config: dict[str, Any]) -> dict[str, Any]:
    """``custom_objects`` for SB3's ``load`` of a run trained with ``train_config``: the
    policy class comes from the run's settings, not from the class path pickled in
    ``model.zip`` (models saved before the package moved to ``sync_env.agents`` name
    ``agents.central_critic``, which no longer imports)."""
    if train_config.get("algorithm", "PPO") == "PPO" and train_config.get("critic") == "central":
        return {"policy_class": CentralCriticPolicy}
    return {}
