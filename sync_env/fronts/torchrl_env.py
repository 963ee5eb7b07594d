"""A batched TorchRL env: B networks of one scenario as one ``EnvBase`` with ``batch_size=[B]``.

A thin front over :class:`sync_env.fronts.vector_env.SyncVectorEnv` (needs torch, torchrl
and tensordict). One step of all B networks is one call into the core and one TensorDict,
where TorchRL's ``PettingZooWrapper`` inside a ``SerialEnv`` converts every network's
dicts to tensors one by one. The data is laid out as that wrapper lays out
:class:`sync_env.fronts.parallel_env.SyncParallelEnv`, with a leading env axis, so that
BenchMARL's PettingZoo-style task code and models read it unchanged: one agent group
``"follower"`` (m agents) with ``observation`` (B, m, dim), ``action`` (B, m, n) N·m,
``reward`` (B, m, 1), ``done``/``terminated``/``truncated`` (B, m, 1) and ``info`` (the
ParallelEnv's per-agent info keys, float32 as the wrapper has them, (B, m) or (B, m, n)); the global
``done``/``terminated``/``truncated`` (B, 1) and the global ``state`` (B, state_dim).

Episode ends are TorchRL's to handle: the vector env runs without autoreset, and
``_reset`` resets the envs its ``"_reset"`` mask names (all of them without one), each
drawing a new start from the batch's one generator. Seeding follows the wrapper: the
seed resets the batch, and the next reset draws the first episode's starts; with B = 1
and the same seed and actions this env gives the wrapper's numbers, value for value.

>>> env = SyncTorchRLEnv("rl", num_envs=10, seed=0)
>>> data = env.rollout(100)  # data["next", "follower", "reward"]: (10, 100, 3, 1)
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.scenario import Scenario

GROUP = "follower"
"""The one agent group, named as TorchRL's PettingZoo wrapper groups ``follower_i``."""


