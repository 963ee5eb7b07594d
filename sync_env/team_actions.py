"""How learned followers' actions become the team's torques (the one definition).

:class:`TeamActions` turns the actions of the learned followers (in [−1, 1]) into the
whole team's torques. It is the one place that defines what a learned action means,
shared by the single-agent view, the SB3 adapter and ``sync_env.agents.learned``:

- plain:    τ_i = τ_max · a_i                      (the action scaled to the torque limit)
- residual: τ_i = τ_law,i(o) + residual_scale · a_i (a bounded correction to a scripted law)
- every follower that is not learned runs the scripted law, τ_i = τ_law,i(o).

The scripted law is any batched policy ``law(obs (B, m, dim)) -> torques (B, m, n)``
(the controllers in ``agents`` are), built from the env's ``describe_agents``. If it
keeps state (adaptive weights), it has ``reset(mask)`` and it is reset with the envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from sync_env.arrays import BoolArray, FloatArray, ObsArray


@runtime_checkable
class TeamPolicy(Protocol):
    """A batched policy for the whole team: observations (B, m, dim) -> torques (B, m, n), N·m.

    A stateful one also has ``reset(mask=None, num_envs=None)`` (see ``sync_env.agents.base``)."""

    def __call__(self, obs: ObsArray) -> ObsArray: ...


def reset_policy(policy: Any, mask: BoolArray | None, num_envs: int) -> None:
    """Reset a policy's state, if it has any: every env, sized to ``num_envs`` (``mask``
    None), or the envs where ``mask`` (B,) is True (the ``agents`` controllers' protocol
    ``reset(mask=None, num_envs=None)``)."""
    reset = getattr(policy, "reset", None)
    if callable(reset):
        if mask is None:
            reset(num_envs=num_envs)
        else:
            reset(mask=mask)


def learned_action_space(n_dof: int) -> spaces.Box:
    """The normalised action box every learned policy acts in: [−1, 1]^n, float32."""
    return spaces.Box(-1.0, 1.0, shape=(n_dof,), dtype=np.float32)


class TeamActions:
    """How the learned followers' normalised actions become the team's torques.

    Args:
        num_followers: m.
        n_dof: n, joints per follower.
        torque_limit: τ_max, N·m: one number, or (n,) per joint; the plain mode scales
            [−1, 1] to [−τ_max, τ_max] on each joint.
        learned: 0-based indices of the learned followers (sorted, distinct).
        scripted: the team's scripted law; it drives every follower not learned and is
            the base of the residual. Required unless every follower is learned in the
            plain mode.
        residual_scale: N·m. ``None``: plain mode. A number s > 0: residual mode,
            τ_i = τ_law,i + s · a_i with a_i ∈ [−1, 1], so the correction is bounded
            by s per joint (the env still clips the sum to τ_max).
    """

    def __init__(
        self,
        num_followers: int,
        n_dof: int,
        torque_limit: float | Sequence[float] | FloatArray | None,
        learned: Sequence[int],
        scripted: TeamPolicy | None = None,
        residual_scale: float | None = None,
    ) -> None:
        learned = tuple(int(i) for i in learned)
        if not learned:
            raise ValueError("at least one follower must be learned")
        if len(set(learned)) != len(learned) or any(not 0 <= i < num_followers for i in learned):
            raise ValueError(
                f"learned followers must be distinct indices in [0, {num_followers}), got {learned}"
            )
        if residual_scale is not None and not (
            isinstance(residual_scale, (int, float)) and np.isfinite(residual_scale) and residual_scale > 0
        ):
            raise ValueError(
                f"residual_scale must be a positive number of N·m or None, got {residual_scale!r}"
            )
        if scripted is not None and not callable(scripted):
            raise TypeError(
                f"scripted must be a batched policy obs -> torques, got {type(scripted).__name__}"
            )
        all_learned = len(learned) == num_followers
        if scripted is None and (residual_scale is not None or not all_learned):
            need = "a residual policy" if residual_scale is not None else "followers that are not learned"
            raise ValueError(
                f"{need} need a scripted law: pass scripted=<policy obs (B, m, dim) -> (B, m, n)>, "
                "e.g. agents.make_controller('backstepping', sync_env.describe_agents(scenario))"
            )
        if residual_scale is None and torque_limit is None:
            raise ValueError(
                "a plain learned policy needs a finite torque_limit to scale its [-1, 1] actions to; "
                "set the scenario's torque_limit or use residual_scale"
            )
        self.num_followers, self.n_dof = num_followers, n_dof
        self.torque_limit = None  # (n,) N·m
        if torque_limit is not None:
            limit = np.asarray(torque_limit, dtype=np.float64)
            if limit.shape not in ((), (n_dof,)):
                raise ValueError(
                    f"torque_limit must be one number or {n_dof} (one per joint), got {torque_limit!r}"
                )
            limit = np.broadcast_to(limit, (n_dof,)).copy()
            if not np.all(np.isfinite(limit) & (limit > 0)):
                raise ValueError(
                    f"torque_limit must be finite and > 0 N·m on every joint, got {torque_limit!r}"
                )
            self.torque_limit = limit
        self.learned = learned
        self.scripted = scripted
        self.residual_scale = None if residual_scale is None else float(residual_scale)

    @property
    def mode(self) -> str:
        return "plain" if self.residual_scale is None else "residual"

    def reset(self, num_envs: int, mask: BoolArray | None = None) -> None:
        """Reset the scripted law's state: all ``num_envs`` envs, or those in ``mask`` (B,)."""
        if self.scripted is not None:
            reset_policy(self.scripted, mask, num_envs)

    def __call__(self, obs: ObsArray, action: ObsArray) -> ObsArray:
        """Torques (B, m, n), N·m, from observations (B, m, dim) and the learned
        followers' actions (B, k, n) in [−1, 1] (clipped to it)."""
        B = obs.shape[0]
        k = len(self.learned)
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (B, k, self.n_dof):
            raise ValueError(
                f"learned actions must have shape {(B, k, self.n_dof)} (envs, learned followers, "
                f"joints), got {action.shape}"
            )
        if not np.all(np.isfinite(action)):
            raise ValueError("learned actions must be finite numbers in [-1, 1]")
        action = np.clip(action, -1.0, 1.0)
        if self.scripted is None:
            tau = np.empty((B, self.num_followers, self.n_dof))
        else:
            tau = np.array(self.scripted(obs), dtype=np.float64)
            if tau.shape != (B, self.num_followers, self.n_dof):
                raise ValueError(
                    f"the scripted law returned shape {tau.shape}; expected "
                    f"{(B, self.num_followers, self.n_dof)} (envs, followers, joints)"
                )
        idx = list(self.learned)
        if self.residual_scale is None:
            assert self.torque_limit is not None  # checked in __init__
            tau[:, idx] = self.torque_limit * action
        else:
            tau[:, idx] += self.residual_scale * action
        return tau
