"""The RL benchmark's task suite: the ``rl`` preset and four variants, each with one purpose.

Every task is the ``rl`` preset (the paper's arms and leader at 100 Hz, random starts,
a 50 N·m limit, 10 s episodes) with a few fields changed; :data:`TASK_OVERRIDES` holds
those fields, so the same task is built by :func:`sync_env.make_scenario` (``rl`` plus
the overrides), by BenchMARL's task config (``{"preset": "rl", "overrides": ...}``) and
by the functions below. What each task asks of a policy:

- ``nominal`` (:func:`rl_nominal`): the exact plant, a perfect network. Can a learned
  policy reach the accuracy of the model-based law?
- ``mismatch`` (:func:`rl_mismatch`): every link mass of every follower drawn per episode
  from nominal × U(0.7, 1.3) (:class:`~sync_env.perturbations.ModelMismatch`); the
  scripted laws keep the nominal model. Can a policy be robust to a model error the
  model-based law cannot see?
- ``network`` (:func:`rl_network`): measurement noise (1e-3 rad, 1e-2 rad/s on own and
  received data) and a neighbour-link delay drawn per link and episode from 0–1 control
  steps (0–10 ms). Backstepping still synchronises here (RMS tracking 5–10 s ≤ 0.05 rad).
- ``network-severe`` (:func:`rl_network_severe`): 3e-3 rad / 3e-2 rad/s noise and a delay
  of 2–5 steps (20–50 ms) on every link and on the leader's broadcast. Backstepping
  no longer synchronises (≈ 0.1–0.2 rad).
- ``graph`` (:func:`rl_graph`): 10 followers on a seeded random connected graph (mean
  degree 3, weights U(0.3, 0.7), followers 1 and 6 pinned with gain 0.7), aggregated
  neighbour observations (fixed size whatever the degree). The core has no per-episode
  graph draw, so a Scenario holds one graph: the benchmark's evaluation draws a graph
  per evaluation episode from its seed (:func:`graph_for`), and training uses the graph
  of :data:`TRAIN_GRAPH_SEED`. Does a policy scale, and does one trained on the 3-follower
  graph with aggregated neighbours transfer?

The ids to register (gymnasium style): sync-env/RL-v1 (nominal), sync-env/RL-Mismatch-v1,
sync-env/RL-Network-v1, sync-env/RL-NetworkSevere-v1, sync-env/RL-Graph-v1
(:data:`TASK_IDS`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sync_env.graph import Graph, random_connected
from sync_env.options import CommDelay, MeasurementNoise
from sync_env.perturbations import ModelMismatch
from sync_env.scenario import Scenario, make_scenario

MASS_RANGE = 0.3
"""Mismatch task: each link mass is nominal × U(1 − 0.3, 1 + 0.3), per follower and episode."""

GRAPH_FOLLOWERS = 10
GRAPH_MEAN_DEGREE = 3.0
GRAPH_WEIGHTS = (0.3, 0.7)  # like the paper graph's 0.8 and 0.7; heavier links break the
GRAPH_PINNED = (0, 5)  # sampled-data limit dt·(k_z/λmin(M) + k·d_i) < 1 of the rl gains
GRAPH_PIN_GAIN = 0.7
TRAIN_GRAPH_SEED = 0
"""The graph task's training graph; evaluation graphs come from the evaluation seeds."""


def graph_for(seed: int) -> Graph:
    """The graph task's graph drawn from ``seed``: :func:`sync_env.graph.random_connected`
    with the task's size, degree, weights and pinning."""
    return random_connected(
        GRAPH_FOLLOWERS,
        seed=int(seed),
        average_degree=GRAPH_MEAN_DEGREE,
        pinned=list(GRAPH_PINNED),
        weight_range=GRAPH_WEIGHTS,
        gain=GRAPH_PIN_GAIN,
    )


def _noise(q: float) -> MeasurementNoise:
    """σ = q rad on angles and 10 q rad/s on speeds, own and received."""
    return MeasurementNoise(own_q=q, own_qd=10 * q, nbr_q=q, nbr_qd=10 * q)


TASK_OVERRIDES: dict[str, dict[str, Any]] = {
    "nominal": {},
    "mismatch": {"mismatch": ModelMismatch(mass=MASS_RANGE, random=True)},
    "network": {"noise": _noise(1e-3), "delay": CommDelay(steps=0, max_steps=1, leader=False)},
    "network-severe": {"noise": _noise(3e-3), "delay": CommDelay(steps=2, max_steps=5, leader=True)},
    "graph": {"graph": graph_for(TRAIN_GRAPH_SEED), "neighbour_obs": "aggregated"},
}
"""Task name -> the Scenario fields it changes in the ``rl`` preset."""

TASK_IDS: dict[str, str] = {
    "nominal": "sync-env/RL-v1",
    "mismatch": "sync-env/RL-Mismatch-v1",
    "network": "sync-env/RL-Network-v1",
    "network-severe": "sync-env/RL-NetworkSevere-v1",
    "graph": "sync-env/RL-Graph-v1",
}


def _task(name: str) -> Scenario:
    return make_scenario("rl", **TASK_OVERRIDES[name]).replace(
        name=f"rl-{name}" if name != "nominal" else "rl"
    )


def rl_nominal() -> Scenario:
    """The ``rl`` preset itself."""
    return _task("nominal")


def rl_mismatch() -> Scenario:
    """``rl`` with every link mass drawn per episode from nominal × U(0.7, 1.3)."""
    return _task("mismatch")


def rl_network() -> Scenario:
    """``rl`` with 1e-3 rad / 1e-2 rad/s measurement noise and 0–1 step neighbour delays."""
    return _task("network")


def rl_network_severe() -> Scenario:
    """``rl`` with 3e-3 rad / 3e-2 rad/s noise and 2–5 step delays on every link and the leader."""
    return _task("network-severe")


def rl_graph(graph_seed: int = TRAIN_GRAPH_SEED) -> Scenario:
    """10 followers on the random graph of ``graph_seed``, aggregated neighbours."""
    return _task("graph").replace(graph=graph_for(graph_seed))


def rl_aggregated() -> Scenario:
    """The ``rl`` preset with aggregated neighbour observations: a policy trained on it has
    an observation of the same size on any graph (the generalisation rows)."""
    return make_scenario("rl", neighbour_obs="aggregated").replace(name="rl-aggregated")


TASKS: dict[str, Callable[[], Scenario]] = {
    "nominal": rl_nominal,
    "mismatch": rl_mismatch,
    "network": rl_network,
    "network-severe": rl_network_severe,
    "graph": rl_graph,
}
"""Task name -> its Scenario (the training scenario; see the module docstring)."""
