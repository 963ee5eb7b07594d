"""The lean ParallelEnv step (issue 13 part 5): what it returns is the env's own, never
written again; the fast action path and the checked path agree bit for bit; the core's
``step_checked`` is ``step`` without the check; the info keys stay those of INFO_KEYS."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sync_env
from sync_env.core import SyncCore
from sync_env.fronts.parallel_env import INFO_KEYS
from sync_env.reward import REWARD_INFO_KEYS
from sync_env.scenario import make_scenario

BACKENDS = ["numba", "numpy"]


def _backend(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from sync_env import kernels

    if backend == "numpy":
        monkeypatch.setenv(kernels.DISABLE_ENV, "1")
    elif kernels.jit_unavailable_reason() is not None:
        pytest.skip("numba is not available")


def _snapshot(out: tuple) -> list:
    """Deep copies of every array in a step's (obs, rewards, term, trunc, infos)."""
    return [
        {
            a: ({k: np.copy(v) for k, v in x.items()} if isinstance(x, dict) else np.copy(x))
            for a, x in d.items()
        }
        for d in out
    ]


def _assert_same(now: list, then: list) -> None:
    for d_now, d_then in zip(now, then, strict=True):
        assert d_now.keys() == d_then.keys()
        for a in d_now:
            x, y = d_now[a], d_then[a]
            if isinstance(x, dict):
                assert x.keys() == y.keys()
                for k in x:
                    np.testing.assert_array_equal(x[k], y[k], err_msg=f"{a} {k}")
            else:
                np.testing.assert_array_equal(x, y, err_msg=a)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("preset", ["paper", "rl"])
def test_returned_values_are_not_written_by_later_steps(
    preset: str, backend: str, monkeypatch: pytest.MonkeyPatch, rng: np.random.Generator
) -> None:
    """An observation (and reward, info torque) returned at step t is unchanged after
    step t + 1 and after a reset; also with no torque limit, where the applied torque
    is the action itself on the numpy path."""
    _backend(backend, monkeypatch)
    for overrides in ({}, {"torque_limit": None, "reward": {"effort_scale": 50.0}}):
        env = sync_env.parallel_env(preset, **overrides)
        obs0, infos0 = env.reset(seed=1)
        kept0 = _snapshot((obs0, infos0))
        outs = []
        for _ in range(3):
            actions = {a: rng.uniform(-5, 5, 2) for a in env.agents}
            out = env.step(actions)
            outs.append((out, _snapshot(out)))
            for a in actions:  # the caller reusing its action arrays changes nothing returned
                actions[a][:] = 1e3
        env.reset(seed=2)
        env.step({a: np.ones(2) for a in env.agents})
        _assert_same(_snapshot((obs0, infos0)), kept0)
        for out, kept in outs:
            _assert_same(_snapshot(out), kept)
        # and no two agents share an observation array
        ids = {id(v) for v in outs[-1][0][0].values()}
        assert len(ids) == len(env.possible_agents)


