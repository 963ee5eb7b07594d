"""RL baselines: the SB3 adapter, the single-agent view, residual policies, training,
learned policies and evaluation. Budgets are tiny; the whole file runs in well under
two minutes on one core."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import gymnasium.utils.env_checker as gym_checker
import numpy as np
import pytest
import sync_env.baselines.train as train_mod
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
from sync_env.agents import BacksteppingController, PDController
from sync_env.agents.learned import LearnedPolicy, MixedTeam
from sync_env.agents.residual import make_law
from sync_env.baselines import evaluate as evaluate_mod
from sync_env.baselines.rl_config import TrainConfig
from sync_env.baselines.runner import run

from sync_env import describe_agents, make_scenario
from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv
from sync_env.fronts.single_agent import SingleAgentEnv, TeamActions
from sync_env.fronts.vector_env import SyncVectorEnv

SHORT = {"horizon": 0.1}  # 10 control steps per episode, so autoreset happens often


def rl_law(scenario=None):  # type: ignore[no-untyped-def]
    sc = make_scenario("rl", **SHORT) if scenario is None else scenario
    return make_law("backstepping", describe_agents(sc), scenario="rl")


# ----------------------------------------------------------------------------- single-agent view


@pytest.mark.parametrize("residual_scale", [None, 10.0])
def test_single_agent_view_passes_gymnasium_and_sb3_checkers(residual_scale: float | None) -> None:
    sc = make_scenario("rl")
    env = SingleAgentEnv(sc, follower=2, scripted=rl_law(sc), residual_scale=residual_scale)
    gym_checker.check_env(env, skip_render_check=True)
    # SB3's checker warns on anything it dislikes; pytest turns warnings into errors
    sb3_check_env(SingleAgentEnv(sc, follower=0, scripted=rl_law(sc), residual_scale=residual_scale))


def test_single_agent_view_others_run_the_law_and_action_scales_to_the_limit() -> None:
    sc = make_scenario("rl")
    env = SingleAgentEnv(sc, follower=1, scripted=rl_law(sc))
    obs, _ = env.reset(seed=4)
    ref = SyncVectorEnv(sc, num_envs=1, autoreset=False)
    ref_obs, _ = ref.reset(seed=4)
    law = rl_law(sc)
    np.testing.assert_array_equal(obs, ref_obs[0, 1])
    for _ in range(5):
        a = np.array([0.3, -0.7], dtype=np.float32)
        tau = law(ref_obs)
        tau[0, 1] = sc.torque_limit * a.astype(np.float64)  # learned: a ∈ [−1, 1] to ±τ_max
        obs, reward, _, _, info = env.step(a)
        ref_obs, ref_reward, *_ = ref.step(tau)
        np.testing.assert_array_equal(obs, ref_obs[0, 1])
        assert reward == ref_reward[0, 1]
        np.testing.assert_allclose(info["torque"], sc.torque_limit * a.astype(np.float64))


def test_team_actions_validate_their_configuration() -> None:
    with pytest.raises(ValueError, match="scripted law"):
        TeamActions(3, 2, 50.0, learned=(0,))  # the other followers need a law
    with pytest.raises(ValueError, match="scripted law"):
        TeamActions(3, 2, 50.0, learned=(0, 1, 2), residual_scale=5.0)
    with pytest.raises(ValueError, match="torque_limit"):
        TeamActions(3, 2, None, learned=(0, 1, 2))
    with pytest.raises(ValueError, match="distinct"):
        TeamActions(3, 2, 50.0, learned=(0, 0, 1), scripted=rl_law())
    team = TeamActions(3, 2, 50.0, learned=(0, 1, 2))
    with pytest.raises(ValueError, match="shape"):
        team(np.zeros((1, 3, 26)), np.zeros((1, 2, 2)))


# ----------------------------------------------------------------------------- residual = law at zero


@pytest.mark.slow
def test_residual_with_zero_correction_reproduces_the_scripted_law_exactly() -> None:
    """Adapter and single-agent view, over several autoresets: bit-identical to the law."""
    sc = make_scenario("rl", **SHORT)
    B, steps = 2, 25
    adapter = SyncSB3VecEnv(sc, num_envs=B, scripted=rl_law(sc), residual_scale=10.0)
    adapter.seed(7)
    obs = adapter.reset()
    ref = SyncVectorEnv(sc, num_envs=B)
    ref_obs, _ = ref.reset(seed=7)
    law = rl_law(sc)
    law.reset(num_envs=B)
    np.testing.assert_array_equal(obs, ref_obs.reshape(B * 3, -1))
    for _ in range(steps):
        obs, rewards, dones, _ = adapter.step(np.zeros((B * 3, 2), dtype=np.float32))
        ref_obs, ref_rewards, _, _, info = ref.step(law(ref_obs))
        if info["done"].any():
            law.reset(mask=info["done"])
        np.testing.assert_array_equal(obs, ref_obs.reshape(B * 3, -1))
        np.testing.assert_array_equal(rewards, ref_rewards.reshape(-1).astype(np.float32))
    assert dones.dtype == bool

    single = SingleAgentEnv(sc, follower=0, scripted=rl_law(sc), residual_scale=10.0)
    s_obs, _ = single.reset(seed=3)
    ref1 = SyncVectorEnv(sc, num_envs=1, autoreset=False)
    r_obs, _ = ref1.reset(seed=3)
    law1 = rl_law(sc)
    for _ in range(sc.max_steps):
        s_obs, s_rew, *_ = single.step(np.zeros(2, dtype=np.float32))
        r_obs, r_rew, *_ = ref1.step(law1(r_obs))
        np.testing.assert_array_equal(s_obs, r_obs[0, 0])
        assert s_rew == r_rew[0, 0]


# ----------------------------------------------------------------------------- adapter interface


def test_adapter_autoreset_gives_terminal_observation_and_truncation_flag() -> None:
    sc = make_scenario("rl", **SHORT)
    adapter = SyncSB3VecEnv(sc, num_envs=2)
    ref = SyncVectorEnv(sc, num_envs=2, autoreset=False)
    adapter.seed(1)
    adapter.reset()
    ref.reset(seed=1)
    actions = np.full((6, 2), 0.25, dtype=np.float32)  # exact in float32
    for step in range(sc.max_steps):
        obs, _, dones, infos = adapter.step(actions)
        ref_obs, *_ = ref.step(np.full((2, 3, 2), 0.25 * sc.torque_limit))
        last = step == sc.max_steps - 1
        assert dones.tolist() == [last] * 6
        assert all(info["TimeLimit.truncated"] is last for info in infos)
    for k, info in enumerate(infos):
        np.testing.assert_array_equal(info["terminal_observation"], ref_obs.reshape(6, -1)[k])
        assert info["t"] == pytest.approx(sc.horizon)
    _, qd0, _ = sc.leader.evaluate(np.zeros(1))  # the returned observation starts a new episode
    np.testing.assert_allclose(adapter.layout.get(obs, "leader_qd"), np.broadcast_to(qd0, (6, 2)), rtol=1e-6)
    assert adapter.reset_infos == [{"t": 0.0}] * 6


def test_adapter_seed_and_options_apply_at_the_next_reset() -> None:
    sc = make_scenario("rl", **SHORT)
    adapter = SyncSB3VecEnv(sc, num_envs=2)
    ref = SyncVectorEnv(sc, num_envs=2)
    adapter.seed(5)
    np.testing.assert_array_equal(adapter.reset(), ref.reset(seed=5)[0].reshape(6, -1))
    assert not np.array_equal(adapter.reset(), ref.reset(seed=5)[0].reshape(6, -1))  # seed used once
    q = np.full((3, 2), 0.25)
    adapter.set_options([{"q": q}] * 3 + [{}] * 3)  # network 0 starts at q, network 1 at random
    obs = adapter.reset()
    own_q = adapter.layout.get(obs, "own_q")
    np.testing.assert_array_equal(own_q[:3], q.astype(np.float32))
    assert not np.allclose(own_q[3:], 0.25)
    adapter.set_options([{"q": q}] + [{}] * 5)
    with pytest.raises(ValueError, match="same reset options"):
        adapter.reset()
    adapter.set_options({"speed": 1})  # an unknown option is flagged, as in every front end
    adapter.reset()
    assert all(info["ignored_options"] == ["speed"] for info in adapter.reset_infos)


def test_adapter_attributes_and_methods() -> None:
    adapter = SyncSB3VecEnv("rl", num_envs=2, learned=(0, 2), scripted=rl_law(make_scenario("rl")))
    assert adapter.num_envs == 4  # 2 networks x 2 learned followers
    assert adapter.get_attr("follower_index") == [0, 2, 0, 2]
    assert adapter.get_attr("env_index", indices=[1, 2]) == [0, 1]
    assert adapter.get_attr("agent", indices=3) == ["follower_3"]
    assert all(s is adapter.scenario for s in adapter.get_attr("scenario"))
    with pytest.raises(AttributeError):
        adapter.get_attr("no_such_attribute")
    assert adapter.has_attr("scenario") and not adapter.has_attr("no_such_attribute")
    adapter.reset()
    states = adapter.env_method("state")
    assert len(states) == 4 and states[0].shape == (2, adapter.core.state_dim)
    with pytest.raises(ValueError, match="all of them"):
        adapter.env_method("state", indices=[0])
    with pytest.raises(ValueError, match="all of them"):
        adapter.set_attr("autoreset", True, indices=[1])
    adapter.set_attr("marker", 3)
    assert adapter.get_attr("marker") == [3] * 4
    assert adapter.env_is_wrapped(VecMonitor) == [False] * 4
    with pytest.raises(IndexError):
        adapter.get_attr("agent", indices=[4])


# ----------------------------------------------------------------------------- PPO


def _ppo_run(seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    env = VecMonitor(SyncSB3VecEnv("rl", num_envs=2, **SHORT))
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=48, n_epochs=2, seed=seed, device="cpu")
    model.learn(2 * 16 * 6)
    params = [p.detach().numpy().copy() for p in model.policy.parameters()]
    return params, model.rollout_buffer.rewards.copy()


def test_ppo_on_the_adapter_is_reproducible_with_a_fixed_seed() -> None:
    params_a, rewards_a = _ppo_run(0)
    params_b, rewards_b = _ppo_run(0)
    for a, b in zip(params_a, params_b, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(rewards_a, rewards_b)
    params_c, _ = _ppo_run(1)
    assert any(not np.array_equal(a, c) for a, c in zip(params_a, params_c, strict=True))


# ----------------------------------------------------------------------------- training CLI


# A short run on a setting where learning pays at once: a residual (bound 10 N·m) on the
# backstepping law whose model is 30% too light, 2 s episodes. The untrained network
# (fresh observation statistics) is far off; at this budget seeds 0, 1 and 2 improved
# the evaluation return by 19%, 18% and 18% (to about the law's own return); the test
# requires 10%.
EASY = [
    "--mode", "residual", "--residual-scale", "10", "--mass-mismatch", "0.3", "--gae-lambda", "1.0",
    "--horizon", "2", "--total-timesteps", "60000", "--num-envs", "8",
    "--n-steps", "50", "--batch-size", "600", "--n-epochs", "10", "--checkpoint-every", "30000",
]  # fmt: skip
EVAL_SEEDS = (100, 101, 102)
MARGIN = 0.10  # the trained policy's return must beat the untrained one's by 10%


def episode_return(policy, scenario, seeds) -> float:  # type: ignore[no-untyped-def]
    """Mean over seeds of the team's summed env reward over one episode."""
    total = []
    for seed in seeds:
        env = SyncVectorEnv(scenario, num_envs=1)
        obs, _ = env.reset(seed=seed)
        policy.reset(num_envs=1)
        ret = 0.0
        for _ in range(scenario.max_steps):
            obs, reward, *_ = env.step(policy(obs))
            ret += float(reward.sum())
        total.append(ret)
    return float(np.mean(total))


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("rl") / "easy"
    assert train_mod.main(["--out", str(run_dir), *EASY]) == 0
    return run_dir


