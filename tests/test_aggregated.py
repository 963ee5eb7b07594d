"""The aggregated neighbour observation mode (``Scenario(neighbour_obs="aggregated")``).

Everything it holds is derivable from the padded mode's observation of the same run,
so the two run side by side (same seed, same torques): the sums, degree and count
recomputed from the padded slots, the rewards, the learning features and the laws'
torques must agree, on both core backends and both law backends.
"""

from __future__ import annotations

import pickle

import gymnasium.utils.env_checker as gym_checker
import numpy as np
import pytest
from helpers import switching_three_followers
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from sync_env.agents import BacksteppingController, PDController, RBFAdaptiveController
from sync_env.agents import kernels as law_kernels
from sync_env.agents.residual import make_law

import sync_env
from sync_env import describe_agents, graph, make_scenario
from sync_env.core import SyncCore
from sync_env.fronts.single_agent import SingleAgentEnv
from sync_env.neighbour_sums import neighbour_sums
from sync_env.options import CommDelay, MeasurementNoise, PacketLoss
from sync_env.tables import NetworkTables
from sync_env.topology import TopologySchedule

BACKENDS = [
    "numpy",
    pytest.param("numba", marks=pytest.mark.skipif(not law_kernels.available(), reason="no numba")),
]

SHORT = {"horizon": 0.2}


def _pair(base: str, obs_dtype: type = np.float64, backend: str = "numpy", **overrides):  # type: ignore[no-untyped-def]
    """(padded core, aggregated core) of the same scenario."""
    padded = SyncCore(make_scenario(base, **overrides), obs_dtype=obs_dtype, backend=backend)
    agg = SyncCore(
        make_scenario(base, neighbour_obs="aggregated", **overrides), obs_dtype=obs_dtype, backend=backend
    )
    return padded, agg


def _sums_from_padded(core: SyncCore, obs: np.ndarray) -> dict[str, np.ndarray]:
    """The aggregated fields recomputed from padded observations (B, m, dim)."""
    get = core.layout.get
    w = get(obs, "nbr_weight") * get(obs, "nbr_mask")  # (B, m, K)
    return {
        "nbr_q_sum": (w[..., None] * get(obs, "nbr_q")).sum(-2),
        "nbr_qd_sum": (w[..., None] * get(obs, "nbr_qd")).sum(-2),
        "nbr_degree": w.sum(-1, keepdims=True),
        "nbr_count": (get(obs, "nbr_weight") > 0).sum(-1, keepdims=True).astype(float),
    }


def _assert_same(padded: SyncCore, agg: SyncCore, obs_p: np.ndarray, obs_a: np.ndarray) -> None:
    expected = _sums_from_padded(padded, obs_p)
    for name, value in expected.items():
        np.testing.assert_allclose(agg.layout.get(obs_a, name), value, rtol=1e-12, atol=1e-12, err_msg=name)
    for name in agg.layout.names:  # every shared field: the same numbers (features to rounding)
        if name in padded.layout.fields:
            np.testing.assert_allclose(
                agg.layout.get(obs_a, name),
                padded.layout.get(obs_p, name),
                rtol=1e-12,
                atol=1e-12,
                err_msg=name,
            )


CASES = {
    "paper": ("paper", {}),
    "rl-features": ("rl", {}),
    "star": ("rl", {"graph": graph.star(40, pinned=[0, 3])}),
    "random": ("rl", {"graph": graph.random_connected(25, seed=3, average_degree=5.0, pinned=[1])}),
    "switching": ("rl", {"topology": switching_three_followers()}),
    "quadratic": ("rl", {"graph": graph.star(6, pinned=[2]), "reward": {"shape": "quadratic"}}),
}


# ----------------------------------------------------------------------------- scenario field


def test_neighbour_obs_is_validated_with_the_two_values_named() -> None:
    with pytest.raises(ValueError, match=r"'padded' or 'aggregated', got 'sum'"):
        make_scenario("paper", neighbour_obs="sum")
    with pytest.raises(ValueError, match="'padded' or 'aggregated'"):
        make_scenario("rl", neighbour_obs=None)
    assert make_scenario("paper").neighbour_obs == "padded"
    assert make_scenario("paper", neighbour_obs="aggregated").neighbour_obs == "aggregated"


def test_the_aggregated_layout_has_a_fixed_size_whatever_the_degree() -> None:
    dims = set()
    for m in (5, 50, 300):
        tables = NetworkTables.build(make_scenario("rl", graph=graph.star(m), neighbour_obs="aggregated"))
        dims.add(tables.layout.dim)
        assert tables.nbr_index is None  # no padded slots are built
        assert tables.arcs.indices.size == 2 * (m - 1)  # the star's arcs, both directions
    n = 2
    assert dims == {5 * n + 4 + 2 * n + 2 + 11 * n}  # base, sums, degree and count, features


