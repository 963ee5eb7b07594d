"""The batched TorchRL env against TorchRL's PettingZoo wrapper, the ParallelEnv and the vector env."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest

pytest.importorskip("torchrl")
import torch
from torchrl.envs import EnvBase, SerialEnv
from torchrl.envs.utils import check_env_specs

import sync_env
from sync_env.fronts.torchrl_env import GROUP, SyncTorchRLEnv
from sync_env.rl_tasks import TASK_OVERRIDES

# third-party only: TorchRL's PettingZoo wrapper names the one PettingZoo it was tested with
WRAPPER_WARNING = "ignore:PettingZoo in TorchRL is tested:UserWarning"

# what a rollout step holds that the routes must agree on, value for value
COMPARED = [
    (GROUP, "observation"),
    "state",
    ("next", GROUP, "observation"),
    ("next", GROUP, "reward"),
    ("next", GROUP, "done"),
    ("next", GROUP, "terminated"),
    ("next", GROUP, "truncated"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("next", "state"),
]


def _wrapper_env_fun(config: dict[str, Any], seed: int) -> Any:
    """A maker of one network through TorchRL's PettingZooWrapper (BenchMARL's former route)."""
    pytest.importorskip("benchmarl")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)  # torchrl deprecates its own base
        from sync_env.fronts.benchmarl_task import SerialSyncEnvClass
    return SerialSyncEnvClass("RL", config).get_env_fun(1, True, seed, "cpu")


def _torques(rng: np.random.Generator, steps: int, shape: tuple[int, ...], limit: float) -> np.ndarray:
    """Given actions (steps, *shape) N·m, a fifth of them beyond the limit (clipped)."""
    return rng.uniform(-1.25 * limit, 1.25 * limit, (steps, *shape)).astype(np.float32)


def _drive(env: EnvBase, torques: np.ndarray, resets: dict[int, list[bool]]) -> list[Any]:
    """Step ``env`` with ``torques[k]`` as TorchRL's collectors do (step_and_maybe_reset);
    after step k in ``resets``, reset the envs it marks (a partial reset). One td per step."""
    td = env.reset()
    steps = []
    for k, tau in enumerate(torques):
        td.set((GROUP, "action"), torch.as_tensor(tau).reshape(env.full_action_spec[GROUP, "action"].shape))
        data, td = env.step_and_maybe_reset(td)
        steps.append(data.clone())
        if k in resets:
            td.set("_reset", torch.tensor(resets[k]).reshape(*env.batch_size, 1))
            td = env.reset(td)
    return steps


def _assert_same(new: list[Any], old: list[Any], batch: int) -> None:
    assert len(new) == len(old)
    for k, (a, b) in enumerate(zip(new, old, strict=True)):
        for key in COMPARED:
            x, y = a.get(key), b.get(key)
            assert x.dtype == y.dtype, (k, key)
            assert torch.equal(x, y.reshape(x.shape)), f"step {k}: {key} differs"
        info_a, info_b = a.get(("next", GROUP, "info")), b.get(("next", GROUP, "info"))
        assert sorted(info_a.keys()) == sorted(info_b.keys())
        for key in info_a.keys():
            assert torch.equal(info_a[key], info_b[key].reshape(info_a[key].shape)), f"step {k}: info {key}"
        assert a.batch_size == (batch,)


@pytest.mark.parametrize("obs_dtype", ["float32", "float64"])
def test_check_env_specs_passes(obs_dtype: str) -> None:
    env = SyncTorchRLEnv("rl", num_envs=3, obs_dtype=obs_dtype, seed=0, horizon=0.2)
    check_env_specs(env, seed=1)  # warnings are errors (pyproject)
    data = env.rollout(45, break_when_any_done=False)  # across two episode ends
    assert data.batch_size == (3, 45)
    assert data["next", "done"][:, :, 0].nonzero()[:, 1].unique().tolist() == [19, 39]
    assert data["next", GROUP, "reward"].shape == (3, 45, 3, 1)
    assert env.group_map == {GROUP: ["follower_1", "follower_2", "follower_3"]}


@pytest.mark.parametrize("task", sorted(TASK_OVERRIDES))
def test_check_env_specs_passes_on_every_rl_task(task: str) -> None:
    env = SyncTorchRLEnv("rl", num_envs=2, seed=0, **{**TASK_OVERRIDES[task], "horizon": 0.1})
    check_env_specs(env)
    m = env.scenario.num_followers
    assert env.observation_spec[GROUP, "observation"].shape == (
        2,
        m,
        env.vec.single_observation_space.shape[0],
    )


def test_check_env_specs_passes_with_position_limits() -> None:
    limits = np.array([[-1.0, -1.0], [1.0, 1.0]])
    env = SyncTorchRLEnv("rl", num_envs=2, seed=0, horizon=0.2, position_limits=limits)
    check_env_specs(env)
    assert "outside_position_limits" in env.observation_spec[GROUP, "info"].keys()


@pytest.mark.filterwarnings(WRAPPER_WARNING)
def test_one_network_equals_the_pettingzoo_wrapper_and_the_parallel_env() -> None:
    """B = 1, same seed, same actions, over three episodes: the batched env, TorchRL's
    PettingZooWrapper and the ParallelEnv give the same values."""
    config = {"preset": "rl", "overrides": {"horizon": 0.3}, "obs_dtype": "float32"}
    torques = _torques(np.random.default_rng(5), 75, (3, 2), 50.0)
    make_old = _wrapper_env_fun(config, seed=11)
    new = _drive(SyncTorchRLEnv("rl", num_envs=1, seed=11, horizon=0.3), torques, {})
    _assert_same(new, _drive(make_old(), torques, {}), batch=1)
    assert [k for k, s in enumerate(new) if s["next", "done"].item()] == [29, 59]

    # the ParallelEnv itself: the seed resets, the next reset starts the first episode
    pz = sync_env.parallel_env("rl", horizon=0.3)
    pz.reset(seed=11)
    obs, _ = pz.reset()
    for k, tau in enumerate(torques):
        first = np.stack([obs[a] for a in pz.possible_agents])
        assert np.array_equal(new[k][GROUP, "observation"][0].numpy(), first)
        obs, rewards, terms, truncs, infos = pz.step(dict(zip(pz.possible_agents, tau, strict=True)))
        step = new[k]["next"]
        assert np.array_equal(step[GROUP, "observation"][0].numpy(), np.stack(list(obs.values())))
        reward = np.array(list(rewards.values()), dtype=np.float32)
        assert np.array_equal(step[GROUP, "reward"][0, :, 0].numpy(), reward)
        assert step["terminated"].item() == any(terms.values())
        assert step["truncated"].item() == any(truncs.values())
        assert np.array_equal(step["state"][0].numpy(), pz.state())
        tracking = np.array([i["reward_tracking"] for i in infos.values()], dtype=np.float32)
        assert np.array_equal(step[GROUP, "info", "reward_tracking"][0].numpy(), tracking)
        if any(terms.values()) or any(truncs.values()):
            obs, _ = pz.reset()


@pytest.mark.filterwarnings(WRAPPER_WARNING)
def test_partial_resets_equal_a_serial_env_of_wrappers() -> None:
    """B = 3 of the paper case (a fixed start): network 0 is driven to diverge, so its
    episodes end early and it alone restarts; network 2 is reset alone mid-episode. The
    batched env and a SerialEnv of three PettingZooWrappers agree on every value."""
    config = {"preset": "paper", "overrides": {"horizon": 0.04}, "obs_dtype": "float32"}
    torques = _torques(np.random.default_rng(2), 90, (3, 3, 2), 100.0)
    torques[:, 0] = 5000.0  # the torque limit on every joint: network 0 exceeds the speed bound
    resets = {12: [False, False, True], 47: [True, False, True]}
    make_old = _wrapper_env_fun(config, seed=0)
    new = _drive(SyncTorchRLEnv("paper", num_envs=3, seed=0, horizon=0.04), torques, resets)
    _assert_same(new, _drive(SerialEnv(3, make_old), torques, resets), batch=3)
    terminated = torch.stack([s["next", "terminated"][:, 0] for s in new])  # (steps, B)
    truncated = torch.stack([s["next", "truncated"][:, 0] for s in new])
    assert terminated[:, 0].sum() >= 3 and not terminated[:, 1:].any()  # network 0 diverges, repeatedly
    assert truncated[:, 1].nonzero().flatten().tolist() == [39, 79]
    assert truncated[:, 2].nonzero().flatten().tolist() == [87]  # restarted after steps 12 and 47


@pytest.mark.parametrize("task", ["nominal", "mismatch", "network-severe"])
def test_random_starts_and_partial_resets_equal_the_vector_env(task: str) -> None:
    """B = 4 of an rl task (random starts; masses drawn per episode; noise and delays drawn
    per step and episode): the batched env equals SyncVectorEnv stepped directly with the
    same seed and actions, through its autoresets and two partial resets; every network
    draws its own start."""
    overrides = {**TASK_OVERRIDES[task], "horizon": 0.25}
    torques = _torques(np.random.default_rng(3), 70, (4, 3, 2), 50.0)
    resets = {9: [True, False, False, True], 33: [False, True, False, False]}
    env = SyncTorchRLEnv("rl", num_envs=4, seed=7, **overrides)
    new = _drive(env, torques, resets)
    starts = new[0][GROUP, "observation"]
    assert len({tuple(row.flatten().tolist()) for row in starts}) == 4

    vec = sync_env.SyncVectorEnv("rl", num_envs=4, **overrides)
    vec.reset(seed=7)
    obs, _ = vec.reset()
    for k, tau in enumerate(torques):
        step = new[k]
        assert np.array_equal(step[GROUP, "observation"].numpy(), obs)
        state = vec.state()
        obs, reward, terminated, truncated, infos = vec.step(tau.astype(np.float64))
        final = infos.get("final_obs", obs)
        assert np.array_equal(step["next", GROUP, "observation"].numpy(), final)
        assert np.array_equal(step["next", GROUP, "reward"][..., 0].numpy(), reward.astype(np.float32))
        assert np.array_equal(step["next", GROUP, "terminated"][..., 0].numpy(), terminated)
        assert np.array_equal(step["next", GROUP, "truncated"][..., 0].numpy(), truncated)
        assert np.array_equal(step["state"].numpy(), state)
        if k in resets:
            obs, _ = vec.reset(options={"mask": np.array(resets[k])})
    done = torch.stack([s["next", "done"][:, 0] for s in new])  # (steps, B)
    ends = [done[:, b].nonzero().flatten().tolist() for b in range(4)]
    assert ends == [[34, 59], [24, 58], [24, 49], [34, 59]]  # 25-step episodes, restarted after 9 and 33


def test_reset_without_a_mask_resets_every_network() -> None:
    env = SyncTorchRLEnv("rl", num_envs=2, seed=0, horizon=0.2)
    env.rollout(5)
    td = env.reset()
    assert td[GROUP, "info", "t"].eq(0).all() and not td["done"].any()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:SyncDataCollector has been deprecated:DeprecationWarning")  # benchmarl's
@pytest.mark.filterwarnings(
    r"ignore:Creating \w+ which inherits from WeightUpdaterBase is deprecated:DeprecationWarning"
)
def test_benchmarl_collects_from_one_batched_env(tmp_path: Any) -> None:
    pytest.importorskip("benchmarl")
    from benchmarl import algorithms
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from sync_env.fronts.benchmarl_task import SyncEnvTask

    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_iters, cfg.max_n_frames = 1, None
    cfg.on_policy_collected_frames_per_batch, cfg.on_policy_n_envs_per_worker = 120, 4
    cfg.on_policy_minibatch_size, cfg.on_policy_n_minibatch_iters = 60, 1
    cfg.loggers, cfg.create_json, cfg.render, cfg.evaluation = [], False, False, False
    cfg.checkpoint_interval, cfg.checkpoint_at_end = 0, False
    cfg.save_folder = str(tmp_path)
    task = SyncEnvTask.RL.get_task({"preset": "rl", "overrides": {"horizon": 0.1}})
    experiment = Experiment(
        task=task,
        algorithm_config=algorithms.MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    env = experiment.collector.env
    assert env.batch_size == (4,) and isinstance(env.base_env, SyncTorchRLEnv)  # no SerialEnv
    experiment.run()
    assert experiment.total_frames == 120 and -10.0 <= experiment.mean_return <= 0.0