@pytest.mark.parametrize("backend", BACKENDS)
def test_infos_keep_their_keys_types_and_flags(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    _backend(backend, monkeypatch)
    assert INFO_KEYS == ("t", "torque", "torque_clipped", *REWARD_INFO_KEYS, "diverged", "obs_clipped")
    env = sync_env.parallel_env("paper", torque_limit=50.0)
    _, infos = env.reset(seed=0)
    for info in infos.values():
        assert tuple(info) == INFO_KEYS
        assert info["torque_clipped"] is False and info["diverged"] is False
    actions = {a: np.zeros(2) for a in env.agents}
    actions["follower_2"] = np.array([80.0, -1.0])  # over the limit in one joint
    _, rewards, term, trunc, infos = env.step(actions)
    for a, info in infos.items():
        assert tuple(info) == INFO_KEYS
        assert type(info["t"]) is float and info["t"] == pytest.approx(env.scenario.dt)
        assert type(info["torque_clipped"]) is bool and info["torque_clipped"] == (a == "follower_2")
        assert type(info["diverged"]) is bool and type(info["obs_clipped"]) is bool
        terms = [info[k] for k in REWARD_INFO_KEYS]
        assert all(type(x) is float for x in terms) and type(rewards[a]) is float
        assert sum(terms[1:], terms[0]) == rewards[a]  # in REWARD_TERMS order, exactly
    np.testing.assert_array_equal(infos["follower_2"]["torque"], [50.0, -1.0])
    assert term == dict.fromkeys(env.agents, False) and trunc == dict.fromkeys(env.agents, False)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_fast_and_the_checked_action_paths_agree(backend: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Arrays of the right dtype and shape take the fast path; lists, ints and
    float32 go through the agent-by-agent checks; the steps are bit-identical."""
    _backend(backend, monkeypatch)
    fast, checked = sync_env.parallel_env("rl"), sync_env.parallel_env("rl")
    fast.reset(seed=3)
    checked.reset(seed=3)
    torques = np.random.default_rng(0).uniform(-20, 20, (5, 3, 2))
    for tau in torques:
        a = fast.step({f"follower_{i + 1}": tau[i].copy() for i in range(3)})
        b = checked.step({f"follower_{i + 1}": tau[i].tolist() for i in range(3)})
        _assert_same(_snapshot(a), _snapshot(b))


def test_bad_actions_still_raise_before_touching_the_state() -> None:
    env = sync_env.parallel_env("paper")
    env.reset(seed=0)
    q = env.core.q.copy()
    good = {a: np.zeros(2) for a in env.agents}
    cases = [
        ({**good, "follower_1": np.array([np.nan, 0.0])}, ValueError, "not finite"),
        ({**good, "follower_1": np.array([np.inf, -np.inf])}, ValueError, "not finite"),
        ({**good, "follower_1": np.zeros(3)}, ValueError, r"shape \(2,\)"),
        ({**good, "follower_1": np.array([True, False])}, TypeError, "real numbers"),
        ({k: v for k, v in good.items() if k != "follower_3"}, ValueError, "missing"),
        ({**good, "leader": np.zeros(2)}, ValueError, "unknown"),
    ]
    for actions, error, message in cases:
        with pytest.raises(error, match=message):
            env.step(actions)
        np.testing.assert_array_equal(env.core.q, q)
        assert env.core.steps[0] == 0


def test_huge_finite_torques_are_accepted_and_clipped() -> None:
    env = sync_env.parallel_env("paper", torque_limit=10.0)
    env.reset(seed=0)
    actions = {a: np.array([1.5e308, -1.5e308]) for a in env.agents}
    *_, infos = env.step(actions)
    for info in infos.values():
        np.testing.assert_array_equal(info["torque"], [10.0, -10.0])
        assert info["torque_clipped"] is True


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["paper", "rl"]), st.sampled_from([1, 3]))
def test_step_checked_is_step_without_the_check(seed: int, preset: str, num_envs: int) -> None:
    scenario = make_scenario(preset)
    a, b = SyncCore(scenario, num_envs), SyncCore(scenario, num_envs)
    a.reset(seed=seed)
    b.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        tau = rng.uniform(-30, 30, (num_envs, a.m, a.n))
        ra, rb = a.step(tau), b.step_checked(tau)
        for field in ("obs", "reward", "terminated", "truncated", "torque", "clipped", "obs_clipped"):
            np.testing.assert_array_equal(getattr(ra, field), getattr(rb, field), err_msg=field)
        for k in ra.reward_terms:
            np.testing.assert_array_equal(ra.reward_terms[k], rb.reward_terms[k])
    np.testing.assert_array_equal(a.q, b.q)


def test_the_leader_past_its_table_is_evaluated() -> None:
    """Past the leader table's last row the core evaluates the trajectory; the two agree."""
    core = SyncCore(make_scenario("paper", horizon=0.01), num_envs=2)
    core.reset(seed=0)
    table = core.tables.leader_table
    assert table is not None
    core.steps[:] = [table.shape[0] - 1, table.shape[0] + 5]
    core.t = core.steps * core.scenario.dt
    got = core.leader()
    want = core.scenario.leader.evaluate(core.t)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-12)
