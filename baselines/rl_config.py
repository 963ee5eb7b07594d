"""Every setting of an RL training run, in one dataclass (``sync-env train`` reads it).

The command line exposes each field as ``--field-name``; the run folder's
``config.json`` holds the exact values a run used, so a run is reproduced from it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from sync_env.agents.residual import law_names

from sync_env.scenario import PRESETS

Algorithm = Literal["PPO", "SAC"]
Mode = Literal["plain", "residual"]
Critic = Literal["local", "central"]
Schedule = Literal["constant", "linear"]


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters and set-up of one ``sync-env train`` run."""

    algorithm: Algorithm = "PPO"
    """RL algorithm from stable-baselines3: "PPO" or "SAC"."""
    scenario: str = "rl"
    """Scenario preset the policy is trained on."""
    mode: Mode = "plain"
    """"plain": τ = τ_max · a; "residual": τ = τ_law + residual_scale · a on ``law``."""
    law: str = "backstepping"
    """Scripted law (by name) that is the residual's base and drives the followers not learned."""
    residual_scale: float = 0.5
    """Bound of the residual correction per joint, N·m (used in residual mode only)."""
    critic: Critic = "local"
    """PPO value function input: "local" (the agent's observation) or "central" (MAPPO: plus state())."""
    learned: tuple[int, ...] = ()
    """0-based indices of the followers the policy drives; () means every follower."""
    horizon: float | None = None
    """Episode length, s; None: the preset's (rl: 10 s)."""
    mass_mismatch: float = 0.0
    """Plant masses = nominal × (1 + this); 0.3: the scripted law's model is 30% too light."""
    total_timesteps: int = 300_000
    """Training budget in agent-steps (one follower for one 10 ms control period is one step)."""
    seed: int = 0
    """Seed of the policy, of SB3's generators and of the training envs' initial states."""
    num_envs: int = 8
    """Networks simulated in parallel; SB3 sees num_envs × (learned followers) sub-envs."""
    learning_rate: float = 3e-4
    """Adam learning rate (PPO and SAC); the initial one under a "linear" schedule."""
    lr_schedule: Schedule = "constant"
    """Learning rate over training: "constant", or "linear" decay to 0 at total_timesteps."""
    gamma: float = 0.99
    """Discount per 10 ms step (about 1 s); also the env's reward.discount (divergence charge)."""
    net_arch: tuple[int, ...] = (128, 128)
    """Hidden layer sizes of the actor and of the critic."""
    log_std_init: float = -1.0
    """Initial log std of the Gaussian policy in the [-1, 1] action box (-1: σ ≈ 0.37)."""
    n_steps: int = 256
    """PPO: steps per sub-env per rollout (rollout size n_steps × sub-envs)."""
    batch_size: int = 512
    """PPO minibatch size; SAC batch size."""
    n_epochs: int = 5
    """PPO: optimisation epochs per rollout."""
    gae_lambda: float = 0.95
    """PPO: GAE λ (residual runs use 1.0, Monte-Carlo advantages; see docs/RL.md)."""
    clip_range: float = 0.2
    """PPO: clipping range of the probability ratio."""
    normalize_advantage: bool = True
    """PPO: rescale advantages to zero mean and unit std per minibatch."""
    ent_coef: float = 0.0
    """PPO: entropy bonus coefficient."""
    max_grad_norm: float = 0.5
    """PPO: gradient-norm clip."""
    buffer_size: int = 300_000
    """SAC: replay buffer size, transitions."""
    learning_starts: int = 5_000
    """SAC: transitions collected with the initial policy before learning starts."""
    tau: float = 0.005
    """SAC: Polyak coefficient of the target networks."""
    train_freq: int = 1
    """SAC: vectorised env steps between gradient updates."""
    gradient_steps: int = 1
    """SAC: gradient steps per update."""
    checkpoint_every: int = 50_000
    """Agent-steps between checkpoints (written atomically; the last one is kept)."""
    torch_threads: int = 1
    """torch CPU threads (the machine is shared; the simulator itself is single-threaded)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "learned", tuple(int(i) for i in self.learned))
        object.__setattr__(self, "net_arch", tuple(int(i) for i in self.net_arch))
        for ok, message in _CHECKS:  # in order: the first failing check is reported
            if not ok(self):
                raise ValueError(message(self))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming the valid ones."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown TrainConfig field(s) {unknown}; valid fields are {sorted(names)}")
        tuples = {f.name for f in dataclasses.fields(cls) if str(f.type).startswith("tuple")}
        return cls(**{k: tuple(v) if k in tuples else v for k, v in data.items()})


# ----------------------------------------------------------------------------- checks


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def _positive_finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and value > 0


POSITIVE_INTS = (
    "total_timesteps", "num_envs", "n_steps", "batch_size", "n_epochs", "buffer_size",
    "train_freq", "gradient_steps", "checkpoint_every", "torch_threads",
)  # fmt: skip
POSITIVE = ("residual_scale", "learning_rate", "clip_range", "max_grad_norm")
UNIT_INTERVAL = ("gae_lambda", "tau")  # (0, 1]

Check = tuple[Callable[[TrainConfig], bool], Callable[[TrainConfig], str]]


def _field_checks(names: tuple[str, ...], ok: Callable[[Any], bool], what: str) -> list[Check]:
    """One check per field: ``ok(value)``, else "NAME must be WHAT, got VALUE"."""
    return [
        (
            lambda c, name=name: ok(getattr(c, name)),
            lambda c, name=name: f"{name} must be {what}, got {getattr(c, name)!r}",
        )
        for name in names
    ]


LOG_STD_RANGE = (-20.0, 5.0)
"""The accepted log_std_init, with σ = e^log_std_init in the [-1, 1] action box."""

# (passes(config), error message(config)), checked in this order
_CHECKS: list[Check] = [
    (
        lambda c: c.algorithm in ("PPO", "SAC"),
        lambda c: f"algorithm must be 'PPO' or 'SAC', got {c.algorithm!r}",
    ),
    (
        lambda c: c.scenario in PRESETS,
        lambda c: f"scenario must be a preset, one of {sorted(PRESETS)}; got {c.scenario!r}",
    ),
    (
        lambda c: c.mode in ("plain", "residual"),
        lambda c: f"mode must be 'plain' or 'residual', got {c.mode!r}",
    ),
    (
        lambda c: c.lr_schedule in ("constant", "linear"),
        lambda c: f"lr_schedule must be 'constant' or 'linear', got {c.lr_schedule!r}",
    ),
    (
        lambda c: c.critic in ("local", "central"),
        lambda c: f"critic must be 'local' or 'central', got {c.critic!r}",
    ),
    (
        lambda c: not (c.critic == "central" and c.algorithm != "PPO"),
        lambda c: "critic='central' (MAPPO) needs algorithm='PPO'",
    ),
    (lambda c: c.law in law_names(), lambda c: f"law must be one of {law_names()}, got {c.law!r}"),
    (
        lambda c: all(i >= 0 for i in c.learned) and len(set(c.learned)) == len(c.learned),
        lambda c: f"learned must be distinct follower indices >= 0, got {c.learned}",
    ),
    (
        lambda c: bool(c.net_arch) and all(h >= 1 for h in c.net_arch),
        lambda c: f"net_arch needs at least one layer of size >= 1, got {c.net_arch}",
    ),
    *_field_checks(POSITIVE_INTS, _positive_int, "a positive integer"),
    (
        lambda c: isinstance(c.learning_starts, int) and c.learning_starts >= 0,
        lambda c: f"learning_starts must be an integer >= 0, got {c.learning_starts!r}",
    ),
    *_field_checks(POSITIVE, _positive_finite, "a positive finite number"),
    *_field_checks(UNIT_INTERVAL, lambda v: 0 < v <= 1, "in (0, 1]"),
    (
        lambda c: 0 < c.gamma < 1,
        lambda c: f"gamma must be in (0, 1) (the env's divergence charge is 1/(1 - gamma)), got {c.gamma!r}",
    ),
    (
        lambda c: c.horizon is None or (math.isfinite(c.horizon) and c.horizon > 0),
        lambda c: f"horizon must be a positive number of seconds or None, got {c.horizon!r}",
    ),
    (
        lambda c: math.isfinite(c.mass_mismatch) and c.mass_mismatch > -1,
        lambda c: f"mass_mismatch must be a relative error > -1, got {c.mass_mismatch!r}",
    ),
    (
        # σ = e^log_std_init in the [-1, 1] action box: beyond e^5 ≈ 148 every action is
        # clipped, below e^-20 ≈ 2e-9 nothing is explored, and e^1e9 is inf (NaN losses)
        lambda c: LOG_STD_RANGE[0] <= c.log_std_init <= LOG_STD_RANGE[1],
        lambda c: (
            f"log_std_init must lie in [{LOG_STD_RANGE[0]:g}, {LOG_STD_RANGE[1]:g}] "
            f"(σ = e^log_std_init in the [-1, 1] action box), got {c.log_std_init!r}"
        ),
    ),
    (
        lambda c: math.isfinite(c.ent_coef) and c.ent_coef >= 0,
        lambda c: f"ent_coef must be finite and >= 0, got {c.ent_coef!r}",
    ),
    (
        lambda c: isinstance(c.seed, int) and c.seed >= 0,
        lambda c: f"seed must be an integer >= 0, got {c.seed!r}",
    ),
]