def test_a_star_too_big_to_pad_builds_and_steps_aggregated() -> None:
    big = {"graph": graph.star(20_000, pinned=[0]), "horizon": 0.02}
    with pytest.raises(ValueError, match="GiB"):
        SyncCore(make_scenario("rl", **big))  # 20 000 × 19 999 padded slots
    core = SyncCore(make_scenario("rl", neighbour_obs="aggregated", **big))
    core.reset(seed=0)
    res = core.step(np.zeros((1, core.m, core.n)))
    assert res.obs.shape == (1, 20_000, core.layout.dim) and np.isfinite(res.reward).all()
    assert core.layout.get(res.obs, "nbr_count")[0, 0, 0] == 19_999


def test_a_switching_star_too_big_to_pad_builds_and_steps_aggregated() -> None:
    star = graph.star(20_000, pinned=[0])
    schedule = TopologySchedule(((0.01, graph.ring(20_000, pinned=[0])),))
    sc = make_scenario("rl", graph=star, topology=schedule, neighbour_obs="aggregated", horizon=0.05)
    core = SyncCore(sc)
    count = [core.layout.get(core.reset(seed=0), "nbr_count")[0, :2, 0].tolist()]  # t = 0: the star
    count.append(core.layout.get(core.step(np.zeros((1, core.m, 2))).obs, "nbr_count")[0, :2, 0].tolist())
    assert count == [[19_999, 1], [2, 2]]  # then the ring, from 0.01 s
    assert core.tables.nbr_index is None and "_slots" not in vars(core.topology)  # never padded
    with pytest.raises(ValueError, match="GiB"):  # a channel delivers per slot: the union's are needed
        SyncCore(sc.replace(noise=MeasurementNoise(nbr_q=1e-3)))


def test_agent_specs_carry_the_arc_weights() -> None:
    sc = make_scenario("paper", neighbour_obs="aggregated")
    specs = describe_agents(sc)
    for spec in specs:
        expected = sc.graph.adjacency[spec.index]
        np.testing.assert_array_equal(spec.neighbour_weights, expected[expected > 0])


# ----------------------------------------------------------------------------- padded ≡ aggregated


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", list(CASES))
def test_aggregated_matches_padded_step_by_step(case: str, backend: str) -> None:
    base, overrides = CASES[case]
    padded, agg = _pair(base, backend=backend, **SHORT, **overrides)
    obs_p, obs_a = padded.reset(seed=4), agg.reset(seed=4)
    _assert_same(padded, agg, obs_p, obs_a)
    rng = np.random.default_rng(0)
    for _ in range(12):
        tau = rng.normal(0.0, 20.0, (1, padded.m, padded.n))
        rp, ra = padded.step(tau), agg.step(tau)
        _assert_same(padded, agg, rp.obs, ra.obs)
        for term, value in rp.reward_terms.items():  # the sync sums are the padded ones' bits
            np.testing.assert_array_equal(ra.reward_terms[term], value, err_msg=term)
        np.testing.assert_array_equal(agg.q, padded.q)


def test_the_switching_topology_changes_degree_and_count() -> None:
    _padded, agg = _pair("rl", **SHORT, topology=switching_three_followers())
    counts = []
    agg.reset(seed=0)
    for _ in range(9):
        obs = agg.step(np.zeros((1, 3, 2))).obs
        counts.append(agg.layout.get(obs, "nbr_count")[0, :, 0].tolist())
    # counts[k] is after step k + 1; the switches act from steps 3 (0.03 s) and 7 (0.07 s)
    assert counts[0] == counts[1] == [1.0, 1.0, 2.0]  # the paper graph (eq. 43)
    assert counts[2] == counts[5] == [2.0, 1.0, 1.0]  # g1: links 0-1, 0-2
    assert counts[6] == counts[8] == [0.0, 1.0, 1.0]  # g2: only link 1-2


def test_both_core_backends_give_the_same_bits() -> None:
    if not law_kernels.available():
        pytest.skip("no numba")
    for case in CASES:
        base, overrides = CASES[case]
        cores = [
            SyncCore(make_scenario(base, neighbour_obs="aggregated", **SHORT, **overrides), backend=b)
            for b in ("numpy", "numba")
        ]
        obs = [c.reset(seed=2) for c in cores]
        np.testing.assert_array_equal(obs[0], obs[1])
        for _ in range(5):
            tau = np.full((1, cores[0].m, 2), 3.0)
            res = [c.step(tau) for c in cores]
            np.testing.assert_array_equal(res[0].obs, res[1].obs, err_msg=case)
            # the log shape's libm calls differ by an ulp between numba and numpy, as padded
            np.testing.assert_array_max_ulp(res[0].reward, res[1].reward, maxulp=2)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    m=st.integers(2, 30),
    degree=st.floats(2.0, 12.0),
    seed=st.integers(0, 10_000),
    spread=st.floats(0.0, 2.0),
)
def test_sums_equal_the_padded_recomputation_on_random_graphs(
    m: int, degree: float, seed: int, spread: float
) -> None:
    g = graph.random_connected(m, seed=seed, average_degree=degree, pinned=[0], weight_range=(0.1, 2.0))
    padded, agg = _pair("rl", graph=g, initial=sync_env.options.InitialState(q_spread=spread), **SHORT)
    obs_p, obs_a = padded.reset(seed=seed), agg.reset(seed=seed)
    _assert_same(padded, agg, obs_p, obs_a)


