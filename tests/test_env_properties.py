"""Behavioural properties of the ParallelEnv: multi-step determinism, observations in
their space, torque clipping, rejection of bad actions without side effects, reward
terms, and divergence handling."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import rollout
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import sync_env
from sync_env import SyncParallelEnv
from sync_env.reward import REWARD_INFO_KEYS, REWARD_TERMS

AGENTS = ["follower_1", "follower_2", "follower_3"]
RL_LIMIT = 50.0  # N·m, the "rl" preset's torque limit


def _terms(info: dict) -> dict[str, float]:
    """The reward terms of an agent's info, by term name, in the order they are summed."""
    return {term: info[key] for term, key in zip(REWARD_TERMS, REWARD_INFO_KEYS, strict=True)}


def as_actions(tau: np.ndarray) -> dict[str, np.ndarray]:
    """(m, n) torques -> the agent dict."""
    return {a: tau[i] for i, a in enumerate(AGENTS)}


def assert_same_step(a: tuple, b: tuple) -> None:
    """Two step() returns are identical: obs bit for bit, rewards, flags and infos exactly."""
    obs_a, rew_a, term_a, trunc_a, info_a = a
    obs_b, rew_b, term_b, trunc_b, info_b = b
    for agent in obs_a:
        np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
        assert obs_a[agent].dtype == obs_b[agent].dtype
    assert rew_a == rew_b and term_a == term_b and trunc_a == trunc_b
    assert info_a.keys() == info_b.keys()
    for agent in info_a:
        assert info_a[agent].keys() == info_b[agent].keys()
        for key, value in info_a[agent].items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(value, info_b[agent][key])
            else:
                assert value == info_b[agent][key], key


def env_state(env: SyncParallelEnv) -> tuple:
    core = env.core
    return core.q.copy(), core.qd.copy(), core.t.copy(), core.steps.copy(), list(env.agents)


def assert_state_unchanged(before: tuple, env: SyncParallelEnv) -> None:
    after = env_state(env)
    for x, y in zip(before[:4], after[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    assert before[4] == after[4]


# ----------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("preset", ["paper", "rl"])
def test_same_seed_same_300_steps(preset: str) -> None:
    """PettingZoo's seed test compares one step; this compares 300, obs, rewards and infos."""
    envs = [sync_env.parallel_env(preset) for _ in range(2)]
    limit = envs[0].scenario.torque_limit
    # small torques on "paper" (its 5000 N·m bound would diverge at once), beyond the bound
    # sometimes on "rl" so that clipping is part of what must be reproduced
    scale = 30.0 if preset == "paper" else 1.2 * limit
    torques = np.random.default_rng(7).uniform(-scale, scale, (300, 3, 2)).astype(np.float32)
    first = [env.reset(seed=11) for env in envs]
    for agent in AGENTS:
        np.testing.assert_array_equal(first[0][0][agent], first[1][0][agent])
    for agent in AGENTS:
        a, b = first[0][1][agent], first[1][1][agent]
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    clipped = 0
    for k in range(300):
        steps = [env.step(as_actions(torques[k])) for env in envs]
        assert_same_step(*steps)
        clipped += sum(info["torque_clipped"] for info in steps[0][4].values())
        assert not any(steps[0][2].values())  # no divergence: the whole run was compared
    assert (clipped > 0) == (preset == "rl")
    # reset with the same seed again on one env: the same trajectory from the start
    replay = envs[0].reset(seed=11)
    for agent in AGENTS:
        np.testing.assert_array_equal(replay[0][agent], first[0][0][agent])


def test_different_seeds_give_different_starts_on_rl() -> None:
    env = sync_env.parallel_env("rl")
    starts = [env.reset(seed=s)[0]["follower_1"] for s in (0, 1, 2)]
    assert not np.array_equal(starts[0], starts[1]) and not np.array_equal(starts[1], starts[2])
    q = []
    for s in (0, 1):
        env.reset(seed=s)
        q.append(env.core.q.copy())
    assert np.all(q[0] != q[1])  # every joint of every follower differs
    spread = env.scenario.initial.q_spread
    assert np.abs(q[0]).max() <= spread
    # an unseeded reset continues the seeded generator: reproducible, and a new start
    a = sync_env.parallel_env("rl")
    b = sync_env.parallel_env("rl")
    a.reset(seed=5)
    b.reset(seed=5)
    first = a.core.q.copy()
    a.reset()
    b.reset()
    np.testing.assert_array_equal(a.core.q, b.core.q)
    assert not np.array_equal(a.core.q, first)


def test_paper_start_is_fixed_whatever_the_seed() -> None:
    env = sync_env.parallel_env("paper")
    obs = [env.reset(seed=s)[0] for s in (0, 1)]
    for agent in AGENTS:
        np.testing.assert_array_equal(obs[0][agent], obs[1][agent])
    np.testing.assert_allclose(np.rad2deg(env.core.q[0]), [[20, 20], [10, 10], [-10, -10]])
    np.testing.assert_array_equal(env.core.qd, 0.0)


# ----------------------------------------------------------------------------- observation space

in_range = hnp.arrays(np.float32, (4, 3, 2), elements=st.floats(-RL_LIMIT, RL_LIMIT, width=32))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), torques=in_range, dtype=st.sampled_from(["float32", "float64"]))
def test_observations_in_space_and_finite(seed: int, torques: np.ndarray, dtype: str) -> None:
    env = sync_env.parallel_env("rl", obs_dtype=dtype)
    obs, _ = env.reset(seed=seed)
    for tau in [None, *torques]:
        if tau is not None:
            obs, rewards, *_ = env.step(as_actions(tau))
            assert all(np.isfinite(r) for r in rewards.values())
        for agent in AGENTS:
            assert obs[agent].dtype == np.dtype(dtype)
            assert np.all(np.isfinite(obs[agent]))
            assert env.observation_space(agent).contains(obs[agent])


