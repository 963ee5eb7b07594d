"""Each client library's own entry points, used as a new user would (warnings are errors)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import max_cycles_test, parallel_api_test
from pettingzoo.test.state_test import state_test

import sync_env
from sync_env.graph import Graph, paper_graph, ring

# ----------------------------------------------------------------------------- PettingZoo


def test_pettingzoo_registry_makes_parallel_and_aec_envs_with_max_cycles() -> None:
    par = pettingzoo.make("parallel", sync_env.RL_ID, max_cycles=10)
    assert isinstance(par, sync_env.SyncParallelEnv)
    assert par.scenario.max_steps == 10 and par.scenario.horizon == pytest.approx(0.1)
    aec = pettingzoo.make("aec", sync_env.PAPER_ID, max_cycles=10)
    aec.reset(seed=0)
    assert aec.agent_selection == "follower_1"


def test_max_cycles_sets_the_episode_length_in_steps() -> None:
    max_cycles_test(sync_env)
    env = sync_env.parallel_env("paper", max_cycles=7)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
    assert steps == 7


def test_max_cycles_is_checked() -> None:
    with pytest.raises(ValueError, match="max_cycles must be a positive integer"):
        sync_env.parallel_env("rl", max_cycles=0)
    with pytest.raises(ValueError, match="not both"):
        sync_env.parallel_env("rl", max_cycles=5, horizon=1.0)


def test_state_test_passes() -> None:
    state_test(sync_env.env(scenario="rl", max_cycles=50), sync_env.parallel_env("rl", max_cycles=50))


def test_parallel_api_test_with_max_cycles() -> None:
    parallel_api_test(sync_env.parallel_env("rl", max_cycles=30), num_cycles=40)


@pytest.mark.slow
def test_record_video_parallel_writes_a_video(tmp_path: Path) -> None:
    pytest.importorskip("moviepy")
    from pettingzoo.utils.wrappers.record_video_parallel import RecordVideoParallel

    env = RecordVideoParallel(
        sync_env.parallel_env("rl", max_cycles=12, render_mode="rgb_array"), str(tmp_path / "videos")
    )
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(2) for a in env.agents})
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


# ----------------------------------------------------------------------------- Gymnasium


def test_gym_make_single_agent_view_passes_the_env_checker() -> None:
    env = gym.make(sync_env.GYMNASIUM_ID, max_cycles=40)
    # the checker renders every advertised mode: that needs the plot extra (matplotlib)
    check_env(env.unwrapped, skip_render_check=importlib.util.find_spec("matplotlib") is None)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["t"] == 0.0
    steps, done = 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        assert -1.0 <= reward <= 0.0
        done = terminated or truncated
        steps += 1
    assert steps == 40 and truncated and not terminated


def test_gym_make_takes_the_law_by_name_and_its_options() -> None:
    bs = gym.make(sync_env.GYMNASIUM_ID, law="backstepping", max_cycles=100).unwrapped
    pd = gym.make(sync_env.GYMNASIUM_ID, law="pd", max_cycles=100).unwrapped
    assert type(bs.team.scripted).__name__ == "BacksteppingController"
    assert type(pd.team.scripted).__name__ == "PDController"
    # the residual on the law with a zero correction is the law itself: it tracks
    env = gym.make(sync_env.GYMNASIUM_ID, law="backstepping", residual_scale=1.0, max_cycles=500).unwrapped
    env.reset(seed=0)
    for _ in range(500):
        env.step(np.zeros(2, dtype=np.float32))
    q0 = env.core.leader()[0][0]
    assert np.abs(env.core.q[0] - q0).max() < 0.05  # rad, after 5 s


def test_single_agent_view_refuses_a_law_name_with_the_way_to_give_it() -> None:
    with pytest.raises(TypeError, match=r"gym\.make"):
        sync_env.SingleAgentEnv("rl", scripted="backstepping")  # type: ignore[arg-type]


@pytest.mark.slow
def test_gym_record_video_writes_a_video(tmp_path: Path) -> None:
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gym.make(sync_env.GYMNASIUM_ID, max_cycles=12, render_mode="rgb_array"),
        str(tmp_path / "videos"),
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_single_agent_frames_show_the_arms() -> None:
    pytest.importorskip("matplotlib")
    env = gym.make(sync_env.GYMNASIUM_ID, max_cycles=5, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10  # arms drawn, not a blank canvas


# ----------------------------------------------------------------------------- Stable-Baselines3


def test_sb3_vec_env_renders_each_sub_envs_network() -> None:
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("matplotlib")
    from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv

    env = SyncSB3VecEnv("rl", num_envs=2, render_mode="rgb_array")
    assert env.render_mode == "rgb_array" and env.get_attr("render_mode") == ["rgb_array"] * 6
    env.seed(0)
    env.reset()
    images = env.get_images()  # sub-env b·3 + j is follower j of network b
    assert len(images) == 6 and images[0].dtype == np.uint8 and images[0].shape[2] == 3
    assert all(np.array_equal(images[0], im) for im in images[1:3])  # network 0's three followers
    assert not np.array_equal(images[0], images[3])  # network 1 starts elsewhere
    from stable_baselines3.common.vec_env.base_vec_env import tile_images

    assert np.array_equal(env.render(), tile_images(images))  # SB3's protocol: the frames tiled
    env.step(np.ones((6, 2), dtype=np.float32))
    assert not np.array_equal(env.get_images()[0], images[0])  # the arms moved
    env.close()


def test_sb3_vec_env_without_a_render_mode_gives_no_frames() -> None:
    pytest.importorskip("stable_baselines3")
    from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv

    env = SyncSB3VecEnv("rl", num_envs=1)
    assert env.get_images() == [None, None, None]
    with pytest.raises(ValueError, match=r"renders None or 'rgb_array' frames .*got render_mode='human'"):
        SyncSB3VecEnv("rl", num_envs=1, render_mode="human")


@pytest.mark.slow
def test_sb3_video_recorder_records_the_vec_env(tmp_path: Path) -> None:
    pytest.importorskip("moviepy")
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import VecVideoRecorder

    from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv

    env = VecVideoRecorder(
        SyncSB3VecEnv("rl", num_envs=1, render_mode="rgb_array"),
        str(tmp_path),
        record_video_trigger=lambda step: step == 0,
        video_length=10,
    )
    env.reset()
    for _ in range(12):
        env.step(np.zeros((3, 2), dtype=np.float32))
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


# ----------------------------------------------------------------------------- networkx


def test_networkx_round_trip() -> None:
    pytest.importorskip("networkx")
    for g in (paper_graph(), ring(6, weight=0.3, pinned=(0, 3), gain=0.7)):
        nx_graph = g.to_networkx()
        assert sorted(nx_graph.nodes) == list(range(g.num_followers))
        assert Graph.from_networkx(nx_graph) == g


def test_networkx_graph_is_accepted_as_the_scenario_graph() -> None:
    nx = pytest.importorskip("networkx")
    G = nx.Graph()
    G.add_node("a", pinning=0.5)
    G.add_node("b")
    G.add_node("c", pinning=0.2)
    G.add_edge("a", "b", weight=0.8)
    G.add_edge("b", "c")  # weight 1 by default
    env = sync_env.parallel_env("paper", graph=G)
    g = env.scenario.graph
    assert g.num_followers == 3
    np.testing.assert_array_equal(g.pinning, [0.5, 0.0, 0.2])  # node order a, b, c
    np.testing.assert_array_equal(g.adjacency, [[0, 0.8, 0], [0.8, 0, 1.0], [0, 1.0, 0]])
    # pinning as a list instead of a node attribute
    assert Graph.from_networkx(G, pinning=[0.0, 1.0, 0.0]).pinned == (1,)


def test_networkx_graph_errors_say_what_to_fix() -> None:
    nx = pytest.importorskip("networkx")
    with pytest.raises(ValueError, match="simple"):
        Graph.from_networkx(nx.MultiGraph([(0, 1), (0, 1)]))
    # a DiGraph is a directed graph: here no follower is pinned, so the leader reaches nobody
    with pytest.raises(ValueError, match=r"\{follower_1, follower_2\} cannot be reached from the leader"):
        Graph.from_networkx(nx.DiGraph([(0, 1)]))
    loop = nx.Graph([(0, 1), (1, 1)])
    with pytest.raises(ValueError, match="self-loops"):
        Graph.from_networkx(loop, pinning=[1.0, 0.0])
    with pytest.raises(TypeError, match=r"sync_env.graph.Graph or a networkx.Graph, got builtins.dict"):
        sync_env.parallel_env("paper", graph={"nodes": 3})


# ----------------------------------------------------------------------------- TorchRL


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning")
def test_torchrl_pettingzoo_wrapper_on_the_raw_env() -> None:
    pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(
        env=sync_env.parallel_env("rl", max_cycles=100), return_state=True, use_mask=False
    )
    check_env_specs(env)
    rollout = env.rollout(250, break_when_any_done=False)  # across two resets
    assert rollout.batch_size == (250,)
    reward = rollout["next", "follower", "reward"]
    assert reward.shape == (250, 3, 1) and bool((reward <= 0).all())
    done = rollout["next", "done"].reshape(250)
    assert done.nonzero().flatten().tolist() == [99, 199]
    state_dim = sync_env.parallel_env("rl").state_space.shape[0]
    assert rollout["state"].shape == (250, state_dim)


# ----------------------------------------------------------------------------- BenchMARL

# third-party only: torchrl's own classes subclass a base it deprecates; its PettingZoo wrapper
# names the one PettingZoo it was tested with; benchmarl builds a deprecated collector
BENCHMARL_WARNINGS: tuple[tuple[str, type[Warning]], ...] = (
    (r"Creating \w+ which inherits from WeightUpdaterBase is deprecated", DeprecationWarning),
    ("PettingZoo in TorchRL is tested", UserWarning),
    ("SyncDataCollector has been deprecated", DeprecationWarning),
)


def _benchmarl_task_module():  # importing torchrl deprecates its own classes (see BENCHMARL_WARNINGS)
    pytest.importorskip("benchmarl")
    import warnings

    with warnings.catch_warnings():
        for message, category in BENCHMARL_WARNINGS:
            warnings.filterwarnings("ignore", message=message, category=category)
        from sync_env.fronts import benchmarl_task
    return benchmarl_task


def test_benchmarl_get_from_yaml_reads_the_shipped_task_configs() -> None:
    bt = _benchmarl_task_module()
    for task, preset in ((bt.SyncEnvTask.RL, "rl"), (bt.SyncEnvTask.PAPER, "paper")):
        assert bt.task_yaml(task).is_file()  # package data, in the wheel too
        loaded = task.get_from_yaml()
        assert loaded.config == {"preset": preset, "overrides": {}, "obs_dtype": "float32"}
        assert loaded.config == task.get_task().config
        assert loaded.max_steps(None) == sync_env.make_scenario(preset).max_steps


def test_benchmarl_get_from_yaml_takes_a_file_and_checks_its_keys(tmp_path: Path) -> None:
    bt = _benchmarl_task_module()
    own = tmp_path / "mine.yaml"
    own.write_text("preset: rl\noverrides:\n  torque_limit: 30.0\n  horizon: 2.0\n")
    task = bt.SyncEnvTask.RL.get_from_yaml(str(own))
    assert task.config["overrides"] == {"torque_limit": 30.0, "horizon": 2.0} and task.max_steps(None) == 200
    own.write_text("preset: rl\ntorque: 30.0\n")
    with pytest.raises(ValueError, match=r"mine\.yaml: .*'torque'.*the keys of TaskConfig"):
        bt.SyncEnvTask.RL.get_from_yaml(str(own))
    with pytest.raises(FileNotFoundError, match="no task config at"):
        bt.SyncEnvTask.RL.get_from_yaml(str(tmp_path / "absent.yaml"))


@pytest.mark.filterwarnings("ignore:TaskConfig python dataclass not found:UserWarning")  # BenchMARL's own
def test_benchmarl_hydra_route_finds_the_tasks_by_name() -> None:
    bt = _benchmarl_task_module()
    pytest.importorskip("hydra")
    from benchmarl.environments import task_config_registry
    from benchmarl.hydra_config import load_task_config_from_hydra
    from hydra import compose, initialize_config_module

    assert task_config_registry["sync_env/rl"] is bt.SyncEnvTask.RL
    assert task_config_registry["sync_env/paper"] is bt.SyncEnvTask.PAPER
    overrides = [
        "algorithm=mappo",
        "task=sync_env/rl",
        "+task.overrides.torque_limit=30.0",
        "hydra.searchpath=[pkg://sync_env.fronts.conf]",
    ]
    with initialize_config_module(config_module="benchmarl.conf", version_base=None):
        cfg = compose(config_name="config", overrides=overrides)
    task = load_task_config_from_hydra(cfg.task, "sync_env/rl")
    assert task.config == {"preset": "rl", "overrides": {"torque_limit": 30.0}, "obs_dtype": "float32"}


@pytest.mark.slow
@pytest.mark.filterwarnings(*(f"ignore:{m}:{c.__name__}" for m, c in BENCHMARL_WARNINGS))
@pytest.mark.parametrize("algorithm", ["IppoConfig", "MappoConfig"])
def test_benchmarl_ippo_and_mappo_run_on_the_shipped_task(algorithm: str, tmp_path: Path) -> None:
    pytest.importorskip("benchmarl")
    import warnings

    from benchmarl import algorithms
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    from sync_env.fronts.benchmarl_task import SyncEnvTask

    # importing torchrl puts a "once" filter for its deprecations in front of pytest's "error"
    warnings.simplefilter("error")
    for message, category in BENCHMARL_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)

    cfg = ExperimentConfig.get_from_yaml()
    cfg.sampling_device = cfg.train_device = cfg.buffer_device = "cpu"
    cfg.max_n_iters, cfg.max_n_frames = 2, None
    cfg.on_policy_collected_frames_per_batch = 200
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_minibatch_size, cfg.on_policy_n_minibatch_iters = 100, 2
    cfg.loggers, cfg.create_json, cfg.render, cfg.evaluation = [], False, False, False
    cfg.checkpoint_interval, cfg.checkpoint_at_end = 0, False
    cfg.save_folder = str(tmp_path)
    task = SyncEnvTask.RL.get_task({"preset": "rl", "overrides": {"horizon": 0.5}})
    experiment = Experiment(
        task=task,
        algorithm_config=getattr(algorithms, algorithm).get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    experiment.run()
    assert experiment.n_iters_performed == 2 and experiment.total_frames == 400
    assert -50.0 <= experiment.mean_return <= 0.0  # 50 steps of rewards in [-1, 0]


@pytest.mark.slow
def test_reproduce_writes_an_animation_of_the_paper_case(tmp_path: Path) -> None:
    pytest.importorskip("moviepy")
    from sync_env.baselines import cli

    out = tmp_path / "rep"
    argv = ["reproduce", "--quick", "--cases", "case1-default", "--no-figures", "--animation"]
    assert cli.main([*argv, "--out", str(out), "--no-progress"]) == 0
    video = (out / "animation_case1.mp4").read_bytes()
    assert video[4:8] == b"ftyp" and len(video) > 5000  # an mp4 with frames in it
