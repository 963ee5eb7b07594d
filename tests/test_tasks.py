"""Tasks as the extension point: a reward term written in user code (no package file
edited) shows in infos, the reward, the return and ``sync-env evaluate``'s table; the
built-in task keeps today's terms; the term registry refuses what it cannot mean."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sync_env
from sync_env import SyncVectorEnv, make_scenario
from sync_env.core import SyncCore
from sync_env.reward import REWARD_TERMS
from sync_env.tasks import ConsensusTask, RewardTerm, register_term, resolve_term

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"


def _user_module():
    """docs/examples/joint_limit_task.py, imported from its path as user code is."""
    spec = importlib.util.spec_from_file_location("joint_limit_task", EXAMPLES / "joint_limit_task.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_user_term_shows_in_infos_the_reward_and_the_return() -> None:
    user = _user_module()
    # the arms start outside the 1 rad soft limit, so the term is non-zero
    env = sync_env.parallel_env("rl", task=user.task(), initial={"q": np.full(2, 1.2), "q_spread": 0.1})
    _, infos = env.reset(seed=0)
    assert infos["follower_1"]["reward_joint_limit"] == 0.0  # reset: neutral values, same keys
    keys = [k for k in infos["follower_1"] if k.startswith("reward_")]
    assert keys == [
        "reward_tracking",
        "reward_sync",
        "reward_effort",
        "reward_joint_limit",
        "reward_divergence",
    ]
    returns = dict.fromkeys(env.possible_agents, 0.0)
    term_returns = dict.fromkeys(env.possible_agents, 0.0)
    for _ in range(50):
        _, rewards, _, _, infos = env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
        for a, info in infos.items():
            parts = [info[k] for k in keys]
            assert sum(parts[1:], parts[0]) == rewards[a]  # the terms add up exactly, in order
            returns[a] += rewards[a]
            term_returns[a] += info["reward_joint_limit"]
    assert all(v < 0 for v in term_returns.values())
    # the same episode without the term returns exactly that much more
    plain = sync_env.parallel_env("rl", initial={"q": np.full(2, 1.2), "q_spread": 0.1})
    plain.reset(seed=0)
    plain_returns = dict.fromkeys(plain.possible_agents, 0.0)
    for _ in range(50):
        _, rewards, _, _, _ = plain.step({a: np.zeros(2, dtype=np.float32) for a in plain.agents})
        for a in rewards:
            plain_returns[a] += rewards[a]
    for a in returns:
        assert returns[a] == pytest.approx(plain_returns[a] + term_returns[a], abs=1e-9)


def test_a_user_term_shows_in_evaluates_table(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    env = {**os.environ, "PYTHONPATH": f"{EXAMPLES}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, "-m", "sync_env.baselines.cli", "evaluate", "--task", "joint_limit_task:task",
           "--policy", "backstepping", "--policy", "zero=pd", "--seeds", "0", "--horizon", "0.5",
           "--no-plot", "--no-progress", "--out", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    table = (out / "table.md").read_text()
    assert "return by term" in table and "joint_limit" in table
    bad = subprocess.run([*cmd[:5], "no_such_module:task", *cmd[6:-1], str(tmp_path / "x")],
                         capture_output=True, text=True, env=env, timeout=300)  # fmt: skip
    assert bad.returncode == 2 and "cannot import 'no_such_module'" in bad.stderr


def test_the_built_in_task_keeps_todays_terms() -> None:
    core = SyncCore(make_scenario("rl"))
    assert core.reward_term_names == REWARD_TERMS
    assert isinstance(make_scenario("paper").task, ConsensusTask)
    assert make_scenario("paper").task == ConsensusTask()


def test_numpy_terms_on_the_vector_env_match_both_backends() -> None:
    user = _user_module()
    sc = make_scenario("rl", task=user.task(), initial={"q": np.full(2, 1.1), "q_spread": 0.2})
    a, b = SyncVectorEnv(sc, num_envs=4), SyncVectorEnv(sc, num_envs=4, backend="numpy")
    a.reset(seed=2), b.reset(seed=2)
    tau = np.random.default_rng(0).uniform(-10, 10, (4, 3, 2))
    for _ in range(5):
        ra, rb = a.core.step(tau), b.core.step(tau)
        for k in ra.reward_terms:
            np.testing.assert_array_equal(ra.reward_terms[k], rb.reward_terms[k], err_msg=k)
    assert np.any(ra.reward_terms["joint_limit"] < 0)


def test_a_divergence_still_costs_more_than_any_continuation_with_extra_terms() -> None:
    """The charge is sized for the worst per-step cost, 1 + Σ extra terms' worst."""
    user = _user_module()
    core = SyncCore(make_scenario("paper", task=user.task()))
    core.reset(seed=0)
    tau = np.full((1, core.m, core.n), 4000.0)
    for _ in range(300):
        res = core.step(tau)
        if res.terminated[0]:
            break
    assert res.terminated[0]
    steps_left = core.scenario.max_steps - core.steps[0] + 1
    worst = 1.0 + 0.5  # built-in terms at most 1 per step, the user's 0.5 · 1
    assert res.reward_terms["divergence"][0, 0] < -worst * steps_left


def test_the_term_registry_refuses_what_it_cannot_mean() -> None:
    def calm(ctx):
        return np.zeros(ctx.q.shape[:2])

    with pytest.raises(ValueError, match="identifier other than 'divergence'"):
        RewardTerm("divergence", calm)
    with pytest.raises(ValueError, match="scale must be a finite number"):
        RewardTerm("calm_x", calm, scale=-1.0)
    with pytest.raises(ValueError, match="low ≤ high"):
        RewardTerm("calm_x", calm, bounds=(0.0, -1.0))
    with pytest.raises(ValueError, match="unknown reward term 'nope'"):
        ConsensusTask(extra_terms=("nope",))
    with pytest.raises(ValueError, match="already registered"):
        register_term(RewardTerm("tracking", calm))
    with pytest.raises(ValueError, match="unique"):
        ConsensusTask(extra_terms=("tracking",))
    with pytest.raises(TypeError, match=r"must be a sync_env\.tasks\.Task"):
        make_scenario("paper", task="formation")


def test_a_term_outside_its_bounds_is_an_error_that_names_it() -> None:
    liar = RewardTerm("liar_term", lambda ctx: np.ones(ctx.q.shape[:2]), bounds=(-1.0, 0.0))
    core = SyncCore(make_scenario("paper", task=ConsensusTask(extra_terms=(liar,))))
    core.reset(seed=0)
    with pytest.raises(ValueError, match=r"'liar_term' returned 1\.0, outside its declared bounds"):
        core.step(np.zeros((1, core.m, core.n)))
    shaped = RewardTerm("shaped_term", lambda ctx: np.zeros(3))
    core = SyncCore(make_scenario("paper", task=ConsensusTask(extra_terms=(shaped,))))
    core.reset(seed=0)
    with pytest.raises(ValueError, match=r"returned shape \(3,\); it must be \(1, 3\)"):
        core.step(np.zeros((1, core.m, core.n)))


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(0.0, 10.0), low=st.floats(-5.0, 0.0))
def test_a_terms_worst_cost_is_its_scaled_lower_bound(scale: float, low: float) -> None:
    term = RewardTerm("prop_term", lambda ctx: 0.0, scale=scale, bounds=(low, 0.0))
    assert term.worst_cost == pytest.approx(scale * -low)
    assert resolve_term(term) is term