@settings(max_examples=15, deadline=None)
@given(
    fraction=st.floats(0.0, 1.0), sign=hnp.arrays(np.float32, (3, 2), elements=st.sampled_from([-1.0, 1.0]))
)
def test_observations_in_space_even_at_full_paper_torque(fraction: float, sign: np.ndarray) -> None:
    """±5000 N·m throws the arms past the speed bound within steps: the terminal
    observation is sanitised into the space."""
    env = sync_env.parallel_env("paper")
    env.reset()
    tau = (sign * fraction * 5000.0).astype(np.float32)
    for obs, rewards, term, _, infos in rollout(env, 200, tau):
        for agent in AGENTS:
            assert env.observation_space(agent).contains(obs[agent])
            assert np.isfinite(rewards[agent])
        if not env.agents:
            assert all(term.values()) and infos["follower_1"]["diverged"]
            break


# ----------------------------------------------------------------------------- clipping

any_torque = hnp.arrays(np.float32, (3, 2), elements=st.floats(-1e6, 1e6, width=32))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 1000), tau=any_torque, beyond=st.booleans())
def test_out_of_range_action_is_exactly_the_bound(seed: int, tau: np.ndarray, beyond: bool) -> None:
    if beyond:  # make sure at least one torque is outside the box
        tau = tau.copy()
        tau[seed % 3, seed % 2] = np.float32(np.copysign(RL_LIMIT * 3, tau[seed % 3, seed % 2] or 1.0))
    raw, clipped = sync_env.parallel_env("rl"), sync_env.parallel_env("rl")
    raw.reset(seed=seed)
    clipped.reset(seed=seed)
    bounded = np.clip(tau, -RL_LIMIT, RL_LIMIT)
    obs_r, rew_r, term_r, trunc_r, info_r = raw.step(as_actions(tau))
    obs_c, rew_c, term_c, trunc_c, info_c = clipped.step(as_actions(bounded))
    for i, agent in enumerate(AGENTS):
        np.testing.assert_array_equal(obs_r[agent], obs_c[agent])
        assert rew_r[agent] == rew_c[agent]
        assert _terms(info_r[agent]) == _terms(info_c[agent])
        np.testing.assert_array_equal(info_r[agent]["torque"], bounded[i])
        np.testing.assert_array_equal(info_c[agent]["torque"], bounded[i])
        assert info_r[agent]["torque_clipped"] == bool(np.any(np.abs(tau[i]) > RL_LIMIT))
        assert info_c[agent]["torque_clipped"] is False
    assert term_r == term_c and trunc_r == trunc_c
    np.testing.assert_array_equal(raw.core.q, clipped.core.q)
    if beyond:
        assert any(info_r[a]["torque_clipped"] for a in AGENTS)


