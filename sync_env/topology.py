"""Switching topology: a schedule of follower graphs over time.

The scenario option ``topology`` is a :class:`TopologySchedule` (default ``None``: the
graph never changes). Every graph in it is a validated :class:`~sync_env.graph.Graph`
(so each has H = L + B nonsingular: positive definite when undirected, a nonsingular
M-matrix when directed) over the same followers; directed and undirected graphs may
alternate.

Observation slots are those of the *union* of all the graphs, so slot k of follower i
always names the same (in-)neighbour j; the weight and mask a slot shows are those of
the graph active at the time (0 while the link i–j or arc j → i is absent). Controllers that read
``nbr_weight`` and ``leader_gain`` from the observation follow the switches;
:func:`sync_env.spec.describe_agents` reports the weights of the initial graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from sync_env.arrays import FloatArray, IntArray
from sync_env.graph import Graph


@dataclass(frozen=True, eq=False)
class TopologySchedule:
    """Graphs that take over at given times.

    Args:
        switches: ((t_1, G_1), (t_2, G_2), …) with 0 < t_1 < t_2 < … in s: from t_k on
            (until t_{k+1}) the followers communicate over G_k; before t_1 over
            ``Scenario.graph``.
    """

    switches: tuple[tuple[float, Graph], ...]

    def __post_init__(self) -> None:
        items = self.switches
        if not isinstance(items, (tuple, list)) or len(items) == 0:
            raise ValueError("TopologySchedule.switches must be a non-empty list of (time s, Graph) pairs")
        out, last = [], 0.0
        for k, item in enumerate(items):
            if not (isinstance(item, (tuple, list)) and len(item) == 2):
                raise ValueError(
                    f"TopologySchedule.switches[{k}] must be a (time s, Graph) pair, got {item!r}"
                )
            t, g = item
            if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
                raise ValueError(
                    f"TopologySchedule.switches[{k}] time must be a finite number of s, got {t!r}"
                )
            if t <= last:
                raise ValueError(
                    f"TopologySchedule switch times must be > 0 and strictly increasing; "
                    f"switches[{k}] is at {t} s after {last} s"
                )
            if not isinstance(g, Graph):
                raise TypeError(
                    f"TopologySchedule.switches[{k}] graph must be a Graph, got {type(g).__name__}"
                )
            out.append((float(t), g))
            last = float(t)
        object.__setattr__(self, "switches", tuple(out))

    @property
    def times(self) -> FloatArray:
        return np.array([t for t, _ in self.switches])

    def check(self, base: Graph) -> None:
        """Raise if a scheduled graph has a different number of followers than ``base``."""
        for k, (t, g) in enumerate(self.switches):
            if g.num_followers != base.num_followers:
                raise ValueError(
                    f"TopologySchedule.switches[{k}] (t = {t} s) has {g.num_followers} followers "
                    f"but Scenario.graph has {base.num_followers}: every graph must have the same followers"
                )


def union_graph(graphs: tuple[Graph, ...]) -> Graph:
    """A graph with every link of any of ``graphs`` (weights: the largest), for slot layout.

    If any graph is directed the union is a digraph with every arc j → i of any graph
    (an undirected link i–j gives both arcs), so slot k of follower i names the same
    in-neighbour under every graph."""
    directed = any(g.is_directed for g in graphs)
    if directed:  # arcs as (sender, receiver)
        edges = np.concatenate([np.stack(g.arcs[1::-1], axis=1) for g in graphs])
        weights = np.concatenate([g.arcs[2] for g in graphs])
    else:
        edges = np.concatenate([g.edges for g in graphs])
        weights = np.concatenate([g.weights for g in graphs])
    order = np.lexsort((-weights, edges[:, 1], edges[:, 0]))  # each link's largest weight first
    edges, weights = edges[order], weights[order]
    first = np.ones(len(edges), dtype=bool)
    first[1:] = np.any(edges[1:] != edges[:-1], axis=1)
    b = np.max([g.pinning for g in graphs], axis=0)
    return Graph.from_edges(graphs[0].num_followers, edges[first], weights[first], b, directed=directed)


class Topology:
    """The per-time graph data in the union graph's slot layout.

    Args:
        base: ``Scenario.graph`` (active before the first switch).
        schedule: the switches.
        dt: control period, s.

    Attributes (G graphs, m followers, K union slots): ``nbr_index`` (m, K); per graph
    ``weight`` and ``mask`` (G, m, K), ``pinning`` (G, m), and ``switch_steps`` (G − 1,).
    The slot tables are built on first use (the aggregated neighbour mode, which sums
    over the union's arcs instead, never builds them: a star pads to m − 1 slots).
    """

    def __init__(self, base: Graph, schedule: TopologySchedule, dt: float) -> None:
        self.graphs = (base, *(g for _, g in schedule.switches))
        # the control step at which each switch takes effect (the first at or after t_k)
        self.switch_steps = np.ceil(schedule.times / dt - 1e-9).astype(np.int64)
        self.union = union_graph(self.graphs)
        self.pinning = np.stack([g.pinning for g in self.graphs])

    @cached_property
    def _slots(self) -> tuple[IntArray, FloatArray, FloatArray]:
        index, _, slot_mask = self.union.padded_neighbours
        rows = np.arange(self.union.num_followers)[:, None]
        weight = np.stack([g.link_weights(rows, index) * slot_mask for g in self.graphs])
        return index, weight, (weight > 0).astype(float)

    @property
    def nbr_index(self) -> IntArray:
        return self._slots[0]

    @property
    def weight(self) -> FloatArray:
        return self._slots[1]

    @property
    def mask(self) -> FloatArray:
        return self._slots[2]

    def active(self, steps: IntArray) -> IntArray:
        """Index of the graph active at each env's control step (B,), shape (B,)."""
        return np.searchsorted(self.switch_steps, steps, side="right")


def all_graphs(scenario: Any) -> tuple[Graph, ...]:
    """Every graph the scenario's followers use, the initial one first."""
    schedule = scenario.topology
    return (scenario.graph,) if schedule is None else (scenario.graph, *(g for _, g in schedule.switches))