def test_short_training_improves_the_return_on_the_evaluation_seeds(trained_run: Path) -> None:
    cfg = TrainConfig.from_dict(json.loads((trained_run / "config.json").read_text())["train_config"])
    scenario = train_mod.training_scenario(cfg)
    specs = describe_agents(scenario)
    env = train_mod.build_env(cfg, scenario)
    untrained = LearnedPolicy(
        specs, train_mod.build_model(cfg, env, trained_run / "unused_tb"), normalizer=env
    )
    trained = LearnedPolicy.load(trained_run, specs)
    before = episode_return(untrained, scenario, EVAL_SEEDS)
    after = episode_return(trained, scenario, EVAL_SEEDS)
    assert before < 0 and after > before * (1 - MARGIN), (before, after)  # returns are ≤ 0


def test_run_folder_holds_config_checkpoints_logs_and_budget(trained_run: Path) -> None:
    info = json.loads((trained_run / "model.json").read_text())
    assert info["train_config"]["horizon"] == 2.0 and info["train_config"]["mode"] == "residual"
    assert info["timesteps"] >= 60000 and info["wall_clock_s"] > 0
    assert info["throughput_steps_per_s"] == pytest.approx(info["timesteps"] / info["wall_clock_s"], rel=0.01)
    assert any((trained_run / "tb").rglob("events.out.tfevents*"))
    checkpoints = sorted((trained_run / "checkpoints").glob("step_*"))
    assert checkpoints and all((c / "model.zip").exists() for c in checkpoints)
    assert not list((trained_run / "checkpoints").glob(".tmp_*"))
    before = (trained_run / "model.zip").read_bytes()
    assert train_mod.main(["--out", str(trained_run), "--total-timesteps", "100"]) == 2  # never overwrite
    assert (trained_run / "model.zip").read_bytes() == before