class SyncTorchRLEnv(EnvBase):
    """``num_envs`` networks of one scenario as a batched TorchRL env.

    Args:
        scenario: a preset name or a ``Scenario``.
        num_envs: B, the batch size.
        obs_dtype: "float32" (default) or "float64": observations, state and actions.
        seed: reset the batch with this seed now (as TorchRL's PettingZoo wrapper does).
        device: the torch device of the data.
        backend: the core's backend ("auto", "numba" or "numpy").
        **overrides: any ``Scenario`` field.
    """

    def __init__(
        self,
        scenario: str | Scenario = "rl",
        num_envs: int = 1,
        obs_dtype: str | type = "float32",
        seed: int | None = None,
        device: Any = "cpu",
        backend: str = "auto",
        **overrides: Any,
    ) -> None:
        vec = SyncVectorEnv(
            scenario, num_envs, obs_dtype=obs_dtype, autoreset=False, backend=backend, **overrides
        )
        super().__init__(device=device, batch_size=torch.Size([vec.num_envs]))
        self.vec = vec
        self.scenario = vec.scenario
        self.group_map = {GROUP: list(vec.possible_agents)}
        core = vec.core
        self._dtype = torch.float32 if core.obs_dtype == np.float32 else torch.float64
        self._reward_keys = tuple(f"reward_{name}" for name in core.reward_term_names)
        self._limits = core.position_limits is not None
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # ------------------------------------------------------------------ specs

    def _make_specs(self) -> None:
        B, m, n = self.vec.num_envs, self.vec.num_agents, self.vec.core.n
        agents, flag = (B, m), (B, m, 1)
        info = Composite(
            {key: Unbounded(shape=(*agents, n) if key == "torque" else agents) for key in self._info_keys()},
            shape=agents,
        )
        self.observation_spec = Composite(
            {
                GROUP: Composite(
                    {"observation": self._box(self.vec.single_observation_space, agents), "info": info},
                    shape=agents,
                ),
                "state": self._box(self.vec.state_space, (B,)),
            },
            shape=(B,),
        )
        self.action_spec = Composite(
            {GROUP: Composite({"action": self._box(self.vec.single_action_space, agents)}, shape=agents)},
            shape=(B,),
        )
        self.reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded(shape=flag, dtype=torch.float32)}, shape=agents)},
            shape=(B,),
        )
        dones = ("done", "terminated", "truncated")
        self.done_spec = Composite(
            {
                **{k: Categorical(2, shape=(B, 1), dtype=torch.bool) for k in dones},
                GROUP: Composite(
                    {k: Categorical(2, shape=flag, dtype=torch.bool) for k in dones}, shape=agents
                ),
            },
            shape=(B,),
        )

    def _box(self, box: spaces.Box, lead: tuple[int, ...]) -> Bounded | Unbounded:
        """A gymnasium box with leading dims ``lead``: Bounded when its bounds are finite."""
        shape = (*lead, *box.shape)
        if not (np.isfinite(box.low).all() and np.isfinite(box.high).all()):
            return Unbounded(shape=shape, dtype=self._dtype)
        low, high = (torch.as_tensor(b, dtype=self._dtype).expand(shape) for b in (box.low, box.high))
        return Bounded(low=low, high=high, shape=shape, dtype=self._dtype)

    def _info_keys(self) -> tuple[str, ...]:
        """The ParallelEnv's per-agent info keys, in its order."""
        limits = ("outside_position_limits",) if self._limits else ()
        return ("t", "torque", "torque_clipped", *self._reward_keys, "diverged", "obs_clipped", *limits)

    # ------------------------------------------------------------------ API

    def _set_seed(self, seed: int | None) -> None:
        self.vec.reset(seed=seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        if mask is None:
            obs, _ = self.vec.reset()
        else:
            obs, _ = self.vec.reset(options={"mask": mask})
        B, m, n = self.vec.num_envs, self.vec.num_agents, self.vec.core.n
        info = {"t": _per_agent(self.vec.core.t, m), "torque": np.zeros((B, m, n))}
        for key in self._info_keys()[2:]:  # nothing applied yet: every flag and term 0
            info[key] = np.zeros((B, m))
        return self._data(obs, None, np.zeros((B, m), dtype=bool), np.zeros((B, m), dtype=bool), info)

    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The envs to reset (B,) from the ``"_reset"`` entries, None for all of them."""
        if tensordict is None:
            return None
        masks = [tensordict.get(key, None) for key in ("_reset", (GROUP, "_reset"))]
        masks = [mask.reshape(self.vec.num_envs, -1).any(-1) for mask in masks if mask is not None]
        if not masks:
            return None
        mask = torch.stack(masks).any(0).cpu().numpy()
        return None if mask.all() else mask

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        tau = tensordict.get((GROUP, "action")).detach().cpu().numpy().astype(np.float64)
        obs, reward, terminated, truncated, infos = self.vec.step(tau)
        m = self.vec.num_agents
        info = {
            "t": _per_agent(infos["t"], m),
            "torque": infos["torque"],
            "torque_clipped": infos["torque_clipped"],
        }
        for key, name in zip(self._reward_keys, self.vec.core.reward_term_names, strict=True):
            info[key] = infos["reward_terms"][name]
        info["diverged"] = _per_agent(infos["diverged"], m)
        info["obs_clipped"] = _per_agent(infos["obs_clipped"], m)
        if self._limits:
            info["outside_position_limits"] = infos["outside_position_limits"]
        return self._data(obs, reward, terminated, truncated, info)

    def _data(
        self,
        obs: np.ndarray,
        reward: np.ndarray | None,
        terminated: np.ndarray,
        truncated: np.ndarray,
        info: dict[str, np.ndarray],
    ) -> TensorDictBase:
        """The TensorDict of one reset (``reward`` None) or step from fresh arrays (the
        tensors may share their memory): obs (B, m, dim), reward (B, m), terminated and
        truncated (B, m) bool, info arrays (B, m) or (B, m, n)."""
        B, m = self.vec.num_envs, self.vec.num_agents
        device, dtype = self.device, self._dtype
        done = terminated | truncated
        flags = {"done": done, "terminated": terminated, "truncated": truncated}
        group = {key: torch.from_numpy(value[..., None]) for key, value in flags.items()}
        group["observation"] = torch.as_tensor(obs, dtype=dtype)
        group["info"] = TensorDict(
            {key: torch.as_tensor(value, dtype=torch.float32) for key, value in info.items()},
            batch_size=(B, m),
        )
        if reward is not None:
            group["reward"] = torch.as_tensor(reward[..., None], dtype=torch.float32)
        root: dict[str, Any] = {key: torch.from_numpy(value[:, :1].copy()) for key, value in flags.items()}
        root[GROUP] = TensorDict(group, batch_size=(B, m))
        root["state"] = torch.as_tensor(self.vec.state(), dtype=dtype)
        return TensorDict(root, batch_size=self.batch_size, device=device)


def _per_agent(x: np.ndarray, m: int) -> np.ndarray:
    """A per-env value (B,) as every agent's, (B, m)."""
    return np.repeat(x[:, None], m, axis=1)
