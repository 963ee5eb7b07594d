"""Ray as the scale-out engine: RLlib training and the benchmark's records as Ray tasks,
on a local Ray instance (extra ``ray``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("ray")

from helpers import TINY_SUITE
from sync_env.baselines import benchmark, cli


def _records(folder: Path) -> dict[str, dict]:
    out = {}
    for p in (folder / "runs").glob("*.json"):
        record = json.loads(p.read_text())
        record.pop("wall_time_s")
        record.pop("digest", None)  # of every field, the wall time included
        out[p.name] = record
    return out


@pytest.mark.slow
def test_benchmark_records_as_ray_tasks_equal_the_process_records_and_resume(tmp_path: Path) -> None:
    suite = tmp_path / "suite.toml"
    suite.write_text(TINY_SUITE, encoding="utf-8")
    common = ["--suite", str(suite), "--no-progress", "--no-plots"]
    assert benchmark.main([*common, "--out", str(tmp_path / "proc")]) == 0
    assert benchmark.main([*common, "--out", str(tmp_path / "ray"), "--executor", "ray", "--jobs", "2"]) == 0
    proc, ray_ = _records(tmp_path / "proc"), _records(tmp_path / "ray")
    assert proc == ray_ and len(proc) == 8
    # resume: a lost record is redone, the others are read back
    victim = sorted((tmp_path / "ray" / "runs").glob("*.json"))[0]
    victim.unlink()
    assert benchmark.main([*common, "--out", str(tmp_path / "ray"), "--executor", "ray", "--jobs", "2"]) == 0
    assert _records(tmp_path / "ray") == proc

    def table(folder: Path) -> list[str]:  # the summary without its command and timing line
        return [ln for ln in (folder / "summary.md").read_text().splitlines() if "wall-clock" not in ln]

    assert table(tmp_path / "ray") == table(tmp_path / "proc")


def test_address_needs_the_ray_executor(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        benchmark.main(["--address", "auto", "--list"])
    assert "add --executor ray" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("policies", ["shared", "per-follower"])
def test_rllib_ppo_trains_two_iterations_with_two_env_runners(policies: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["train", "--engine", "rllib", "--out", str(out), "--policies", policies, "--iterations", "2"]
    assert cli.main([*argv, "--num-env-runners", "2", "--train-batch-size", "500", "--no-progress"]) == 0
    progress = json.loads((out / "progress.json").read_text())
    assert [row["iteration"] for row in progress] == [1, 2]
    assert progress[-1]["env_steps_sampled"] >= 1000
    returns = [row["episode_return_mean"] for row in progress]
    assert all(r is not None and r < 0 for r in returns)  # rewards are in [-1, 0] per agent-step
    assert (out / "checkpoint").is_dir() and any((out / "checkpoint").iterdir())
    config = json.loads((out / "config.json").read_text())
    assert config["engine"] == "rllib" and config["policies"] == policies
    assert cli.main([*argv, "--no-progress"]) == 2  # never overwrites a run
    table = tmp_path / "eval"
    evaluate = ["evaluate", "--policy", f"rllib={out}", "--horizon", "0.2", "--seeds", "0", "--no-plot"]
    assert cli.main([*evaluate, "--no-progress", "--out", str(table)]) == 0  # its checkpoint loads
    assert "| rllib | 1 |" in (table / "table.md").read_text()


# ----------------------------------------------------------------------------- RLlib runs in evaluate


def _rllib_run(folder: Path, policies: str) -> dict[str, object]:
    """A run folder laid out as sync-env train --engine rllib writes it, with untrained
    PPO modules (RLlib builds and saves them without a Ray instance)."""
    import torch
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from sync_env import parallel_env

    env = parallel_env("rl")
    agent = env.possible_agents[0]
    spec = RLModuleSpec(
        module_class=DefaultPPOTorchRLModule,
        observation_space=env.observation_space(agent),
        action_space=env.action_space(agent),
        model_config={"fcnet_hiddens": [16]},
    )
    names = ["shared"] if policies == "shared" else env.possible_agents
    modules = {}
    for i, name in enumerate(names):
        module = spec.build()
        with torch.no_grad():  # outputs that reach the clip at ±1
            for p in module.parameters():
                p.add_(0.3 * (i + 1))
        module.save_to_path(str(folder / "checkpoint" / "learner_group" / "learner" / "rl_module" / name))
        modules[name] = module
    (folder / "config.json").write_text(
        json.dumps({"engine": "rllib", "scenario": "rl", "policies": policies})
    )
    return modules


@pytest.mark.parametrize("policies", ["shared", "per-follower"])
def test_an_rllib_run_acts_as_rllib_s_env_runners_would(policies: str, tmp_path: Path) -> None:
    import numpy as np
    import torch
    from ray.rllib.utils.spaces.space_utils import unsquash_action
    from sync_env.agents.rllib_policy import RLlibPolicy

    from sync_env import parallel_env

    modules = _rllib_run(tmp_path, policies)
    env = parallel_env("rl")
    policy = RLlibPolicy.load(tmp_path, env.agent_specs.values())
    obs, _ = env.reset(seed=0)
    torques = policy.act(obs)
    for agent in env.possible_agents:
        module = modules["shared" if policies == "shared" else agent]
        with torch.no_grad():
            out = module.forward_inference({"obs": torch.as_tensor(obs[agent][None])})
        dist = module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
        want = unsquash_action(dist.to_deterministic().sample().numpy()[0], env.action_space(agent))
        np.testing.assert_allclose(torques[agent], want, rtol=1e-6, atol=1e-9)
    assert any(np.abs(t).max() == 50.0 for t in torques.values())  # the clip at the limit is exercised


def test_evaluate_takes_an_rllib_run_and_names_what_is_missing(tmp_path: Path) -> None:
    from sync_env.agents.learned import LearnedPolicy
    from sync_env.agents.rllib_policy import RLlibPolicy

    from sync_env import describe_agents, make_scenario

    run = tmp_path / "run"
    run.mkdir()
    _rllib_run(run, "shared")
    argv = ["evaluate", "--policy", f"rllib={run}", "--horizon", "0.1", "--seeds", "0", "--no-plot"]
    assert cli.main([*argv, "--no-progress", "--out", str(tmp_path / "e")]) == 0
    specs = describe_agents(make_scenario("rl"))
    with pytest.raises(ValueError, match=r"--engine rllib: load it with .*RLlibPolicy\.load"):
        LearnedPolicy.load(run, specs)
    stopped = tmp_path / "stopped"  # killed before its checkpoint was written
    stopped.mkdir()
    (stopped / "config.json").write_text(json.dumps({"engine": "rllib", "policies": "shared"}))
    with pytest.raises(FileNotFoundError, match=r"has no RLlib checkpoint .*let the run finish"):
        RLlibPolicy.load(stopped, specs)
    with pytest.raises(ValueError, match=r"observes vectors of shape \(48,\) .* 26 entries"):
        RLlibPolicy.load(run, describe_agents(make_scenario("paper")))
