"""The public description of each agent, from which scripted policies are built.

It holds only what follower i may know: its own nominal robot model, its own link
weights a_ij (in observation-slot order) and b_i, what it receives from the leader,
and the observation layout. Never the simulator, never another agent's state.
"""

from __future__ import annotations

import operator
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, overload

import numpy as np

from sync_env.arrays import FloatArray
from sync_env.observation import LEADER_MASK_FIELDS, ObservationLayout
from sync_env.robot import LagrangianModel
from sync_env.scenario import Scenario
from sync_env.tables import NetworkTables
from sync_env.tasks import formation_bias


@dataclass(frozen=True, eq=False)
class AgentSpec:
    """What follower ``index`` (agent ``name``) is configured with.

    Attributes:
        name: agent id, ``follower_{index + 1}``.
        index: 0-based follower index.
        model: the robot model family.
        nominal_params: its own nominal parameters, shape (n_params,).
        neighbour_weights: a_ij per observation neighbour slot, shape (K,) (0 = padding);
            in the aggregated neighbour mode without a channel (no slots), a_ij of its
            neighbours in increasing order, shape (degree,).
        pinning_gain: b_i.
        receives: which of "leader_q", "leader_qd", "leader_qdd" it gets.
        layout: the observation layout.
        dt: control period, s.
        torque_limit: |τ| bound per joint, N·m (a tuple of n floats, the scenario's one
            number repeated when it gives one), or None (unlimited).
        laws: law name -> the keyword options that pick its gains on this scenario
            (``Scenario.laws``; the same mapping for every agent).
        formation_offset: δ_i (n,), rad: the task's offset of this follower (its target
            is q0 + δ_i), or None under consensus.
        neighbour_offsets: δ_j of the follower in each neighbour slot (K, n), rad (0 on
            padding), or None (consensus, or the aggregated mode without slots).
        formation_bias: c_i = ((L + B) δ)_i (n,), rad: what the offsets add to the
            consensus error u_i (:func:`sync_env.tasks.formation_bias`), or None.
    """

    name: str
    index: int
    model: LagrangianModel
    nominal_params: FloatArray
    neighbour_weights: FloatArray
    pinning_gain: float
    receives: frozenset[str]
    layout: ObservationLayout
    dt: float
    torque_limit: tuple[float, ...] | None
    laws: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    formation_offset: FloatArray | None = None
    neighbour_offsets: FloatArray | None = None
    formation_bias: FloatArray | None = None

    @property
    def n_dof(self) -> int:
        return self.model.n_dof


def agent_names(m: int) -> list[str]:
    return [f"follower_{i + 1}" for i in range(m)]


def describe_agents(scenario: Scenario, tables: NetworkTables | None = None) -> AgentSpecs:
    """One :class:`AgentSpec` per follower, in agent order (``tables``: the scenario's,
    when already built, e.g. ``core.tables``), as an :class:`AgentSpecs` sequence."""
    return AgentSpecs(scenario, NetworkTables.build(scenario) if tables is None else tables)


