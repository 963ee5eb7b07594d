"""The public description of each agent, from which scripted policies are built.

It holds only what follower i may know: its own nominal robot model, its own link
weights a_ij (in observation-slot order) and b_i, what it receives from the leader,
and the observation layout. Never the simulator, never another agent's state.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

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


def describe_agents(scenario: Scenario, tables: NetworkTables | None = None) -> tuple[AgentSpec, ...]:
    """One :class:`AgentSpec` per follower, in agent order (``tables``: the scenario's,
    when already built, e.g. ``core.tables``)."""
    tables = NetworkTables.build(scenario) if tables is None else tables
    weight, layout, masks = tables.nbr_weight, tables.layout, tables.leader_mask
    arcs = tables.arcs
    nominal = scenario.nominal_params
    limits = scenario.torque_limits
    limit = None if limits is None else tuple(float(x) for x in limits)
    offsets = scenario.task.offsets(scenario.num_followers, scenario.n_dof)
    bias = None
    if offsets is not None:
        if scenario.topology is not None:
            raise ValueError(
                "a task with offsets (a formation) needs a fixed graph: its consensus bias "
                "c = (L + B) δ changes when the graph switches; drop Scenario.topology"
            )
        bias = formation_bias(offsets, scenario.graph.h_matrix)
        bias.setflags(write=False)
    out = []
    for i, name in enumerate(agent_names(scenario.num_followers)):
        own = weight[i] if weight is not None else arcs.weights[0, arcs.indptr[i] : arcs.indptr[i + 1]]
        p, w = nominal[i].copy(), own.copy()
        p.setflags(write=False)
        w.setflags(write=False)
        out.append(
            AgentSpec(
                name=name,
                index=i,
                model=scenario.model,
                nominal_params=p,
                neighbour_weights=w,
                pinning_gain=float(scenario.graph.pinning[i]),
                receives=frozenset(f for f, on in zip(LEADER_MASK_FIELDS, masks[i], strict=False) if on),
                layout=layout,
                dt=scenario.dt,
                torque_limit=limit,
                laws=scenario.laws,
                formation_offset=None if offsets is None else _frozen(offsets[i]),
                neighbour_offsets=(
                    None
                    if offsets is None or tables.nbr_index is None
                    else _frozen(offsets[tables.nbr_index[i]] * tables.nbr_mask[i][:, None])
                ),
                formation_bias=None if bias is None else _frozen(bias[i]),
            )
        )
    return tuple(out)


def _frozen(a: FloatArray) -> FloatArray:
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out