# ----------------------------------------------------------------------------- bad actions

BAD_ACTIONS = [
    (np.array([np.nan, 0.0]), ValueError, r"action of follower_\d is not finite at \(joints\) = \(0,\)"),
    (np.array([0.0, np.inf]), ValueError, r"action of follower_\d is not finite"),
    (np.array([-np.inf, 1.0]), ValueError, r"action of follower_\d is not finite"),
    (np.zeros(3), ValueError, r"action of follower_\d must have shape \(2,\) \(joints\), got \(3,\)"),
    (np.zeros((1, 2)), ValueError, r"must have shape \(2,\) .*got \(1, 2\)"),
    (np.float32(1.0), ValueError, r"must have shape \(2,\) .*got \(\)"),
    ("torque", TypeError, r"action of follower_\d must be real numbers in N·m, got dtype <U6"),
    (None, TypeError, r"action of follower_\d must be real numbers in N·m, got dtype object"),
    (np.array([True, False]), TypeError, r"must be real numbers .*got dtype bool"),
]


@settings(max_examples=30, deadline=None)
@given(
    warmup=st.integers(0, 5),
    agent=st.sampled_from(AGENTS),
    bad=st.sampled_from(BAD_ACTIONS),
    seed=st.integers(0, 100),
)
def test_bad_action_raises_and_leaves_state_untouched(warmup: int, agent: str, bad: tuple, seed: int) -> None:
    value, error, match = bad
    env, twin = sync_env.parallel_env("rl"), sync_env.parallel_env("rl")
    rng = np.random.default_rng(seed)
    for e in (env, twin):
        e.reset(seed=seed)
    for _ in range(warmup):
        tau = rng.uniform(-RL_LIMIT, RL_LIMIT, (3, 2)).astype(np.float32)
        env.step(as_actions(tau))
        twin.step(as_actions(tau))
    before = env_state(env)
    actions = as_actions(np.zeros((3, 2), np.float32))
    actions[agent] = value
    with pytest.raises(error, match=match):
        env.step(actions)
    assert_state_unchanged(before, env)
    # and the env carries on exactly as one that never saw the bad action
    tau = rng.uniform(-RL_LIMIT, RL_LIMIT, (3, 2)).astype(np.float32)
    assert_same_step(env.step(as_actions(tau)), twin.step(as_actions(tau)))


@pytest.mark.parametrize(
    ("actions", "error", "match"),
    [
        ({"follower_1": np.zeros(2), "follower_2": np.zeros(2)}, ValueError, r"missing \['follower_3'\]"),
        (
            {**{a: np.zeros(2) for a in AGENTS}, "follower_9": np.zeros(2)},
            ValueError,
            r"unknown \['follower_9'\]",
        ),
        ([np.zeros(2)] * 3, TypeError, r"actions must be a dict agent -> torque array, got list"),
    ],
)
def test_bad_action_dict_raises_and_leaves_state_untouched(actions, error: type, match: str) -> None:
    env = sync_env.parallel_env("paper")
    env.reset()
    env.step(as_actions(np.ones((3, 2))))
    before = env_state(env)
    with pytest.raises(error, match=match):
        env.step(actions)
    assert_state_unchanged(before, env)