# ----------------------------------------------------------------------------- channel


CHANNELS = {
    "noise": {"noise": MeasurementNoise(own_q=1e-3, nbr_q=1e-2, nbr_qd=1e-2)},
    "delay": {"delay": CommDelay(steps=1, max_steps=3)},
    "loss": {"loss": PacketLoss(probability=0.4)},
    "all": {
        "noise": MeasurementNoise(nbr_q=1e-3),
        "delay": CommDelay(steps=2),
        "loss": PacketLoss(probability=0.3),
        "topology": switching_three_followers(),
    },
}


@pytest.mark.parametrize("channel", list(CHANNELS))
def test_with_a_channel_the_sums_are_over_what_each_follower_received(channel: str) -> None:
    padded, agg = _pair("rl", **SHORT, **CHANNELS[channel])
    obs_p, obs_a = padded.reset(seed=7), agg.reset(seed=7)
    _assert_same(padded, agg, obs_p, obs_a)
    rng = np.random.default_rng(1)
    for _ in range(10):
        tau = rng.normal(0.0, 10.0, (1, 3, 2))
        rp, ra = padded.step(tau), agg.step(tau)
        _assert_same(padded, agg, rp.obs, ra.obs)  # the same draws, summed
        np.testing.assert_array_equal(ra.reward, rp.reward)
        if "loss" in CHANNELS[channel]:
            stale = padded.layout.get(rp.obs, "nbr_stale").sum(-1, keepdims=True)
            np.testing.assert_array_equal(agg.layout.get(ra.obs, "nbr_stale_count"), stale)
    # the received sums differ from the true ones: the channel is really in them
    true = neighbour_sums(agg.q, agg.qd, agg.arcs, agg._arcs_now()[0])[0]
    assert not np.allclose(agg.layout.get(ra.obs, "nbr_q_sum"), true, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- laws


LAWS = {
    "backstepping": lambda specs: BacksteppingController(specs),
    "pd": lambda specs: PDController(specs),
    "rbf": lambda specs: RBFAdaptiveController(specs),
}


@pytest.mark.filterwarnings("ignore:BacksteppingController.*gains are too high:UserWarning")
@pytest.mark.parametrize("law_backend", BACKENDS)
@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize("case", ["paper", "star", "switching"])  # the laws' three graph kinds
def test_the_laws_give_the_same_torques_on_both_layouts(
    law: str, case: str, law_backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    if law_backend == "numpy":
        monkeypatch.setenv("SYNC_ENV_DISABLE_JIT", "1")  # read when a law is built
    base, overrides = CASES[case]
    padded, agg = _pair(base, **SHORT, **overrides)
    laws = [LAWS[law](describe_agents(c.scenario, c.tables)) for c in (padded, agg)]
    assert laws[0].backend == laws[1].backend == law_backend
    obs = [padded.reset(seed=5), agg.reset(seed=5)]
    for _ in range(8):
        tau = [laws[0](obs[0]), laws[1](obs[1])]
        scale = 1.0 + np.abs(tau[0]).max()
        np.testing.assert_allclose(tau[1], tau[0], rtol=0, atol=1e-12 * scale)
        # step both with the padded torque, so the states stay identical
        obs = [padded.step(tau[0]).obs, agg.step(tau[0]).obs]


# ----------------------------------------------------------------------------- client checkers


def test_pettingzoo_parallel_api_test_passes_aggregated() -> None:
    parallel_api_test(sync_env.parallel_env("rl", neighbour_obs="aggregated", max_cycles=30), num_cycles=40)


def test_gymnasium_and_sb3_checkers_pass_aggregated() -> None:
    sc = make_scenario("rl", neighbour_obs="aggregated")
    law = make_law("backstepping", describe_agents(sc), scenario="rl")
    gym_checker.check_env(SingleAgentEnv(sc, follower=2, scripted=law), skip_render_check=True)
    sb3_check_env(
        SingleAgentEnv(sc, follower=0, scripted=make_law("backstepping", describe_agents(sc), scenario="rl"))
    )


def test_observations_stay_in_the_box_on_a_star() -> None:
    env = sync_env.parallel_env(
        "rl", graph=graph.star(60, pinned=[0]), neighbour_obs="aggregated", max_cycles=20
    )
    obs, _ = env.reset(seed=0)
    space = env.observation_space(env.agents[0])
    rng = np.random.default_rng(0)
    while env.agents:
        assert all(space.contains(o) for o in obs.values())
        obs, *_ = env.step({a: rng.uniform(-50, 50, 2) for a in env.agents})


def test_an_aggregated_core_pickles_and_steps_on_identically() -> None:
    core = SyncCore(make_scenario("rl", graph=graph.star(8, pinned=[0]), neighbour_obs="aggregated"))
    core.reset(seed=3)
    core.step(np.ones((1, 8, 2)))
    copy = pickle.loads(pickle.dumps(core))
    a, b = core.step(np.ones((1, 8, 2))), copy.step(np.ones((1, 8, 2)))
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.reward, b.reward)