def test_model_save_load_round_trip(tmp_path: Path) -> None:
    cfg = TrainConfig(mode="residual", num_envs=1, n_steps=8, batch_size=24, total_timesteps=24)
    scenario = train_mod.training_scenario(cfg)
    env = train_mod.build_env(cfg, scenario)
    model = train_mod.build_model(cfg, env, tmp_path / "tb")
    model.learn(24)
    train_mod.save_model_folder(tmp_path / "run", model, {"train_config": cfg.to_dict()})
    specs = describe_agents(scenario)
    loaded = LearnedPolicy.load(tmp_path / "run" / "model.zip", specs)
    obs = SyncVectorEnv(scenario, num_envs=3).reset(seed=0)[0].astype(np.float64)
    expected, _ = model.predict(env.normalize_obs(obs.reshape(9, -1).astype(np.float32)), deterministic=True)
    np.testing.assert_array_equal(loaded.predict(obs), expected.reshape(3, 3, 2))
    law = make_law("backstepping", specs, "rl")
    correction = cfg.residual_scale * expected.astype(np.float64).reshape(3, 3, 2)
    np.testing.assert_allclose(loaded(obs), law(obs) + correction, rtol=0, atol=1e-12)
    assert loaded.mode == "residual" and loaded.config()["train_config"]["mode"] == "residual"


