"""The formation task: q_i → q0 + δ_i. Every consensus law holds the formation through
the shifted observation it sees (sync_env.agents.base.formation_view); backstepping
converges on ``paper`` and ``ur5`` with the presets' gains and no options."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sync_env.agents import make_controller
from sync_env.agents.base import formation_view
from sync_env.agents.errors import LocalErrorsLaw

import sync_env
from sync_env import graph, make_scenario
from sync_env.spec import describe_agents
from sync_env.tables import NetworkTables
from sync_env.tasks import FormationTask, formation_bias

PAPER_OFFSETS = np.array([[0.1, -0.1], [0.0, 0.05], [-0.1, 0.1]])  # rad
UR5_OFFSETS = 0.05 * np.array(
    [[1, -1, 1, -1, 1, -1], [-1, 1, 0, 1, -1, 0], [0.5, 0.5, -1, 0, 1, -0.5], [-1, 0, 1, -1, 0, 1]], float
)  # rad


def formation_run(
    preset: str, offsets: np.ndarray, law: str = "backstepping"
) -> tuple[np.ndarray, np.ndarray]:
    """(t (s), max_i ‖q_i − δ_i − q0‖∞ (rad)) of one episode under ``law`` with the
    preset's gains."""
    env = sync_env.parallel_env(preset, task=FormationTask(offsets_rad=offsets))
    controller = make_controller(law, env.agent_specs)
    obs, _ = env.reset(seed=0)
    t, err = [], []
    while env.agents:
        obs, *_ = env.step(controller.act(obs))
        t.append(env.core.t[0])
        err.append(np.abs(env.core.q[0] - offsets - env.core.leader()[0][0]).max())
    return np.array(t), np.array(err)


def test_backstepping_holds_a_formation_on_paper() -> None:
    t, err = formation_run("paper", PAPER_OFFSETS)
    assert err[t >= 5.0].max() < 1e-3
    assert err[0] > 0.1  # it started off the formation: the test can fail


@pytest.mark.slow
def test_backstepping_holds_a_formation_on_ur5() -> None:
    pytest.importorskip("pinocchio")
    t, err = formation_run("ur5", UR5_OFFSETS)
    assert err[t >= 5.0].max() < 1e-3


def test_the_formation_is_the_objective_of_the_reward_and_the_observation() -> None:
    task = FormationTask(offsets_rad=PAPER_OFFSETS)
    env = sync_env.parallel_env("paper", task=task)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(env.layout.get(obs["follower_2"], "own_offset"), PAPER_OFFSETS[1], rtol=1e-6)
    # at the formation exactly, tracking and sync cost nothing; off it, they do
    core = env.core
    leader, graph_now = core.leader(), core.graph_now()
    core.q[0] = leader[0][0] + PAPER_OFFSETS
    no_torque, alive = np.zeros((1, 3, 2)), np.zeros(1, dtype=bool)
    terms = core.plan.rewards(core.q, leader, no_torque, graph_now, alive)
    assert np.all(terms["tracking"] == 0.0) and np.all(terms["sync"] == 0.0)
    core.q[0] = leader[0][0]  # consensus is not this task's objective
    terms = core.plan.rewards(core.q, leader, no_torque, graph_now, alive)
    assert np.all(terms["tracking"] < -0.1) and np.all(terms["sync"] < -0.1)
    with pytest.raises(ValueError, match=r"offsets have shape \(2, 2\)"):
        make_scenario("paper", task=FormationTask(offsets_rad=PAPER_OFFSETS[:2]))
    with pytest.raises(ValueError, match="needs a fixed graph"):
        describe_agents(
            make_scenario(
                "paper", task=task, topology=sync_env.TopologySchedule(((1.0, graph.paper_graph()),))
            )
        )


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    aggregated=st.booleans(),
    m=st.integers(2, 6),
)
def test_the_shifted_observation_gives_the_errors_of_the_shifted_positions(
    seed: int, aggregated: bool, m: int
) -> None:
    """ξ_i of formation_view(obs) equals ξ_i of the positions q − δ and the leader q0
    (the consensus errors of the formation), for padded and aggregated layouts."""
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-0.3, 0.3, (m, 2))
    g = graph.ring(m, pinned=[0], weight=0.7, gain=0.5)
    mode = "aggregated" if aggregated else "padded"
    sc = make_scenario("paper", graph=g, initial={"q": np.zeros((m, 2))}, neighbour_obs=mode)
    shifted = sc.replace(task=FormationTask(offsets_rad=offsets))
    specs = describe_agents(shifted)
    core = sync_env.SyncCore(shifted, num_envs=2)
    core.reset(seed=seed)
    q = rng.uniform(-0.5, 0.5, (2, m, 2))
    core.q[:] = q
    errors = LocalErrorsLaw(core.layout, compiled=False)
    got = errors(formation_view(core.layout, specs, core.observe())).xi
    plain = sync_env.SyncCore(sc, num_envs=2)
    plain.reset(seed=seed)
    plain.q[:] = q - offsets
    want = errors(plain.observe().astype(np.float64)).xi
    np.testing.assert_allclose(got, want, atol=1e-5)  # float32 observations
    bias = formation_bias(offsets, g.h_matrix)
    assert bias.shape == (m, 2)
    assert NetworkTables.build(shifted).layout.dim == NetworkTables.build(sc).layout.dim + 2
