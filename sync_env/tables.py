"""Everything derived from a Scenario once: the tables the core, the fronts and the
agent descriptions read (one definition of each).

- the observation's neighbour slots (index, weight, mask) and its layout,
- the graph as CSR arcs (both directions of every link, grouped by receiver), one
  weight row per graph of a switching topology: what the aggregated neighbour mode
  (``Scenario.neighbour_obs = "aggregated"``) and the reward's sync term sum over in
  O(m + E),
- what each follower receives from the leader (the leader mask) and its pinning,
- the switching topology in slot form, with a leader mask per graph,
- the bounds of the observation box, the largest graph weight, and the leader table
  (q0, q̇0, q̈0 at every control instant of an episode),
- the memory check that refuses, before anything is allocated, a core too big to build.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sync_env.arcs import NeighbourArcs
from sync_env.arrays import FloatArray
from sync_env.observation import ObservationLayout
from sync_env.scenario import Scenario
from sync_env.topology import Topology, all_graphs, union_graph


def observation_bounds(
    scenario: Scenario, table: FloatArray | None = None
) -> tuple[float, tuple[float, float, float]]:
    """(position bound in rad, leader bounds (rad, rad/s, rad/s²)) for the observation box.

    A follower that stays under ``speed_bound`` cannot leave
    max|q(0)| + speed_bound·horizon, so that is the position bound (crossing it counts
    as divergence too). The leader's bounds are its largest values over the control
    instants of one episode (read from its :func:`leader_table` when given), plus a
    margin for round-off.
    """
    init = scenario.initial
    start = max(float(np.abs(init.q).max()), 0.0) + init.q_spread
    position = start + scenario.speed_bound * scenario.horizon + 1.0
    if table is not None:
        leader = [float(x) for x in np.abs(table).max(axis=(0, 2))]
    else:
        if scenario.max_steps + 1 <= LEADER_TABLE_MAX_ROWS:
            t = np.arange(scenario.max_steps + 1) * scenario.dt
        else:  # a long episode: a dense grid over it (the 1% margin covers what lies between)
            t = np.linspace(0.0, scenario.max_steps * scenario.dt, LEADER_TABLE_MAX_ROWS)
        leader = [float(np.abs(x).max()) for x in scenario.leader.evaluate(t)]
    return position, (1.01 * leader[0] + 1e-6, 1.01 * leader[1] + 1e-6, 1.01 * leader[2] + 1e-6)


def leader_mask(scenario: Scenario, pinning: FloatArray | None = None) -> FloatArray:
    """(m, 3): which of (q0, q̇0, q̈0) each follower receives (under pinning gains
    ``pinning``, default the scenario graph's)."""
    b = scenario.graph.pinning if pinning is None else pinning
    bc = scenario.broadcast
    position = {"pinned": b > 0, "all": np.ones_like(b, bool), "none": np.zeros_like(b, bool)}
    mask = np.stack(
        [position[bc.position], np.full(b.shape, bc.velocity), np.full(b.shape, bc.acceleration)],
        axis=-1,
    ).astype(float)
    mask.setflags(write=False)
    return mask


LEADER_TABLE_MAX_ROWS = 1 << 20
"""Episodes of up to this many control steps get the leader precomputed at every step."""


def leader_table(scenario: Scenario) -> FloatArray | None:
    """(max_steps + 1, 3, n): (q0, q̇0, q̈0) at every control instant k·dt of an episode,
    evaluated once (None for episodes longer than LEADER_TABLE_MAX_ROWS steps). The
    same times as the core's t = steps·dt, so the values are the ones evaluate gives."""
    if scenario.max_steps + 1 > LEADER_TABLE_MAX_ROWS:
        return None
    t = np.arange(scenario.max_steps + 1) * scenario.dt
    table = np.stack(scenario.leader.evaluate(t), axis=1)
    table.setflags(write=False)
    return table


def topology(scenario: Scenario) -> Topology | None:
    """The scenario's switching topology in slot form, or None for a fixed graph."""
    return None if scenario.topology is None else Topology(scenario.graph, scenario.topology, scenario.dt)


def observation_layout(scenario: Scenario) -> ObservationLayout:
    """The scenario's observation layout (stale flags only when packet loss is on)."""
    return NetworkTables.build(scenario).layout


def _layout(scenario: Scenario, K: int) -> ObservationLayout:
    return ObservationLayout(
        scenario.n_dof,
        K,
        stale_flags=scenario.loss.enabled,
        features=scenario.learning_features,
        aggregated=scenario.neighbour_obs == "aggregated",
        extra=tuple(
            (e.name, e.size, e.bound)
            for e in scenario.task.observation_entries(scenario.num_followers, scenario.n_dof)
        ),
    )


def _has_channel(scenario: Scenario) -> bool:
    return scenario.noise.enabled or scenario.delay.enabled or scenario.loss.enabled


def build_arcs(scenario: Scenario, topo: Topology | None = None) -> NeighbourArcs:
    """The scenario's arcs (``topo``: its topology when already built, for its union graph)."""
    graphs = all_graphs(scenario)
    if len(graphs) == 1:
        base = scenario.graph
    else:
        base = union_graph(graphs) if topo is None else topo.union
    indptr, indices, weight = base.csr
    m = scenario.num_followers
    rows = np.repeat(np.arange(m, dtype=np.int64), np.diff(indptr))
    if len(graphs) == 1:
        weights = weight[None].copy()
    else:
        weights = np.stack([g.link_weights(rows, indices) for g in graphs])
    degree = np.stack([np.bincount(rows, weights=w, minlength=m) for w in weights])  # in arc order
    count = np.stack([np.bincount(rows, weights=(w > 0).astype(float), minlength=m) for w in weights])
    for arr in (rows, weights, degree, count):
        arr.setflags(write=False)
    return NeighbourArcs(indptr, indices, rows, weights, degree, count)


MEMORY_LIMIT_BYTES = 4 << 30
"""Largest working set a core may allocate (observations, channel buffers), bytes."""


def check_memory(scenario: Scenario, num_envs: int, obs_itemsize: int) -> None:
    """Refuse up front a core whose arrays would not fit MEMORY_LIMIT_BYTES, saying how
    much it would need (a star of 10⁵ followers pads every observation to 10⁵ slots).
    Call it before building the tables: the padded neighbour slots alone can be the problem."""
    m, n = scenario.num_followers, scenario.n_dof
    K = min(m, sum(max(g.max_degree, 1) for g in all_graphs(scenario)))  # ≥ K of the union
    slots = K * (2 * n + 2) + K + 1  # the padded neighbour block and its stale flags
    if scenario.neighbour_obs == "aggregated":
        slots = 2 * n + 4  # the sums, degree, count and stale count: no K
    dim = 5 * n + 4 + slots + 11 * n  # an upper bound of the layout's size
    need = num_envs * m * dim * (obs_itemsize + 8)  # the observations, and float64 work arrays
    if scenario.neighbour_obs == "aggregated" and scenario.topology is not None and _has_channel(scenario):
        # the channel needs the union's slot tables (index, and weight and mask per graph)
        need += (2 * len(all_graphs(scenario)) + 1) * m * K * 8
    if scenario.delay.enabled:  # the delay ring of past states
        need += 2 * num_envs * (scenario.delay.longest + 1) * m * n * 8
    if scenario.noise.enabled or scenario.delay.enabled or scenario.loss.enabled:
        need += 2 * num_envs * m * (K + 1) * n * 8  # received neighbour and own data
    if need > MEMORY_LIMIT_BYTES:
        raise ValueError(
            f"this scenario with num_envs = {num_envs} needs about {need / 2**30:.1f} GiB "
            f"({m} followers, {K} neighbour slots each, observations of up to {dim} entries); at most "
            f"{MEMORY_LIMIT_BYTES / 2**30:.0f} GiB are allowed: use fewer envs, followers or a sparser graph"
        )


@dataclass(frozen=True, eq=False)
class NetworkTables:
    """The read-only tables of one scenario (m followers, K neighbour slots, n joints).

    Attributes:
        layout: the observation layout.
        nbr_index, nbr_weight, nbr_mask: (m, K) neighbour slots, the initial graph's
            weights and mask; None in the aggregated mode without a channel (noise,
            delay, loss), which never pads (a channel delivers per slot, so with one
            they are built in both modes).
        arcs: the graph (of every graph of a topology) as CSR arcs.
        pinning: (m,) the initial graph's pinning gains b_i.
        leader_mask: (m, 3) which of (q0, q̇0, q̈0) each follower receives.
        topology: the switching topology in slot form, or None for a fixed graph.
        leader_masks: (G, m, 3) the leader mask under each graph of the topology (None
            for a fixed graph).
        position_bound: rad; leader_bound: (rad, rad/s, rad/s²): the observation's bounds.
        weight_bound: the largest link or pinning weight of every graph used.
        leader_table: (max_steps + 1, 3, n), or None for very long episodes.
    """

    layout: ObservationLayout
    nbr_index: NDArray[np.int64] | None
    nbr_weight: FloatArray | None
    nbr_mask: FloatArray | None
    arcs: NeighbourArcs
    pinning: FloatArray
    leader_mask: FloatArray
    topology: Topology | None
    leader_masks: FloatArray | None
    position_bound: float
    leader_bound: tuple[float, float, float]
    weight_bound: float
    leader_table: FloatArray | None

    @classmethod
    def build(cls, scenario: Scenario) -> NetworkTables:
        topo = topology(scenario)
        padded = scenario.neighbour_obs == "padded" or _has_channel(scenario)
        index = weight = mask = masks = None
        arcs = build_arcs(scenario, topo)
        if topo is None:
            if padded:
                index, weight, mask = scenario.graph.padded_neighbours
        else:
            if padded:
                index, weight, mask = topo.nbr_index, topo.weight[0], topo.mask[0]
            masks = np.stack([leader_mask(scenario, b) for b in topo.pinning])
        K = max(int(np.diff(arcs.indptr).max(initial=0)), 1)  # the (union) graph's max degree
        table = leader_table(scenario)
        position, leader = observation_bounds(scenario, table)  # the leader evaluated once
        return cls(
            layout=_layout(scenario, K),
            nbr_index=index,
            nbr_weight=weight,
            nbr_mask=mask,
            arcs=arcs,
            pinning=scenario.graph.pinning,
            leader_mask=leader_mask(scenario),
            topology=topo,
            leader_masks=masks,
            position_bound=position,
            leader_bound=leader,
            weight_bound=max(
                float(max(g.weights.max(initial=0.0), g.pinning.max())) for g in all_graphs(scenario)
            ),
            leader_table=table,
        )