def test_mappo_actor_reads_only_the_local_observation(tmp_path: Path) -> None:
    """MAPPO (critic='central'): the adapter appends the network's state to every
    sub-env's observation; the value function depends on it, the action does not, and
    the saved model deploys on the local observation alone."""
    import torch

    cfg = TrainConfig(critic="central", num_envs=2, n_steps=8, batch_size=48, total_timesteps=48)
    scenario = train_mod.training_scenario(cfg)
    env = train_mod.build_env(cfg, scenario)
    local = env.get_attr("layout", [0])[0].dim
    assert env.observation_space.shape == (local + 2 * 3 * 2 + 3 * 2 + 1,)
    model = train_mod.build_model(cfg, env, tmp_path / "tb")
    model.learn(48)
    obs = env.reset()
    shifted = obs.copy()
    shifted[:, local:] += 3.0  # another global state, the same local observations
    with torch.no_grad():
        t_obs, t_shifted = (model.policy.obs_to_tensor(x)[0] for x in (obs, shifted))
        assert torch.equal(
            model.policy.get_distribution(t_obs).distribution.mean,
            model.policy.get_distribution(t_shifted).distribution.mean,
        )
        assert not torch.equal(model.policy.predict_values(t_obs), model.policy.predict_values(t_shifted))
    train_mod.save_model_folder(tmp_path / "run", model, {"train_config": cfg.to_dict()})
    specs = describe_agents(scenario)
    loaded = LearnedPolicy.load(tmp_path / "run", specs)
    local_obs = SyncVectorEnv(scenario, num_envs=1).reset(seed=0)[0].astype(np.float64)
    padded = np.concatenate([local_obs.reshape(3, -1), np.zeros((3, obs.shape[1] - local))], axis=1)
    expected, _ = model.predict(env.normalize_obs(padded.astype(np.float32)), deterministic=True)
    np.testing.assert_array_equal(loaded.predict(local_obs), expected.reshape(1, 3, 2))


