"""What a task is: the objective, the reward terms and the extra observation entries.

A task says what the followers must achieve and how a step is scored. It is the unit a
user adds, in one file:

- its **objective**: the target each follower is judged on, q_i → q0 + δ_i, through
  per-follower offsets δ (zero for plain consensus), so tracking metrics, the reward's
  tracking term and the formation laws all read one definition;
- its **reward terms**, each a :class:`RewardTerm` registered by name with its scale and
  bounds, written once as a pure function of the batched :class:`StepContext`;
- optional **observation entries** (:class:`ObservationEntry`) appended to every
  agent's observation after the built-in fields.

The built-in task, :class:`sync_env.tasks.consensus.ConsensusTask`, is today's tracking +
sync + effort reward; it has a compiled form as well. A user's term joins any task
through ``extra_terms``:

>>> import numpy as np
>>> from sync_env.tasks import RewardTerm, register_term
>>> def calm(ctx):  # a penalty on speed, in [−1, 0]
...     return -np.minimum(1.0, (ctx.qd ** 2).sum(-1) / 100.0)
>>> _ = register_term(RewardTerm("calm_doc", calm, scale=0.1, bounds=(-1.0, 0.0)))

``sync_env.parallel_env("rl", task=ConsensusTask(extra_terms=("calm_doc",)))`` then
reports ``reward_calm_doc`` in every agent's info and adds it to the reward. The env's
divergence term is always last and is sized for the task's worst per-step cost.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sync_env.arrays import FloatArray

SyncCore = Any  # sync_env.core.SyncCore: tasks read the core they are bound to, never import it


@dataclass(slots=True)
class StepContext:
    """The batched arrays a reward term may read after a step (B envs, m followers,
    n joints). Every array is the core's own: read it, never write it.

    Attributes:
        q, qd: the true state after the step (B, m, n), rad and rad/s.
        q_applied: the state the torque was applied in (B, m, n), rad.
        torque: the torque applied over the step (B, m, n), N·m (after the limit).
        q0, qd0, qdd0: the leader at the new time (B, n), rad, rad/s, rad/s².
        q_rel: q − δ (B, m, n), rad, the positions relative to the task's offsets (q
            itself when they are zero): the objective is q_rel,i → q0 for every i.
        plant_params: the true plant's parameters (1 or B, m, P).
        steps: control steps taken (B,); t: time (B,), s.
        diverged: the envs that diverged this step (B,).
        core: the core itself (its scenario, model, tables), for what the arrays above
            do not cover.
    """

    q: FloatArray
    qd: FloatArray
    q_applied: FloatArray
    torque: FloatArray
    q0: FloatArray
    qd0: FloatArray
    qdd0: FloatArray
    q_rel: FloatArray
    plant_params: FloatArray
    steps: NDArray[np.int64]
    t: FloatArray
    diverged: NDArray[np.bool_]
    core: SyncCore


TermFunction = Callable[[StepContext], FloatArray]
RewardStage = Callable[..., dict[str, FloatArray]]
"""``stage(q_applied, leader, applied, graph, diverged) -> {name: (B, m)}``: the state
the torque was applied in (B, m, n) rad, the leader (q0, q̇0, q̈0) each (B, n), the
applied torque (B, m, n) N·m, the graph in force (weight, mask, pinning, leader mask)
and the diverged envs (B,); the current state is the core's."""


@dataclass(frozen=True)
class RewardTerm:
    """A named reward term: ``scale · fn(ctx)``, with ``fn(ctx)`` (B, m) inside ``bounds``.

    Attributes:
        name: its key: ``reward_<name>`` in infos and ``reward_terms[name]`` in the core's
            results; letters, digits and underscores.
        fn: the term on the batched :class:`StepContext`, returning (B, m) floats within
            ``bounds`` (a value outside them is an error, named, not clipped).
        scale: the weight it enters the reward with (≥ 0).
        bounds: (low, high) of ``fn``'s values per step, low ≤ high ≤ 0 for a cost; they
            size the divergence charge (a divergence must cost more than any continuation).
        description: one line for tables and docs.
        check: check every step that the values are within ``bounds`` (the built-in
            terms, proven bounded and tested, skip it).
    """

    name: str
    fn: TermFunction
    scale: float = 1.0
    bounds: tuple[float, float] = (-1.0, 0.0)
    description: str = ""
    check: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier() or self.name == "divergence":
            raise ValueError(
                f"RewardTerm.name must be an identifier other than 'divergence', got {self.name!r}"
            )
        if not callable(self.fn):
            raise TypeError(f"RewardTerm {self.name!r}: fn must be callable, got {type(self.fn).__name__}")
        if (
            isinstance(self.scale, bool)
            or not isinstance(self.scale, (int, float))
            or not (math.isfinite(self.scale) and self.scale >= 0)
        ):
            raise ValueError(
                f"RewardTerm {self.name!r}: scale must be a finite number ≥ 0, got {self.scale!r}"
            )
        low, high = self.bounds
        numbers = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (low, high))
        if not numbers or math.isnan(low) or not math.isfinite(high) or not low <= high:
            raise ValueError(
                f"RewardTerm {self.name!r}: bounds must be (low, high) with low ≤ high, high finite "
                f"(low may be -inf for an unbounded cost), got {self.bounds!r}"
            )

    @property
    def worst_cost(self) -> float:
        """The most this term can take from one step's reward, scale · max(0, −low)."""
        return self.scale * max(0.0, -float(self.bounds[0]))

    def evaluate(self, ctx: StepContext) -> FloatArray:
        """``scale · fn(ctx)`` (B, m), after checking shape, finiteness and bounds."""
        value = np.asarray(self.fn(ctx), dtype=np.float64)
        if not self.check:
            return value if self.scale == 1.0 else self.scale * value
        shape = ctx.q.shape[:2]
        if value.shape != shape:
            raise ValueError(
                f"reward term {self.name!r} returned shape {value.shape}; "
                f"it must be {shape} (envs, followers)"
            )
        low, high = self.bounds
        if not (np.all(value >= low) and np.all(value <= high)):  # NaN fails both
            bad = value[~((value >= low) & (value <= high))]
            raise ValueError(
                f"reward term {self.name!r} returned {float(bad.ravel()[0])!r}, outside its declared bounds "
                f"{self.bounds}: fix the term or its bounds"
            )
        return value if self.scale == 1.0 else self.scale * value