def test_core_rejects_bad_torque_batches_before_touching_state() -> None:
    core = sync_env.SyncCore(sync_env.make_scenario("rl"), num_envs=2)
    core.reset(seed=0)
    q, qd, t = core.q.copy(), core.qd.copy(), core.t.copy()
    bad = np.zeros((2, 3, 2))
    bad[1, 2, 0] = np.nan
    with pytest.raises(
        ValueError, match=r"torque batch is not finite at \(envs, followers, joints\) = \(1, 2, 0\)"
    ):
        core.step(bad)
    with pytest.raises(ValueError, match=r"torque batch must have shape \(2, 3, 2\) .*got \(3, 2\)"):
        core.step(np.zeros((3, 2)))
    with pytest.raises(TypeError, match="torque batch must be real numbers in N·m"):
        core.step(np.zeros((2, 3, 2), complex))
    np.testing.assert_array_equal(core.q, q)
    np.testing.assert_array_equal(core.qd, qd)
    np.testing.assert_array_equal(core.t, t)


# ----------------------------------------------------------------------------- rewards


def _log_cost(x: float, w) -> float:
    """The log shape's c(x), written out independently of sync_env.reward."""
    return min(1.0, np.log(1 + (x / w.error_floor) ** 2) / np.log(1 + (w.error_ceiling / w.error_floor) ** 2))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), torques=in_range)
def test_reward_terms_sum_exactly_to_the_reward(seed: int, torques: np.ndarray) -> None:
    env = sync_env.parallel_env("rl")
    env.reset(seed=seed)
    w = env.scenario.reward
    A = env.scenario.graph.adjacency
    total_weight = w.tracking + w.sync + w.effort
    model, params = env.scenario.model, env.core.plant_params
    for tau in torques:
        q_before = env.core.q[0].copy()
        _, rewards, _, _, infos = env.step(as_actions(tau))
        q, q0 = env.core.q[0], env.core.leader()[0][0]
        for i, agent in enumerate(AGENTS):
            terms = _terms(infos[agent])
            assert set(REWARD_INFO_KEYS) <= set(infos[agent])  # flat keys, no nested dict
            assert sum(terms.values()) == rewards[agent]  # exactly, in the documented order
            assert all(v <= 0 for v in terms.values()) and -1.0 <= rewards[agent] <= 0.0
            # each term against its definition, from the true state
            track = np.linalg.norm(q[i] - q0)
            dist = np.sqrt(sum(A[i, j] * np.sum((q[i] - q[j]) ** 2) for j in range(3)) / A[i].sum())
            excess = tau[i].astype(float) - model.gravity(q_before[i], params[i])
            effort = min(1.0, np.sum(excess**2) / (2 * RL_LIMIT**2))
            assert terms["tracking"] == pytest.approx(
                -w.tracking / total_weight * _log_cost(track, w), rel=1e-12
            )
            assert terms["sync"] == pytest.approx(-w.sync / total_weight * _log_cost(dist, w), rel=1e-12)
            assert terms["effort"] == pytest.approx(-w.effort / total_weight * effort, rel=1e-12)
            assert terms["divergence"] == 0.0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), torques=in_range)
def test_quadratic_reward_is_round_ones_formula(seed: int, torques: np.ndarray) -> None:
    env = sync_env.parallel_env("rl", reward={"shape": "quadratic", "effort": 1e-4})
    env.reset(seed=seed)
    w = env.scenario.reward
    A = env.scenario.graph.adjacency
    for tau in torques:
        _, rewards, _, _, infos = env.step(as_actions(tau))
        q, q0 = env.core.q[0], env.core.leader()[0][0]
        for i, agent in enumerate(AGENTS):
            terms = _terms(infos[agent])
            assert sum(terms.values()) == rewards[agent]
            sync = sum(A[i, j] * np.sum((q[i] - q[j]) ** 2) for j in range(3))
            applied = np.clip(tau[i].astype(float), -RL_LIMIT, RL_LIMIT)
            assert terms["tracking"] == pytest.approx(-w.tracking * np.sum((q[i] - q0) ** 2), rel=1e-12)
            assert terms["sync"] == pytest.approx(-w.sync * sync, rel=1e-12)
            assert terms["effort"] == pytest.approx(-w.effort * np.sum(applied**2), rel=1e-12)