@pytest.mark.parametrize(
    ("name", "damage", "match"),
    [
        ("model.json", b"{trunc", "not a readable model configuration"),
        ("model.json", b"[]", "has no 'train_config'"),
        # the digest in model.json catches a changed file before it is unpickled
        ("model.zip", b"PK\x03\x04 garbage", "does not match the size and sha256"),
        ("vecnormalize.pkl", b"\x80\x04garbage", "does not match the size and sha256"),
        # trusted anyway (with a warning), the loader still names the file
        ("model.zip", b"PK\x03\x04 garbage", "is not a loadable PPO model"),
        ("model.zip", b"", "is not a loadable PPO model"),
        ("vecnormalize.pkl", b"\x80\x04garbage", "is not readable observation statistics"),
    ],
)
def test_a_corrupt_model_file_is_named_in_a_clear_error(
    tmp_path: Path, name: str, damage: bytes, match: str
) -> None:
    cfg = TrainConfig(num_envs=1, n_steps=8, batch_size=24, total_timesteps=24)
    scenario = train_mod.training_scenario(cfg)
    env = train_mod.build_env(cfg, scenario)
    model = train_mod.build_model(cfg, env, tmp_path / "tb")
    train_mod.save_model_folder(tmp_path / "run", model, {"train_config": cfg.to_dict()})
    (tmp_path / "run" / name).write_bytes(damage)
    trust = "does not match" not in match and name != "model.json"
    with pytest.raises(ValueError, match=match) as info:
        if trust:
            with pytest.warns(UserWarning, match="fails its check"):
                LearnedPolicy.load(tmp_path / "run", describe_agents(scenario), trust=True)
        else:
            LearnedPolicy.load(tmp_path / "run", describe_agents(scenario))
    assert str(tmp_path / "run" / name) in str(info.value)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (None, "does not exist"),
        ("{cut", "is not a readable run configuration"),
        ("[1]", "has no 'train_config'"),
    ],
)
def test_resume_with_a_missing_or_corrupt_config_names_the_file(
    tmp_path: Path, capsys, content, match
) -> None:  # type: ignore[no-untyped-def]
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    if content is not None:
        (run_dir / "config.json").write_text(content)
    assert train_mod.main(["--resume", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert match in err and str(run_dir / "config.json") in err


def test_ctrl_c_leaves_a_usable_checkpoint_and_resume_finishes(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    real = train_mod.make_callback

    def interrupting(*args, **kwargs):  # type: ignore[no-untyped-def]
        cb = real(*args, **kwargs)
        inner = cb._on_step

        def on_step() -> bool:
            inner()
            if cb.model.num_timesteps >= 300:
                raise KeyboardInterrupt
            return True

        cb._on_step = on_step
        return cb

    run_dir = tmp_path / "run"
    argv = ["--out", str(run_dir), "--total-timesteps", "600", "--num-envs", "1", "--n-steps", "50",
            "--batch-size", "50", "--n-epochs", "1"]  # fmt: skip
    monkeypatch.setattr(train_mod, "make_callback", interrupting)
    assert train_mod.main(argv) == 130
    monkeypatch.setattr(train_mod, "make_callback", real)
    (checkpoint,) = sorted((run_dir / "checkpoints").glob("step_*"))
    state = json.loads((checkpoint / "model.json").read_text())
    assert state["timesteps"] >= 300 and not (run_dir / "model.zip").exists()
    LearnedPolicy.load(checkpoint, describe_agents(make_scenario("rl")))  # usable as it is
    assert train_mod.main(["--resume", str(run_dir), "--learning-rate", "1"]) == 2  # config is fixed
    assert train_mod.main(["--resume", str(run_dir)]) == 0
    final = json.loads((run_dir / "model.json").read_text())
    assert final["timesteps"] >= 600 and final["wall_clock_s"] >= state["wall_clock_s"]


SMALL_RUN = ["--num-envs", "1", "--n-steps", "50", "--batch-size", "50", "--n-epochs", "1"]


def test_sigterm_during_a_checkpoint_write_loses_nothing(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A SIGTERM that lands while a checkpoint is being written only sets a flag: the
    write completes, training stops at the next step with a second complete
    checkpoint, exit 130, no temporary folder is left, and the run resumes."""
    real = train_mod.save_model_folder
    sent = []

    def signalling(folder, model, info):  # type: ignore[no-untyped-def]
        if not sent:
            sent.append(folder)
            os.kill(os.getpid(), signal.SIGTERM)  # mid-checkpoint, before any file is written
        real(folder, model, info)

    monkeypatch.setattr(train_mod, "save_model_folder", signalling)
    run_dir = tmp_path / "run"
    argv = ["--out", str(run_dir), "--total-timesteps", "2000", "--checkpoint-every", "100", *SMALL_RUN]
    assert train_mod.main(argv) == 130
    monkeypatch.setattr(train_mod, "save_model_folder", real)
    assert sent and not list((run_dir / "checkpoints").glob(".tmp_*"))
    complete = train_mod.model_folders(run_dir)
    assert len(complete) >= 1 and not (run_dir / "model.zip").exists()
    assert train_mod.main(["--resume", str(run_dir)]) == 0
    assert json.loads((run_dir / "model.json").read_text())["timesteps"] >= 2000


def test_ctrl_c_twice_still_checkpoints_and_exits_130(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Two SIGINTs in a row (an impatient Ctrl-C Ctrl-C): no traceback, one complete
    checkpoint, exit 130."""
    real = train_mod.make_callback

    def impatient(*args, **kwargs):  # type: ignore[no-untyped-def]
        cb = real(*args, **kwargs)
        inner = cb._on_step

        def on_step() -> bool:
            if cb.model.num_timesteps >= 300:
                os.kill(os.getpid(), signal.SIGINT)
                os.kill(os.getpid(), signal.SIGINT)
            return inner()

        cb._on_step = on_step
        return cb

    monkeypatch.setattr(train_mod, "make_callback", impatient)
    run_dir = tmp_path / "run"
    assert train_mod.main(["--out", str(run_dir), "--total-timesteps", "2000", *SMALL_RUN]) == 130
    ((steps, folder),) = train_mod.model_folders(run_dir)
    assert 300 <= steps < 2000 and folder.parent.name == "checkpoints"


def test_a_run_resumed_from_another_folder_writes_only_into_its_own(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Started with a relative --out, resumed from elsewhere: TensorBoard logs,
    checkpoints and the final model all land in the run folder, none in the new cwd."""
    first, second = tmp_path / "a", tmp_path / "b"
    first.mkdir()
    second.mkdir()
    monkeypatch.chdir(first)
    argv = ["--out", "run", "--total-timesteps", "100", "--checkpoint-every", "50", *SMALL_RUN]
    assert train_mod.main(argv) == 0
    monkeypatch.chdir(second)
    assert train_mod.main(["--resume", str(first / "run"), "--total-timesteps", "250"]) == 0
    assert list(second.iterdir()) == []
    events = list((first / "run" / "tb").rglob("events.out.tfevents*"))
    assert len(events) == 2  # the first session's log and the resumed one's (SB3 continues run_0)


def test_a_run_stopped_before_its_first_checkpoint_can_be_resumed_from_step_0(
    tmp_path: Path, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    """Interrupted after its folder and config.json were written but before training:
    --resume trains it from step 0 (it could neither resume nor restart before)."""

    def interrupted(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt

    run_dir = tmp_path / "run"
    monkeypatch.setattr(train_mod, "build_model", interrupted)
    assert train_mod.main(["--out", str(run_dir), "--total-timesteps", "100", *SMALL_RUN]) == 130
    monkeypatch.undo()
    assert (run_dir / "config.json").exists() and not train_mod.model_folders(run_dir)
    assert train_mod.main(["--resume", str(run_dir)]) == 0
    assert json.loads((run_dir / "model.json").read_text())["timesteps"] >= 100


def test_resume_of_a_finished_run_keeps_its_final_model(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    """The final model counts: resuming a finished run reports it, retrains nothing and
    leaves model.zip as it was, even when the newest checkpoint is below the budget."""
    run_dir = tmp_path / "run"
    argv = ["--out", str(run_dir), "--total-timesteps", "260", "--checkpoint-every", "100", *SMALL_RUN]
    assert train_mod.main(argv) == 0
    newest_checkpoint = max(int(p.name.split("_")[1]) for p in (run_dir / "checkpoints").glob("step_*"))
    final = json.loads((run_dir / "model.json").read_text())["timesteps"]
    assert newest_checkpoint < 260 <= final
    before = (run_dir / "model.zip").read_bytes()
    capsys.readouterr()
    assert train_mod.main(["--resume", str(run_dir)]) == 0
    assert "has finished" in capsys.readouterr().out
    assert (run_dir / "model.zip").read_bytes() == before


def test_resume_falls_back_past_a_corrupt_newest_checkpoint(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    run_dir = tmp_path / "run"
    argv = ["--out", str(run_dir), "--total-timesteps", "260", "--checkpoint-every", "100", *SMALL_RUN]
    assert train_mod.main(argv) == 0
    for name in ("model.zip", "model.json", "vecnormalize.pkl"):  # the run as if cut before its end
        (run_dir / name).unlink()
    older, newest = sorted((run_dir / "checkpoints").glob("step_*"))
    (newest / "model.zip").write_bytes(b"garbage")
    (run_dir / "checkpoints" / "step_stray").mkdir()  # a stray folder is never taken for a model
    capsys.readouterr()
    assert train_mod.main(["--resume", str(run_dir), "--total-timesteps", "300"]) == 0
    err = capsys.readouterr().err
    assert f"cannot load {newest}" in err and f"from {older}" in err
    assert json.loads((run_dir / "model.json").read_text())["timesteps"] >= 300
    assert (run_dir / "checkpoints" / "step_stray").is_dir()  # pruning keeps what it did not write


def _field_docs() -> dict[str, str]:
    """The one-line docstring under each TrainConfig field (read from the source)."""
    import ast
    import inspect
    import itertools

    body = ast.parse(inspect.getsource(TrainConfig)).body[0].body  # type: ignore[attr-defined]
    return {
        node.target.id: str(nxt.value.value)
        for node, nxt in itertools.pairwise(body)
        if isinstance(node, ast.AnnAssign)
        and isinstance(nxt, ast.Expr)
        and isinstance(nxt.value, ast.Constant)
    }


def test_train_config_fields_are_documented_and_on_the_command_line() -> None:
    """Every TrainConfig field has a docstring and a --flag whose help is that docstring."""
    docs = _field_docs()
    actions = {a.dest: a for a in train_mod.build_parser()._actions}
    for name in TrainConfig.__dataclass_fields__:
        assert docs.get(name, "").strip(), f"TrainConfig.{name} has no one-line docstring"
        assert name in actions and actions[name].default is None
        assert actions[name].help.replace("%%", "%").startswith(docs[name]), name
    with pytest.raises(ValueError, match="scenario must be a preset"):
        TrainConfig(scenario="nope")
    with pytest.raises(ValueError, match="unknown TrainConfig"):
        TrainConfig.from_dict({"learning_rte": 1.0})


# ----------------------------------------------------------------------------- teams and evaluation


def test_mixed_team_runs_each_follower_on_its_own_policy(trained_run: Path) -> None:
    sc = make_scenario("rl")
    specs = describe_agents(sc)
    learned = LearnedPolicy.load(trained_run, specs)
    law, pd = BacksteppingController(specs, gains="rl"), PDController(specs)
    team = MixedTeam(specs, [learned, law, pd])
    obs = SyncVectorEnv(sc, num_envs=2).reset(seed=0)[0].astype(np.float64)
    team.reset(num_envs=2)
    tau = team(obs)
    fresh = [
        LearnedPolicy.load(trained_run, specs),
        BacksteppingController(specs, gains="rl"),
        PDController(specs),
    ]
    for i, member in enumerate(fresh):
        member.reset(num_envs=2)
        np.testing.assert_array_equal(tau[:, i], member(obs)[:, i])
    rollout = run(team, sc, num_envs=2, horizon=0.5, seed=1)
    assert np.all(np.isfinite(rollout.q)) and rollout.config["controller"] == "MixedTeam"
    with pytest.raises(ValueError, match="one policy per follower"):
        MixedTeam(specs, [law, pd])


def test_evaluate_cli_compares_laws_models_and_a_mixed_team(trained_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "eval"
    argv = [
        "--scenario", "rl", "--mass-mismatch", "0.3", "--seeds", "0", "1", "--horizon", "1.0",
        "--out", str(out), "--policy", "backstepping", "--policy", f"ppo={trained_run}",
        "--policy", f"team={trained_run},backstepping,pd",
    ]  # fmt: skip
    assert evaluate_mod.main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    assert list(results["policies"]) == ["backstepping", "ppo", "team"]
    assert len(results["policies"]["team"]["per_seed"]["rms_tracking"]) == 2
    assert results["policies"]["ppo"]["training"][0]["timesteps"] >= 60000
    table = (out / "table.md").read_text()
    assert "RMS tracking (rad)" in table and "| ppo |" in table
    assert (out / "errors.png").stat().st_size > 0
    assert evaluate_mod.main(argv) == 2  # the results folder is never overwritten
    assert evaluate_mod.main([*argv[:-1], str(tmp_path / "x"), "--policy", "nonsense"]) == 2


def test_evaluate_groups_runs_given_one_label_into_mean_and_std_over_runs(tmp_path: Path) -> None:
    """Two model folders of one configuration (they differ in their seed alone) under one
    label are two training runs: one row, runs = 2, mean ± std over the runs of each run's
    seed mean. (Two different laws under one label are refused: test_fault_injection.)"""
    pytest.importorskip("stable_baselines3")
    models = Path(__file__).resolve().parent.parent / "docs" / "models"
    runs = [str(models / "ppo_plain_s0"), str(models / "ppo_plain_s1")]
    out = tmp_path / "eval"
    argv = [
        "--scenario", "rl", "--seeds", "0", "1", "--horizon", "0.5", "--out", str(out), "--no-plot",
        "--policy", f"ppo={runs[0]}", "--policy", f"ppo={runs[1]}", "--policy", "backstepping",
    ]  # fmt: skip
    assert evaluate_mod.main(argv) == 0
    results = json.loads((out / "results.json").read_text())
    per_seed = results["policies"]["ppo"]["per_seed"]
    assert len(per_seed["rms_tracking"]) == 4 and len(results["policies"]["ppo"]["specs"]) == 2
    run_means = np.asarray(per_seed["rms_tracking"]).reshape(2, 2).mean(axis=1)
    row = next(line for line in (out / "table.md").read_text().splitlines() if line.startswith("| ppo |"))
    assert row.split(" | ")[1] == "2"
    assert row.split(" | ")[2] == f"{run_means.mean():.3g} ± {run_means.std():.2g}"
    same_twice = ["--scenario", "rl", "--out", str(tmp_path / "dup"), "--policy", "a=pd", "--policy", "a=pd"]
    assert evaluate_mod.main(same_twice) == 2  # one run given twice is not two runs


def test_importing_the_env_and_agents_does_not_import_sb3_or_torch() -> None:
    code = (
        "import sys, sync_env, agents, sync_env.agents.learned, sync_env.fronts.single_agent; "
        "bad = [m for m in ('stable_baselines3', 'torch') if m in sys.modules]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_vecnormalize_is_the_only_observation_transform(trained_run: Path) -> None:
    """The loaded policy normalises exactly as training did (same VecNormalize statistics)."""
    with open(trained_run / "vecnormalize.pkl", "rb") as fh:
        import pickle

        stats = pickle.load(fh)
    assert isinstance(stats, VecNormalize) and stats.norm_obs and not stats.norm_reward


def test_every_front_flags_an_unknown_reset_option_the_same_way() -> None:
    """PettingZoo's API test resets with options={"options": 1}, so the ParallelEnv must
    accept unknown options; the vector env and the SB3 adapter treat them alike: used
    options apply, the rest are listed in info["ignored_options"]."""
    from sync_env import parallel_env

    q = np.full((3, 2), 0.1)
    _, infos = parallel_env("rl").reset(seed=0, options={"q": q, "colour": "red"})
    assert all(info["ignored_options"] == ["colour"] for info in infos.values())
    vec = SyncVectorEnv("rl", num_envs=2)
    _, info = vec.reset(seed=0, options={"q": q, "colour": "red"})
    assert info["ignored_options"] == ["colour"] and np.allclose(vec.core.q, 0.1)
    adapter = SyncSB3VecEnv("rl", num_envs=1)
    adapter.set_options({"q": q, "colour": "red"})
    adapter.reset()
    assert np.allclose(adapter.core.q, 0.1)
    assert all(info["ignored_options"] == ["colour"] for info in adapter.reset_infos)