class AgentSpecs(Sequence[AgentSpec]):
    """The followers' :class:`AgentSpec` objects, in agent order, built on access.

    It holds the scenario's per-follower arrays once (read-only) and builds spec i when
    it is asked for, so that an env of 10^5 followers does not keep 10^5 spec objects:
    the same spec object is returned while anything still holds it. Indexing, slicing,
    iteration and ``len`` behave as on the tuple of specs; the specs' array fields are
    read-only views of the shared arrays; ``receives`` sets are shared between followers.
    """

    def __init__(self, scenario: Scenario, tables: NetworkTables) -> None:
        m = scenario.num_followers
        self._m = m
        self._model = scenario.model
        self._dt = scenario.dt
        self._laws = scenario.laws
        self._layout = tables.layout
        limits = scenario.torque_limits
        self._limit = None if limits is None else tuple(float(x) for x in limits)
        self._nominal = _frozen(scenario.nominal_params)  # (m, P)
        self._pinning = _frozen(scenario.graph.pinning)  # (m,)
        if tables.nbr_weight is not None:  # a_ij per slot (m, K)
            self._weights, self._indptr = _frozen(tables.nbr_weight), None
        else:  # the aggregated mode without slots: each follower's arcs in increasing order
            self._weights, self._indptr = _frozen(tables.arcs.weights[0]), tables.arcs.indptr
        # which leader signals each follower receives: a code per follower, one set per code
        bits = np.asarray(tables.leader_mask) != 0  # (m, 3)
        self._receives_code = (bits @ (1 << np.arange(len(LEADER_MASK_FIELDS)))).astype(np.int8)
        self._receives = {
            int(c): frozenset(f for j, f in enumerate(LEADER_MASK_FIELDS) if c >> j & 1)
            for c in np.unique(self._receives_code)
        }
        offsets = scenario.task.offsets(m, scenario.n_dof)
        self._offsets = self._bias = None
        self._nbr_index = self._nbr_mask = None
        if offsets is not None:
            if scenario.topology is not None:
                raise ValueError(
                    "a task with offsets (a formation) needs a fixed graph: its consensus bias "
                    "c = (L + B) δ changes when the graph switches; drop Scenario.topology"
                )
            self._offsets = _frozen(offsets)  # δ (m, n) rad
            self._bias = _frozen(formation_bias(offsets, scenario.graph.h_matrix))  # c (m, n) rad
            self._nbr_index, self._nbr_mask = tables.nbr_index, tables.nbr_mask
        self._built: weakref.WeakValueDictionary[int, AgentSpec] = weakref.WeakValueDictionary()

    def __len__(self) -> int:
        return self._m

    @overload
    def __getitem__(self, i: int) -> AgentSpec: ...

    @overload
    def __getitem__(self, i: slice) -> tuple[AgentSpec, ...]: ...

    def __getitem__(self, i: int | slice) -> AgentSpec | tuple[AgentSpec, ...]:
        if isinstance(i, slice):
            return tuple(self[j] for j in range(*i.indices(self._m)))
        i = operator.index(i)
        if not -self._m <= i < self._m:
            raise IndexError(f"follower index {i} out of range for {self._m} followers")
        i %= self._m
        spec = self._built.get(i)
        if spec is None:
            spec = self._built[i] = self._build(i)
        return spec

    def __iter__(self) -> Iterator[AgentSpec]:
        return (self[i] for i in range(self._m))

    def __repr__(self) -> str:
        return f"AgentSpecs({self._m} followers, {getattr(self._model, 'name', type(self._model).__name__)})"

    def by_name(self) -> Mapping[str, AgentSpec]:
        """The specs keyed by agent name (``follower_{i + 1}``), in agent order, built on access."""
        return _SpecsByName(self)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_built"] = None  # weak references do not pickle: specs are rebuilt on access
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._built = weakref.WeakValueDictionary()

    def _build(self, i: int) -> AgentSpec:
        """Spec ``i`` (0 <= i < m) from the shared arrays."""
        if self._indptr is None:
            own = self._weights[i]
        else:
            own = self._weights[self._indptr[i] : self._indptr[i + 1]]
        offsets = self._offsets
        nbr_offsets = None
        if offsets is not None and self._nbr_index is not None:
            nbr_offsets = _frozen(offsets[self._nbr_index[i]] * self._nbr_mask[i][:, None])
        return AgentSpec(
            name=f"follower_{i + 1}",
            index=i,
            model=self._model,
            nominal_params=self._nominal[i],
            neighbour_weights=own,
            pinning_gain=float(self._pinning[i]),
            receives=self._receives[int(self._receives_code[i])],
            layout=self._layout,
            dt=self._dt,
            torque_limit=self._limit,
            laws=self._laws,
            formation_offset=None if offsets is None else offsets[i],
            neighbour_offsets=nbr_offsets,
            formation_bias=None if self._bias is None else self._bias[i],
        )


class _SpecsByName(Mapping[str, AgentSpec]):
    """:class:`AgentSpecs` keyed by agent name (the ParallelEnv's ``agent_specs``)."""

    def __init__(self, specs: AgentSpecs) -> None:
        self._specs = specs

    def __getitem__(self, name: str) -> AgentSpec:
        i = _follower_index(name, len(self._specs))
        if i is None:
            raise KeyError(name)
        return self._specs[i]

    def __iter__(self) -> Iterator[str]:
        return iter(agent_names(len(self._specs)))

    def __len__(self) -> int:
        return len(self._specs)

    def __contains__(self, name: object) -> bool:
        return _follower_index(name, len(self._specs)) is not None

    def __repr__(self) -> str:
        return f"{{follower_1 … follower_{len(self._specs)}: AgentSpec}}"


def _follower_index(name: object, m: int) -> int | None:
    """i for the agent name ``follower_{i + 1}`` of one of m followers, else None."""
    if not isinstance(name, str) or not name.startswith("follower_"):
        return None
    digits = name[len("follower_") :]
    if not digits.isdigit() or digits != str(int(digits)) or not 1 <= int(digits) <= m:
        return None  # "follower_01" is not an agent name
    return int(digits) - 1


def _read_only_through(a: np.ndarray) -> bool:
    """Whether neither ``a`` nor any array it views can be written (so a view of it never changes)."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return True


def _frozen(a: FloatArray) -> FloatArray:
    """A read-only float64 copy (the array itself when it already is one)."""
    if isinstance(a, np.ndarray) and a.dtype == np.float64 and _read_only_through(a):
        return a
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out
