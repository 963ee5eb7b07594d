"""A policy trained by ``sync-env train --engine rllib`` as a team policy with the
controllers' interface (``policy(obs (B, m, dim)) -> torques (B, m, n)``).

A run folder written by :mod:`sync_env.baselines.rllib_train` holds ``config.json``
(``"engine": "rllib"``, the preset and the policy mapping) and RLlib's algorithm
checkpoint ``checkpoint/``, whose RL modules are read directly (RLlib's
``RLModule.from_checkpoint``; no Ray instance is started). Each follower's observation
row goes through its module ("shared": one module for every follower; "per-follower":
the module named like the agent). The action is the mean of the module's Gaussian
(deterministic), in RLlib's normalised [−1, 1] space, clipped to it and scaled to the
torque limit as RLlib's env runners do (``normalize_actions``: the symmetric box
[−τ_max, τ_max] is τ_max · a), through :class:`sync_env.team_actions.TeamActions`.

Ray and torch are imported only when a run is loaded (the ``ray`` extra).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sync_env.agents.base import NetworkPolicy, SpecsLike

from sync_env.extras import require
from sync_env.spec import agent_names
from sync_env.team_actions import TeamActions

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CONFIG_FILE = "config.json"
CHECKPOINT = "checkpoint"
MODULES = Path("learner_group") / "learner" / "rl_module"  # inside an algorithm checkpoint


def is_rllib_run(path: str | Path) -> bool:
    """Whether ``path`` is a run folder of ``sync-env train --engine rllib``."""
    config = Path(path) / CONFIG_FILE
    try:
        return Path(path).is_dir() and json.loads(config.read_text()).get("engine") == "rllib"
    except (OSError, ValueError, AttributeError):
        return False


class RLlibPolicy(NetworkPolicy):
    """The RL modules of an RLlib run acting for the followers (plain torques).

    Args:
        specs: one AgentSpec per follower.
        modules: RLlib RL modules by module id.
        module_of: the module id of each follower (m entries).
        info: the run's config.json, kept for :meth:`config`.
    """

    def __init__(
        self, specs: SpecsLike, modules: dict[str, Any], module_of: list[str], info: dict[str, Any]
    ) -> None:
        super().__init__(specs, hold_compensation=False)  # the network's output is used as trained
        if len(module_of) != self.m or set(module_of) - set(modules):
            raise ValueError(f"module_of must name one of {sorted(modules)} per follower, got {module_of}")
        for name, module in modules.items():
            shape = tuple(module.observation_space.shape)
            if shape != (self.layout.dim,):
                raise ValueError(
                    f"RLlib module {name!r} observes vectors of shape {shape} but these agents' "
                    f"observations have {self.layout.dim} entries: it was trained on another scenario"
                )
        self.modules, self.module_of, self.info = modules, list(module_of), dict(info)
        self.team = TeamActions(self.m, self.n, self.specs[0].torque_limit, range(self.m))

    @classmethod
    def load(cls, path: str | Path, specs: SpecsLike) -> RLlibPolicy:
        """The policy of the run folder ``path`` (see the module docstring)."""
        folder = Path(path)
        info = json.loads((folder / CONFIG_FILE).read_text())
        modules_dir = folder / CHECKPOINT / MODULES
        if not modules_dir.is_dir():
            raise FileNotFoundError(
                f"{folder} has no RLlib checkpoint ({folder / CHECKPOINT} is written when training ends "
                "or is interrupted): let the run finish, or train it again"
            )
        require("ray", ["ray", "torch"], "loading an RLlib policy")
        from ray.rllib.core.rl_module.rl_module import RLModule

        m = len(tuple(specs))
        names = agent_names(m)
        module_of = ["shared"] * m if info.get("policies") == "shared" else names
        modules = {}
        for name in sorted(set(module_of)):
            if not (modules_dir / name).is_dir():
                found = sorted(p.name for p in modules_dir.iterdir() if p.is_dir())
                raise ValueError(
                    f"{modules_dir} has no module {name!r} (it has {found}): the run was trained "
                    f"for another number of followers than the {m} here"
                )
            modules[name] = RLModule.from_checkpoint(str(modules_dir / name))
        return cls(specs, modules, module_of, info)

    def predict(self, obs: FloatArray) -> FloatArray:
        """The modules' deterministic actions in [−1, 1], (B, m, n), for obs (B, m, dim)."""
        import torch

        actions = np.empty((obs.shape[0], self.m, self.n))
        for name, module in self.modules.items():
            rows = [i for i, of in enumerate(self.module_of) if of == name]
            batch = torch.as_tensor(obs[:, rows].reshape(-1, obs.shape[-1]), dtype=torch.float32)
            with torch.no_grad():
                out = module.forward_inference({"obs": batch})
                dist = module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
                mean = dist.to_deterministic().sample().numpy()
            actions[:, rows] = mean.reshape(obs.shape[0], len(rows), self.n)
        return np.clip(actions, -1.0, 1.0)

    def config(self) -> dict[str, Any]:
        return {"controller": type(self).__name__, "mode": "plain", **self.info}
