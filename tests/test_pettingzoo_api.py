"""PettingZoo's own API and seed checkers on the presets, the AEC conversions, the
registry, and the parts of the contract the checkers do not cover (state, spaces,
episode end)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pettingzoo
import pytest
from helpers import run_steps
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils import parallel_to_aec

import sync_env
from sync_env import SyncParallelEnv

PRESETS = ["paper", "rl"]
# Short horizons make the checkers also walk through truncation and a fresh reset
# within their few cycles; the full presets (20 000 / 1000 steps) are checked too.
HORIZONS = {"paper": 0.05, "rl": 0.2}


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("short", [False, True], ids=["full", "short_horizon"])
def test_parallel_api(preset: str, short: bool) -> None:
    overrides = {"horizon": HORIZONS[preset]} if short else {}
    parallel_api_test(sync_env.parallel_env(preset, **overrides), num_cycles=100)


@pytest.mark.parametrize("preset", PRESETS)
def test_aec_api_of_converted_parallel_env(preset: str) -> None:
    api_test(parallel_to_aec(sync_env.parallel_env(preset, horizon=HORIZONS[preset])), num_cycles=60)


@pytest.mark.parametrize("preset", PRESETS)
def test_aec_api_of_env_factory(preset: str) -> None:
    api_test(sync_env.env(preset, horizon=HORIZONS[preset]), num_cycles=60)
    api_test(sync_env.raw_env(preset, horizon=HORIZONS[preset]), num_cycles=20)


@pytest.mark.parametrize("preset", PRESETS)
def test_parallel_seed(preset: str) -> None:
    parallel_seed_test(lambda: sync_env.parallel_env(preset), num_cycles=100)


def test_registry_makes_each_task_id_with_its_preset() -> None:
    env = pettingzoo.make("parallel", "sync-env/Paper-v1")
    assert isinstance(env, SyncParallelEnv)
    assert env.scenario.name == "paper" and env.scenario.dt == 1e-3
    obs, _ = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents)
    rl = pettingzoo.make("parallel", "sync-env/RL-v1", torque_limit=20.0)
    assert rl.scenario.name == "rl" and rl.scenario.torque_limit == 20.0
    assert pettingzoo.make("aec", sync_env.RL_ID).unwrapped.scenario.name == "rl"


def test_every_id_of_the_table_is_registered_and_makes_its_preset() -> None:
    for row in sync_env.ENV_IDS:
        if row.registry == "pettingzoo":
            env = pettingzoo.make("parallel", row.id, max_cycles=5)
            assert pettingzoo.make("aec", row.id, max_cycles=5).unwrapped.scenario.name == row.preset
        else:
            env = gym.make(row.id, max_cycles=5).unwrapped
        assert env.scenario.name == row.preset, row.id
        assert row.history and row.history[-1].startswith(f"v{row.id.rsplit('-v', 1)[1]}:")


@pytest.mark.parametrize("view", ["parallel", "aec"])
def test_the_retired_pettingzoo_id_names_its_successors_and_why(view: str) -> None:
    with pytest.raises(
        sync_env.RetiredEnvError, match=r"Sync-v0 is retired \(round two's bounded log reward.*Paper-v1 or "
    ):
        pettingzoo.make(view, "sync-env/Sync-v0")


@pytest.mark.filterwarnings("ignore:.*SingleAgent-v0 is out of date:DeprecationWarning")  # Gymnasium's own
def test_the_retired_gymnasium_id_names_its_successor_and_why() -> None:
    with pytest.raises(
        gym.error.DeprecatedEnv,
        match=r"SingleAgent-v0 is retired \(renamed with the multi-agent ids.*use sync-env/SingleAgent-v1",
    ):
        gym.make("sync-env/SingleAgent-v0")


@pytest.mark.parametrize("preset", PRESETS)
def test_metadata_agents_and_cached_spaces(make_env, preset: str) -> None:
    env = make_env(preset)
    assert env.possible_agents == ["follower_1", "follower_2", "follower_3"]
    assert env.agents == []
    assert env.metadata["name"] == sync_env.ENV_NAME and env.metadata["is_parallelizable"]
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a).shape == (env.layout.dim,)
        assert env.observation_space(a).dtype == np.float32
        limit = env.scenario.torque_limit
        assert np.all(env.action_space(a).low == -limit) and np.all(env.action_space(a).high == limit)


@pytest.mark.parametrize("preset", PRESETS)
def test_state_is_the_global_state(make_env, actions_for, rng, preset: str) -> None:
    env = make_env(preset)
    env.reset(seed=1)
    run_steps(env, 3, lambda _: actions_for(env, rng, fraction=0.01))
    s = env.state()
    assert s.shape == env.state_space.shape and s.dtype == env.observation_space("follower_1").dtype
    assert np.all(np.isfinite(env.state_space.low)) and np.all(np.isfinite(env.state_space.high))
    assert env.state_space.contains(s)
    core, m, n = env.core, env.core.m, env.core.n
    q0, qd0, qdd0 = core.leader()
    expected = np.concatenate([core.q[0].ravel(), core.qd[0].ravel(), q0[0], qd0[0], qdd0[0], core.t])
    np.testing.assert_array_equal(s, expected.astype(s.dtype))
    assert s[-1] == pytest.approx(3 * env.scenario.dt)
    assert s.size == 2 * m * n + 3 * n + 1


def test_truncation_at_the_horizon(make_env) -> None:
    env = make_env("rl", horizon=0.05)  # 5 control steps of 10 ms
    env.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in env.possible_agents}
    for k in range(1, 6):
        _, _, term, trunc, infos = env.step(zero)
        assert not any(term.values())
        assert all(trunc.values()) == (k == 5)
        assert infos["follower_1"]["t"] == pytest.approx(0.01 * k)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(zero)
    env.reset()
    assert env.agents == env.possible_agents


@pytest.mark.slow
def test_the_readme_agent_loop_runs() -> None:
    """The README's code example, as written (a random-action episode on "rl", then the
    backstepping law over the 20 s paper case)."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    example = text.split("## A minimal agent loop")[1].split("```python\n")[1].split("```")[0]
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)
    env = namespace["env"]
    assert not env.agents and env.core.t[0] == pytest.approx(20.0)