def test_holding_an_arm_up_costs_no_effort() -> None:
    """τ = g(q) exactly (the static load) is charged nothing; any other torque is."""
    env = sync_env.parallel_env("rl", obs_dtype="float64")
    env.reset(seed=0)
    g = env.scenario.model.gravity(env.core.q[0], env.core.plant_params)
    _, _, _, _, infos = env.step(as_actions(g))
    assert all(infos[a]["reward_effort"] == 0.0 for a in AGENTS)
    env.reset(seed=0)
    _, _, _, _, infos = env.step(as_actions(g + 1.0))
    assert all(infos[a]["reward_effort"] < 0.0 for a in AGENTS)


def test_effort_is_charged_on_the_applied_torque() -> None:
    """A command beyond the limit costs what the clipped torque costs, at most the full
    effort weight."""
    w = sync_env.make_scenario("rl").reward
    results = []
    for command in (1e4, RL_LIMIT):
        env = sync_env.parallel_env("rl")
        env.reset(seed=0)
        results.append(env.step(as_actions(np.full((3, 2), command, np.float32)))[4])
    for agent in AGENTS:
        effort = results[0][agent]["reward_effort"]
        assert effort == results[1][agent]["reward_effort"]
        assert -w.effort / (w.tracking + w.sync + w.effort) <= effort < 0


# ----------------------------------------------------------------------------- divergence


@pytest.mark.parametrize(
    "poke",
    [
        pytest.param(lambda core: core.qd.__setitem__((0, 1, 0), 1e3), id="speed_1e3"),
        pytest.param(lambda core: core.qd.__setitem__(slice(None), 1e200), id="speed_1e200_overflows"),
        pytest.param(lambda core: core.q.__setitem__((0, 2, 1), np.nan), id="nan_angle"),
        pytest.param(lambda core: core.qd.__setitem__((0, 0, 0), -np.inf), id="inf_speed"),
    ],
)
@pytest.mark.parametrize("preset", ["paper", "rl"])
def test_divergence_terminates_cleanly(preset: str, poke) -> None:
    env = sync_env.parallel_env(preset)
    env.reset(seed=0)
    env.step(as_actions(np.zeros((3, 2), np.float32)))
    poke(env.core)
    obs, rewards, term, trunc, infos = env.step(as_actions(np.zeros((3, 2), np.float32)))
    assert all(term.values()) and not any(trunc.values())
    assert env.agents == []
    for agent in AGENTS:
        assert infos[agent]["diverged"] is True and infos[agent]["obs_clipped"] is True
        assert np.all(np.isfinite(obs[agent])) and env.observation_space(agent).contains(obs[agent])
        assert np.isfinite(rewards[agent]) and np.isfinite(sum(_terms(infos[agent]).values()))
        # the divergence charge: one worst step more than the worst continuation
        steps_left = env.scenario.max_steps - 1
        charge = -(max(steps_left, 1 / (1 - env.scenario.reward.discount)) + 1)
        assert infos[agent]["reward_divergence"] == pytest.approx(charge, rel=1e-12)
    assert np.all(np.isfinite(env.state()))
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(as_actions(np.zeros((3, 2), np.float32)))
    obs, _ = env.reset(seed=0)  # a fresh episode after a divergence is a normal episode
    assert env.agents == AGENTS
    _, _, term, _, infos = env.step(as_actions(np.zeros((3, 2), np.float32)))
    assert not any(term.values()) and infos["follower_1"]["diverged"] is False


