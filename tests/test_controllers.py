"""Scripted controllers: locality, interface and input checks (convergence: test_convergence.py)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import sync_env.agents as agents
from sync_env.agents import BacksteppingController, PDController, RBFAdaptiveController

import sync_env
from sync_env import graph
from sync_env.core import SyncCore
from sync_env.observation import build_observations

ALL_BROADCAST = {"position": "all"}


def build(name: str, scenario: sync_env.Scenario) -> agents.Controller:
    specs = sync_env.describe_agents(scenario)
    return {
        "backstepping": lambda: BacksteppingController(specs),
        "backstepping-paper": lambda: BacksteppingController(specs, variant="paper"),
        "rbf": lambda: RBFAdaptiveController(specs),
        "rbf-paper": lambda: RBFAdaptiveController(specs, preset="paper", variant="paper"),
        "pd": lambda: PDController(specs),
        "pid": lambda: agents.make_controller("pid", specs),
        "computed-torque": lambda: agents.make_controller("computed-torque", specs),
    }[name]()


def observe(
    scenario: sync_env.Scenario, q: np.ndarray, qd: np.ndarray, leader_shift: float = 0.0
) -> np.ndarray:
    """float64 observations (1, m, dim) of the state (q, q̇) at t = 0.7 s, built by the
    env's own observation function; ``leader_shift`` (rad) moves only the leader's position."""
    core = SyncCore(scenario, num_envs=1, obs_dtype=np.float64)
    core.reset(q=q, qd=qd)
    q0, qd0, qdd0 = scenario.leader.evaluate(np.array([0.7]))
    mask = core.nbr_mask[None, :, :, None]
    out = np.zeros((1, core.m, core.layout.dim))
    return build_observations(
        core.layout,
        core.q,
        core.qd,
        core.q[:, core.nbr_index] * mask,
        core.qd[:, core.nbr_index] * mask,
        (q0 + leader_shift, qd0, qdd0),
        core.leader_mask,
        core.pinning,
        core.nbr_weight,
        core.nbr_mask,
        out=out,
    )


# ----------------------------------------------------------------------------- locality

LOCALITY_CASES = [
    ("backstepping", {}),
    ("backstepping-paper", {"broadcast": ALL_BROADCAST}),
    ("rbf", {}),
    ("rbf-paper", {"broadcast": ALL_BROADCAST}),
    ("pd", {}),
    ("pid", {}),
    ("computed-torque", {}),
]


@pytest.mark.parametrize("graph_name", ["paper", "ring5"])
@pytest.mark.parametrize(("name", "overrides"), LOCALITY_CASES)
def test_action_depends_only_on_own_observation(name, overrides, graph_name, rng):
    """Perturb everything outside follower i's observation: the states of its
    non-neighbours and, if it is unpinned, the leader's position. Its torque must not
    change, bit for bit, even for stateful laws mid-run."""
    g = graph.paper_graph() if graph_name == "paper" else graph.ring(5, pinned=[0], weight=0.6, gain=0.5)
    sc = sync_env.make_scenario("paper", graph=g, initial={"q": np.zeros(2)}, **overrides)
    m, n = sc.num_followers, sc.n_dof
    ctl = build(name, sc)
    q, qd = rng.uniform(-0.6, 0.6, (m, n)), rng.uniform(-1, 1, (m, n))
    for _ in range(3):  # give stateful laws (weights, hold memory) a non-trivial state
        ctl(observe(sc, q + 0.01 * rng.standard_normal((m, n)), qd))
    base_obs = observe(sc, q, qd)
    base = copy.deepcopy(ctl)(base_obs)
    checked = 0
    for i in range(m):
        outside = [j for j in range(m) if j != i and j not in g.neighbours[i]]
        q2, qd2 = q.copy(), qd.copy()
        q2[outside] += rng.uniform(0.2, 0.5, (len(outside), n))
        qd2[outside] -= rng.uniform(0.2, 0.5, (len(outside), n))
        variants = [observe(sc, q2, qd2)] if outside else []
        if g.pinning[i] == 0 and sc.broadcast.position == "pinned":
            moved = observe(sc, q, qd, leader_shift=0.3)  # only the leader's position moves
            assert not np.array_equal(moved, base_obs), "the shifted leader must change someone's observation"
            variants.append(moved)
        for obs in variants:
            assert np.array_equal(obs[0, i], base_obs[0, i]), (
                "perturbation leaked into agent i's own observation"
            )
            assert not np.array_equal(obs, base_obs)
            tau = copy.deepcopy(ctl)(obs)
            np.testing.assert_array_equal(tau[0, i], base[0, i])
            checked += 1
        # and garbage in every other agent's row changes nothing for agent i
        junk = base_obs.copy()
        others = [j for j in range(m) if j != i]
        junk[0, others] = rng.uniform(-5, 5, junk[0, others].shape)
        np.testing.assert_array_equal(copy.deepcopy(ctl)(junk)[0, i], base[0, i])
    assert checked >= 1


# ----------------------------------------------------------------------------- interface


def test_batched_call_matches_per_env_and_dict_call(rng):
    """One batched call over B envs equals B single-env calls and the PettingZoo dict call."""
    sc = sync_env.make_scenario("paper")
    states = [(rng.uniform(-0.5, 0.5, (3, 2)), rng.uniform(-1, 1, (3, 2))) for _ in range(4)]
    obs = np.concatenate([observe(sc, q, qd) for q, qd in states])
    for name in ("backstepping", "rbf", "pd"):
        batched = build(name, sc)(obs)
        for b in range(4):
            single = build(name, sc)
            np.testing.assert_allclose(single(obs[b : b + 1])[0], batched[b], rtol=1e-12, atol=1e-9)
            as_dict = build(name, sc).act({f"follower_{i + 1}": obs[b, i] for i in range(3)})
            np.testing.assert_allclose(np.stack(list(as_dict.values())), batched[b], rtol=1e-12, atol=1e-9)


def test_act_drives_the_parallel_env():
    env = sync_env.parallel_env("paper", obs_dtype="float64")
    policy = BacksteppingController(env.agent_specs)
    obs, _ = env.reset(seed=0)
    for _ in range(200):
        obs, *_ = env.step(policy.act(obs))
    err = max(np.abs(env.core.q[0, i] - env.core.leader()[0][0]).max() for i in range(3))
    assert err < 0.2  # from 0.35 rad at t = 0: the law is acting, through the dict API
    env.close()


def test_bad_input_gets_clear_errors():
    specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    ctl = BacksteppingController(specs)
    dim = specs[0].layout.dim
    with pytest.raises(ValueError, match=f"num_envs, 3, {dim}"):
        ctl(np.zeros((3, dim)))
    with pytest.raises(ValueError, match="missing \\['follower_3'\\]"):
        ctl.act({"follower_1": np.zeros(dim), "follower_2": np.zeros(dim)})
    with pytest.raises(ValueError, match="one value per follower"):
        BacksteppingController(specs, k=[1.0, 2.0])
    with pytest.raises(ValueError, match="> 0"):
        BacksteppingController(specs, p=0.0)
    with pytest.raises(TypeError, match="AgentSpec"):
        BacksteppingController([object()])
    with pytest.raises(ValueError, match="unknown controller"):
        agents.make_controller("lqr", specs)
    ctl(np.zeros((2, 3, dim)))
    with pytest.raises(ValueError, match="reset\\(num_envs=5\\)"):
        ctl(np.zeros((5, 3, dim)))


@pytest.mark.parametrize("name", ["backstepping-paper", "rbf-paper"])
def test_paper_variants_refuse_without_q0_everywhere(name):
    """Follower 3 (b3 = 0) does not receive q0 in the paper's graph; eq. 9 / eq. 31 need it."""
    specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    with pytest.raises(ValueError, match=r"follower_3.*broadcast=\{'position': 'all'\}"):
        agents.make_controller(name, specs)


def test_neighbour_law_needs_leader_velocity_and_acceleration():
    sc = sync_env.make_scenario("paper", broadcast={"acceleration": False})
    with pytest.raises(ValueError, match=r"acceleration q̈0.*broadcast=\{'acceleration': True\}"):
        BacksteppingController(sync_env.describe_agents(sc))
