"""How the plant differs from the ideal: disturbance torques, joint friction, model mismatch.

Scenario options, each off by default:

- ``disturbances``: external torques on the joints, a tuple of :class:`StepDisturbance`,
  :class:`ImpulseDisturbance`, :class:`SinusoidDisturbance` and
  :class:`NoiseDisturbance`. Each is evaluated at the start of a control step and held
  over it, like the action, and adds to the (clipped) actuator torque: the torque limit
  bounds the actuators, not the world.
- ``friction``: :class:`ViscousFriction`, τ_f = −c q̇ per joint, inside the dynamics
  (evaluated at every RK4 stage) through :class:`FrictionModel`.
- ``mismatch``: :class:`ModelMismatch`, the plant's masses and lengths differ from the
  nominal model the controllers are given (``Scenario.nominal_params``), by a fixed
  factor or by factors redrawn at every reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from sync_env.arrays import FloatArray
from sync_env.checks import finite_nonneg, finite_tuple, follower_indices, is_number
from sync_env.robot import LagrangianModel

TORQUE_BOUND = 1e9
"""Largest disturbance torque (N·m; an impulse in N·m·s, a noise std in N·m) and viscous
friction coefficient (N·m·s/rad) a scenario accepts. Far beyond anything meant: a torque
of 1e9 N·m on a 1 kg·m² link reaches 1e6 rad/s in 1 ms, so the episode diverges within
its first control period, and a friction coefficient c makes explicit RK4 unstable once
c·h/M exceeds 2.8 (h the physics step, M the link inertia). Larger values (1e39) only
make every step diverge, slowly, or overflow the float32 observations (3.4e38)."""

# ----------------------------------------------------------------------------- disturbances


class _Disturbance:
    """Shared plumbing: per-joint vectors (a scalar means every joint) and followers."""

    kind: ClassVar[str]
    followers: tuple[int, ...] | None

    def check(self, m: int, n: int) -> None:
        """Raise if the disturbance does not fit m followers with n joints."""
        for name in self._joint_fields:
            size = len(getattr(self, name))
            if size not in (1, n):
                raise ValueError(
                    f"{type(self).__name__}.{name} has {size} entries but the robots have "
                    f"{n} joints: give one number (every joint) or {n}"
                )
        if self.followers is not None and max(self.followers) >= m:
            raise ValueError(
                f"{type(self).__name__}.followers {self.followers} names a follower beyond "
                f"the {m} in the graph (indices are 0-based)"
            )

    _joint_fields: ClassVar[tuple[str, ...]]

    def _vector(self, name: str) -> FloatArray:
        return np.asarray(getattr(self, name))

    def _on(self, m: int) -> FloatArray:
        """(m, 1): 1 for the followers this disturbance acts on."""
        on = np.ones((m, 1))
        if self.followers is not None:
            on[:] = 0.0
            on[list(self.followers)] = 1.0
        return on

    def torque(
        self, steps: NDArray[np.int64], dt: float, shape: tuple[int, int, int], rng: np.random.Generator
    ) -> FloatArray:
        """Torque over the control step starting at steps·dt s, ``shape`` (B, m, n), N·m."""
        return self._profile(steps, dt, shape, rng) * self._on(shape[1])

    def _profile(
        self, steps: NDArray[np.int64], dt: float, shape: tuple[int, int, int], rng: np.random.Generator
    ) -> FloatArray:
        raise NotImplementedError


def _validate(obj: Any, owner: str, vectors: dict[str, str], scalars: dict[str, str]) -> None:
    for name, unit in vectors.items():
        bound = None if unit in ("Hz", "rad") else TORQUE_BOUND  # torques, impulses, stds
        object.__setattr__(obj, name, finite_tuple(owner, name, getattr(obj, name), unit, bound=bound))
    for name, unit in scalars.items():
        value = getattr(obj, name)
        if not is_number(value) or not math.isfinite(value):
            raise ValueError(f"{owner}.{name} must be a finite number ({unit}), got {value!r}")
    object.__setattr__(obj, "followers", follower_indices(owner, obj.followers))


@dataclass(frozen=True)
class StepDisturbance(_Disturbance):
    """A constant torque ``magnitude`` (N·m per joint) from ``start`` s on."""

    magnitude: tuple[float, ...] = (1.0,)
    start: float = 0.0
    followers: tuple[int, ...] | None = None
    kind: ClassVar[str] = "step"
    _joint_fields: ClassVar[tuple[str, ...]] = ("magnitude",)

    def __post_init__(self) -> None:
        _validate(self, "StepDisturbance", {"magnitude": "N·m"}, {"start": "s"})

    def _profile(self, steps, dt, shape, rng):  # type: ignore[no-untyped-def]
        on = (steps >= math.ceil(self.start / dt - 1e-9))[:, None, None]  # first step starting at >= start
        return np.where(on, self._vector("magnitude"), 0.0)


@dataclass(frozen=True)
class ImpulseDisturbance(_Disturbance):
    """An angular impulse ``impulse`` (N·m·s per joint) at ``time`` s, delivered as the
    torque impulse/dt over the one control step that contains ``time``."""

    impulse: tuple[float, ...] = (1.0,)
    time: float = 1.0
    followers: tuple[int, ...] | None = None
    kind: ClassVar[str] = "impulse"
    _joint_fields: ClassVar[tuple[str, ...]] = ("impulse",)

    def __post_init__(self) -> None:
        _validate(self, "ImpulseDisturbance", {"impulse": "N·m·s"}, {"time": "s"})
        finite_nonneg("ImpulseDisturbance", "time", self.time, "s")

    def _profile(self, steps, dt, shape, rng):  # type: ignore[no-untyped-def]
        hit = (steps == math.floor(self.time / dt + 1e-9))[:, None, None]
        return np.where(hit, self._vector("impulse") / dt, 0.0)


@dataclass(frozen=True)
class SinusoidDisturbance(_Disturbance):
    """τ_d = amplitude · sin(2π · frequency · t + phase), per joint (N·m, Hz, rad)."""

    amplitude: tuple[float, ...] = (1.0,)
    frequency: tuple[float, ...] = (1.0,)
    phase: tuple[float, ...] = (0.0,)
    followers: tuple[int, ...] | None = None
    kind: ClassVar[str] = "sinusoid"
    _joint_fields: ClassVar[tuple[str, ...]] = ("amplitude", "frequency", "phase")

    def __post_init__(self) -> None:
        _validate(self, "SinusoidDisturbance", {"amplitude": "N·m", "frequency": "Hz", "phase": "rad"}, {})
        if any(f < 0 for f in self.frequency):
            raise ValueError(f"SinusoidDisturbance.frequency must be >= 0 Hz, got {self.frequency}")

    def _profile(self, steps, dt, shape, rng):  # type: ignore[no-untyped-def]
        w = 2.0 * np.pi * self._vector("frequency")
        return (self._vector("amplitude") * np.sin(w * (steps * dt)[:, None] + self._vector("phase")))[
            :, None, :
        ]


@dataclass(frozen=True)
class NoiseDisturbance(_Disturbance):
    """Gaussian white torque noise, std ``std`` N·m per joint, drawn afresh per control
    step, follower and joint from the env's generator and held over the step (its
    power spectral density is std²·dt: halving dt at the same std halves its effect)."""

    std: tuple[float, ...] = (1.0,)
    followers: tuple[int, ...] | None = None
    kind: ClassVar[str] = "noise"
    _joint_fields: ClassVar[tuple[str, ...]] = ("std",)

    def __post_init__(self) -> None:
        _validate(self, "NoiseDisturbance", {"std": "N·m"}, {})
        if any(s < 0 for s in self.std):
            raise ValueError(f"NoiseDisturbance.std must be >= 0 N·m, got {self.std}")

    def _profile(self, steps, dt, shape, rng):  # type: ignore[no-untyped-def]
        return rng.standard_normal(shape) * self._vector("std")


DISTURBANCES: dict[str, type[_Disturbance]] = {
    cls.kind: cls for cls in (StepDisturbance, ImpulseDisturbance, SinusoidDisturbance, NoiseDisturbance)
}
Disturbance = StepDisturbance | ImpulseDisturbance | SinusoidDisturbance | NoiseDisturbance


def disturbance_torque(
    disturbances: tuple[Disturbance, ...],
    steps: NDArray[np.int64],
    dt: float,
    shape: tuple[int, int, int],
    rng: np.random.Generator,
) -> FloatArray:
    """Sum of the disturbances over the control step starting at steps·dt s (steps of
    shape (B,)), of shape ``shape`` = (B, m, n), N·m."""
    total = np.zeros(shape)
    for d in disturbances:  # a handful of terms, each batched over envs and followers
        total += d.torque(steps, dt, shape, rng)
    return total


def check_disturbances(disturbances: Any, m: int, n: int) -> tuple[Disturbance, ...]:
    """Validate the ``Scenario.disturbances`` tuple against m followers and n joints."""
    items = (disturbances,) if isinstance(disturbances, _Disturbance) else disturbances
    if not isinstance(items, (tuple, list)):
        raise TypeError(
            "Scenario.disturbances must be a tuple of StepDisturbance, ImpulseDisturbance, "
            f"SinusoidDisturbance or NoiseDisturbance, got {type(disturbances).__name__}"
        )
    for d in items:
        if not isinstance(d, _Disturbance):
            raise TypeError(
                f"Scenario.disturbances holds a {type(d).__name__}; use one of "
                f"{', '.join(c.__name__ for c in DISTURBANCES.values())}"
            )
        d.check(m, n)
    return tuple(items)


# ----------------------------------------------------------------------------- friction


@dataclass(frozen=True)
class ViscousFriction:
    """Joint viscous friction τ_f = −c ⊙ q̇, c in N·m·s/rad per joint (a scalar means
    every joint). All zero (the default) is off. With τ = 0 it makes the energy
    ½ q̇ᵀMq̇ + U decrease at the rate −q̇ᵀ diag(c) q̇."""

    coefficient: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "coefficient",
            finite_tuple(
                "ViscousFriction",
                "coefficient",
                self.coefficient,
                "N·m·s/rad",
                nonneg=True,
                bound=TORQUE_BOUND,
            ),
        )

    @property
    def enabled(self) -> bool:
        return any(c > 0 for c in self.coefficient)

    def check(self, n: int) -> None:
        if len(self.coefficient) not in (1, n):
            raise ValueError(
                f"ViscousFriction.coefficient has {len(self.coefficient)} entries but the robots "
                f"have {n} joints: give one number (every joint) or {n}"
            )


class FrictionModel:
    """A robot model with joint viscous friction: M q̈ + C q̇ + g = τ − c ⊙ q̇.

    Wraps any :class:`~sync_env.robot.LagrangianModel`; everything but the forward
    dynamics (mass matrix, energy, kinematics) is the wrapped model's.
    """

    def __init__(self, model: LagrangianModel, coefficient: tuple[float, ...]) -> None:
        self.model = model
        self.coefficient = np.broadcast_to(np.asarray(coefficient, dtype=float), (model.n_dof,)).copy()
        self.name, self.n_dof, self.params_type = model.name, model.n_dof, model.params_type

    def __getattr__(self, name: str) -> Any:
        # only reached for names not set on the instance; during unpickling "model" is
        # not set yet, and delegating it would recurse forever
        if name == "model" or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.model, name)

    def forward_dynamics(
        self, q: FloatArray, qd: FloatArray, tau: FloatArray, params: FloatArray
    ) -> FloatArray:
        return self.model.forward_dynamics(q, qd, tau - self.coefficient * qd, params)


# ----------------------------------------------------------------------------- mismatch


@dataclass(frozen=True)
class ModelMismatch:
    """The plant's parameters against the nominal model the controllers are given.

    Args:
        mass: relative error of every link mass: the plant's masses are the nominal
            ones × (1 + mass) (fixed), or × U(1 − mass, 1 + mass) (random).
        length: the same for every link length.
        random: False: one fixed factor. True: factors drawn at every reset, per env,
            follower and parameter, from the env's generator (``reset(seed=…)``).

    The nominal model is ``Scenario.nominal_robots`` (default: ``robots``) and is what
    :func:`sync_env.spec.describe_agents` hands to controllers; the plant is ``robots``
    scaled by this. All zero (the default) is off.
    """

    mass: float = 0.0
    length: float = 0.0
    random: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.random, bool):
            raise TypeError("ModelMismatch.random must be True or False")
        for name in ("mass", "length"):
            value = getattr(self, name)
            if not is_number(value) or not math.isfinite(value):
                raise ValueError(f"ModelMismatch.{name} must be a finite relative error, got {value!r}")
            if self.random and not 0 <= value < 1:
                raise ValueError(
                    f"ModelMismatch.{name} = {value}: a random mismatch draws factors in "
                    "[1 − error, 1 + error], so the error must be in [0, 1)"
                )
            if not self.random and value <= -1:
                raise ValueError(
                    f"ModelMismatch.{name} = {value}: the plant's value is nominal × (1 + error), "
                    "so the error must be > −1"
                )
            object.__setattr__(self, name, float(value))

    @property
    def enabled(self) -> bool:
        return self.mass != 0 or self.length != 0

    def check(self, robots: tuple[Any, ...]) -> None:
        """Raise if the robots' parameter type cannot be scaled."""
        for r in robots:
            if not callable(getattr(r, "scaled", None)):
                raise TypeError(
                    f"ModelMismatch needs robot parameters with a scaled(mass_factor, length_factor) "
                    f"method; {type(r).__name__} has none"
                )

    def fixed_plant(self, robots: tuple[Any, ...]) -> tuple[Any, ...]:
        """The plant's parameter objects under a fixed mismatch (robots unchanged if random)."""
        if not self.enabled or self.random:
            return robots
        return tuple(r.scaled(mass_factor=1 + self.mass, length_factor=1 + self.length) for r in robots)

    def sample(
        self, model: LagrangianModel, robot: Any, params: FloatArray, k: int, rng: np.random.Generator
    ) -> FloatArray:
        """k random plants around ``params`` (m, P): shape (k, m, P)."""
        mass_cols, length_cols = _scaled_columns(model, robot)
        factor = np.ones((k, *params.shape))
        for cols, err in ((mass_cols, self.mass), (length_cols, self.length)):
            if err > 0:
                draw = rng.uniform(1 - err, 1 + err, factor.shape)
                factor = np.where(cols, draw, factor)
        return params * factor


def _scaled_columns(model: LagrangianModel, robot: Any) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which parameter columns are masses and which are lengths, found from the
    parameter type's own ``scaled`` method (so no model's column order is hard-coded)."""
    base = model.stack_params((robot,))[0]
    mass = model.stack_params((robot.scaled(mass_factor=2.0),))[0]
    length = model.stack_params((robot.scaled(length_factor=2.0),))[0]
    return np.isclose(mass, 2 * base) & (base != 0), np.isclose(length, 2 * base) & (base != 0)