def test_speed_bound_is_the_termination_threshold() -> None:
    env = sync_env.parallel_env("rl", speed_bound=5.0)
    env.reset(options={"q": np.zeros((3, 2)), "qd": np.zeros((3, 2))})
    results = list(rollout(env, 100, np.full((3, 2), RL_LIMIT, np.float32)))
    _, _, term, _, infos = results[-1]
    steps = len(results)
    assert not env.agents and all(term.values()) and infos["follower_1"]["diverged"]
    assert np.abs(env.core.qd).max() <= 5.0  # sanitised to the bound
    assert 1 < steps < 100


def test_reset_options_set_the_state_and_are_validated() -> None:
    env = sync_env.parallel_env("rl")
    q, qd = np.full((3, 2), 0.25), np.full((3, 2), -0.5)
    obs, _ = env.reset(seed=0, options={"q": q, "qd": qd})
    np.testing.assert_array_equal(env.core.q[0], q)
    np.testing.assert_array_equal(env.layout.get(obs["follower_2"], "own_qd"), qd[1])
    with pytest.raises(
        ValueError, match=r"initial qd reaches \|qd\| = 1000 rad/s, beyond the bound 50 rad/s"
    ):
        env.reset(options={"qd": np.full((3, 2), 1e3)})
    with pytest.raises(ValueError, match=r"initial q must have shape \(3, 2\) \(followers, joints\)"):
        env.reset(options={"q": np.zeros((2, 2))})
    with pytest.raises(ValueError, match=r"initial qd is not finite at \(followers, joints\)"):
        env.reset(options={"qd": np.full((3, 2), np.nan)})
    _, infos = env.reset(options={"q": q, "colour": "red"})  # flagged: PettingZoo's API test passes options
    assert infos["follower_1"]["ignored_options"] == ["colour"]


@pytest.mark.parametrize(
    "bad",
    [
        pytest.param(np.array([True, False]), id="bool"),
        pytest.param(np.array([1 + 2j, 0j]), id="complex"),
        pytest.param(np.array(["1.5", "0"]), id="strings"),
        pytest.param([True, 1.0], id="bool_in_a_list"),
    ],
)
def test_non_real_actions_are_refused_not_reinterpreted(bad) -> None:  # type: ignore[no-untyped-def]
    """numpy would read True as 1 N·m and "1.5" as 1.5 N·m; the env refuses them and
    leaves the state untouched."""
    env = sync_env.parallel_env("rl")
    env.reset(seed=0)
    q = env.core.q.copy()
    actions = {a: np.zeros(2, np.float32) for a in AGENTS}
    actions["follower_2"] = bad
    with pytest.raises(TypeError, match="follower_2 must be"):
        env.step(actions)
    np.testing.assert_array_equal(env.core.q, q)


@pytest.mark.parametrize("preset", ["paper", "rl"])
def test_reset_and_step_infos_have_the_same_flat_keys_and_types(preset: str) -> None:
    """Clients that tensorise infos (TorchRL, BenchMARL) need the same keys, each a
    number, bool or array, at reset and at every step; no nested dicts."""
    env = sync_env.parallel_env(preset)
    _, reset_infos = env.reset(seed=0)
    _, _, _, _, step_infos = env.step(as_actions(np.full((3, 2), 5.0, np.float32)))
    for agent in AGENTS:
        first, later = reset_infos[agent], step_infos[agent]
        assert list(first) == list(later)
        for key in first:
            assert type(first[key]) is type(later[key]), key
            assert isinstance(first[key], (bool, float, np.ndarray)), key
            if isinstance(first[key], np.ndarray):
                assert first[key].shape == later[key].shape and first[key].dtype == later[key].dtype
        assert first["torque"].tolist() == [0.0, 0.0] and first["reward_tracking"] == 0.0