_TERMS: dict[str, RewardTerm] = {}
TERMS: Mapping[str, RewardTerm] = MappingProxyType(_TERMS)
"""Every registered reward term, by name (read-only; :func:`register_term` adds)."""


def register_term(term: RewardTerm, *, replace: bool = False) -> RewardTerm:
    """Register ``term`` under its name so tasks can name it; returns it. A second term of
    the same name is refused unless ``replace`` (re-running a notebook cell)."""
    if not isinstance(term, RewardTerm):
        raise TypeError(f"register_term takes a RewardTerm, got {type(term).__name__}")
    if term.name in _TERMS and not replace and _TERMS[term.name] is not term:
        raise ValueError(f"a reward term named {term.name!r} is already registered (pass replace=True)")
    _TERMS[term.name] = term
    return term


def resolve_terms(owner: str, terms: Any) -> tuple[RewardTerm, ...]:
    """A task's ``extra_terms`` (names or RewardTerms, a list or tuple), resolved, with a
    clear error for anything else and for repeated names (the built-in ones included)."""
    if isinstance(terms, (str, bytes)) or not isinstance(terms, (list, tuple)):
        raise TypeError(
            f"{owner}.extra_terms must be a list or tuple of reward term names or RewardTerms, got {terms!r}"
        )
    try:
        return tuple(resolve_term(t) for t in terms)
    except ValueError as exc:
        raise ValueError(f"{owner}.extra_terms: {exc}") from None


def resolve_term(term: str | RewardTerm) -> RewardTerm:
    """A term given by name (registered) or as a :class:`RewardTerm`."""
    if isinstance(term, RewardTerm):
        return term
    if isinstance(term, str) and term in _TERMS:
        return _TERMS[term]
    raise ValueError(
        f"unknown reward term {term!r}; registered terms are {sorted(_TERMS)} "
        "(register yours with sync_env.tasks.register_term)"
    )


@dataclass(frozen=True)
class ObservationEntry:
    """An extra observation field a task appends after the built-in ones.

    Attributes:
        name: the field's name in the layout (``env.layout.get(obs, name)``).
        size: its length per agent.
        bound: |value| ≤ bound (the observation box), in the field's unit.
        fn: (core) -> (m, size) or (B, m, size) array, the field's values; constant
            fields are evaluated once per core.
        constant: the values do not change during an episode.
        description: one line with the unit.
    """

    name: str
    size: int
    bound: float
    fn: Callable[[Any], FloatArray]
    constant: bool = True
    description: str = ""


def make_context(
    core: SyncCore,
    offsets: FloatArray | None,
    q_applied: FloatArray,
    leader: tuple[FloatArray, FloatArray, FloatArray],
    applied: FloatArray,
    diverged: NDArray[np.bool_],
) -> StepContext:
    """The :class:`StepContext` of the step just taken by ``core`` (offsets δ (m, n) or None)."""
    sim = core.sim
    params = sim.plant_params if sim.plant_params.ndim == 3 else sim.plant_params[None]
    q_rel = sim.q if offsets is None else sim.q - offsets
    return StepContext(
        sim.q, sim.qd, q_applied, applied, *leader, q_rel, params, sim.steps, sim.t, diverged, core
    )


class Task:
    """Base class of tasks: consensus on the leader, with the given reward terms.

    Subclasses override what differs: :meth:`offsets` (the objective's per-follower
    target offsets), :meth:`terms`, :meth:`observation_entries`, and optionally
    :meth:`bind_compiled` for a compiled reward. A task is a frozen value: equal
    configurations compare equal, and it pickles with the scenario.
    """

    name = "task"

    def terms(self, core: SyncCore) -> tuple[RewardTerm, ...]:
        """The reward terms, in the order they are summed (divergence follows them)."""
        raise NotImplementedError

    def offsets(self, m: int, n: int) -> FloatArray | None:
        """δ (m, n), rad: follower i's target is q0 + δ_i; None for δ = 0 (consensus)."""
        return None

    def observation_entries(self, m: int, n: int) -> tuple[ObservationEntry, ...]:
        """Extra observation fields (none by default)."""
        return ()

    def bind(self, core: SyncCore) -> RewardStage:
        """The reward stage for this core: ``stage(ctx) -> {name: (B, m)}`` in the order of
        :meth:`terms`. The default evaluates each term on the context; a task with a
        compiled form returns its own stage (same names, same order)."""
        terms = self.terms(core)
        offsets = self.offsets(core.m, core.n)

        def stage(
            q_applied: FloatArray, leader: Any, applied: FloatArray, graph: Any, diverged: Any
        ) -> dict[str, FloatArray]:
            ctx = make_context(core, offsets, q_applied, leader, applied, diverged)
            return {term.name: term.evaluate(ctx) for term in terms}

        return stage

    def validate(self, scenario: Any) -> None:
        """Refuse, with a clear error, a scenario this task cannot run on."""

    def describe(self) -> dict[str, Any]:
        """A JSON-friendly description (for run records)."""
        return {"task": self.name}
