"""``sync-env rl-benchmark`` resumes run by run, and a BenchMARL actor runs as a team policy."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from sync_env.baselines import rl_benchmark


def _files(out: Path) -> list[Path]:
    return sorted((out / "runs").glob("*/*/seed_*.json"))


def test_rerun_skips_finished_runs_and_redoes_only_the_missing_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench"
    argv = ["--out", str(out), "--tasks", "nominal", "--only", "zero", "pd", "--episodes", "2"]
    assert rl_benchmark.main(argv) == 0
    files = _files(out)
    assert [p.relative_to(out / "runs").as_posix() for p in files] == [
        "nominal/pd/seed_0.json",
        "nominal/zero/seed_0.json",
    ]
    first = {p: p.read_text() for p in files}
    pd = json.loads(first[files[0]])
    assert len(pd["scores"]) == 2 and all(0.0 < s < 1.0 for s in pd["scores"])  # between zero and the law
    assert json.loads(first[files[1]])["scores"] == [0.0, 0.0]
    tables = (out / "tables.md").read_text()
    assert "| pd | 1 × 2 |" in tables and "Missing (row: seeds):" in tables  # the others: missing

    files[0].unlink()  # as if killed while pd ran: its file was never written
    capsys.readouterr()
    assert rl_benchmark.main(argv) == 0
    assert "2 runs, 1 already done, 1 to run" in capsys.readouterr().out
    assert files[1].read_text() == first[files[1]]  # the finished run was not redone
    assert json.loads(files[0].read_text())["scores"] == pd["scores"]  # the redone one is reproducible


def test_plan_lists_every_row_of_the_issue() -> None:
    runs = rl_benchmark.plan(rl_benchmark.PROFILES["full"], list(rl_benchmark.TASKS))
    labels = {(r.task, r.label) for r in runs}
    for task in rl_benchmark.TASKS:
        for name in rl_benchmark.SCRIPTED:
            assert (task, name) in labels
    for algo in ("mappo", "ippo", "masac", "iddpg"):
        for task in ("nominal", "mismatch"):
            assert (task, f"benchmarl-{algo}") in labels
    assert ("nominal", "sb3-ppo") in labels and ("nominal", "sb3-mappo") in labels
    assert any(r.task == "graph" and r.train_task == "nominal-aggregated" for r in runs)  # generalisation
    assert len({r.key for r in runs}) == len(runs)  # one result file per run


def test_unknown_row_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert rl_benchmark.main(["--out", str(tmp_path / "x"), "--only", "nope", "--plan"]) == 2
    assert "unknown rows ['nope']" in capsys.readouterr().err


@pytest.mark.slow
def test_benchmarl_actor_drives_the_runner(tmp_path: Path) -> None:
    pytest.importorskip("benchmarl")
    import warnings

    from sync_env.baselines.rl_benchmarl import THIRD_PARTY_WARNINGS, BenchmarlBudget, train_benchmarl
    from sync_env.baselines.runner import run

    from sync_env import make_scenario

    warnings.simplefilter("error")  # importing torchrl puts a "once" filter in front of pytest's
    for message, category in THIRD_PARTY_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)
    budget = BenchmarlBudget(
        frames=200, frames_per_batch=200, n_envs=2, minibatch_size=100, minibatch_iters=1
    )
    policy, info = train_benchmarl("mappo", {"horizon": 0.5}, 0, budget, tmp_path / "m")
    assert info["frames"] == 200 and (tmp_path / "m" / "policy_state_dict.pt").is_file()
    sc = make_scenario("rl", horizon=0.5)
    a = run(policy, sc, num_envs=2, seed=3)
    b = run(policy, sc, num_envs=2, seed=3)
    np.testing.assert_array_equal(a.tau, b.tau)  # deterministic actions
    assert a.tau.shape == (50, 2, 3, 2) and np.all(np.abs(a.tau) <= 50.0)
    assert policy.fast is not None  # the MLP path, checked against TensorDict's at construction
    x = np.random.default_rng(1).normal(size=(2, 3, policy._obs_dim()))
    np.testing.assert_allclose(policy(x), policy._slow(x), atol=1e-4)
    assert policy(np.zeros((2, 10, policy._obs_dim()))).shape == (2, 10, 2)  # any number of followers


def test_evaluate_scores_policies_on_a_benchmark_task(tmp_path: Path) -> None:
    from sync_env.baselines import evaluate

    out = tmp_path / "ev"
    argv = ["--rl-task", "nominal", "--rl-episodes", "2", "--policy", "backstepping", "--policy", "pd"]
    assert evaluate.main([*argv, "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    np.testing.assert_allclose(results["policies"]["backstepping"]["scores"], 1.0)  # the reference itself
    assert all(0.0 < s < 1.0 for s in results["policies"]["pd"]["scores"])
    assert "| backstepping | 1.000 [1.000, 1.000] | yes |" in (out / "table.md").read_text()
    assert evaluate.main([*argv, "--out", str(out)]) == 2  # never overwritten


def test_a_training_scored_on_two_tasks_is_trained_once() -> None:
    runs = rl_benchmark.plan(rl_benchmark.PROFILES["standard"], ["nominal", "mismatch"])
    mappo = [r for r in runs if r.label == "sb3-mappo" and r.seed == 0]
    assert {r.task for r in mappo} == {"nominal", "mismatch"}
    out = Path("/out")
    assert len({r.train_folder(out) for r in mappo}) == 1  # the mismatch run reloads the nominal model
    fps = {"sb3-mappo": {"frames_per_cpu_s": 1000.0}}
    costs = dict((r.key, c) for r, c in rl_benchmark.estimate(mappo, fps, eval_cpu_s=10.0))
    assert costs["nominal/sb3-mappo/seed_0"] == pytest.approx(1_000_000 / 1000.0 + 10.0)
    assert costs["mismatch/sb3-mappo/seed_0"] == 10.0
    assert rl_benchmark._preset("mismatch") == "rl-mismatch" and rl_benchmark._preset("nominal") == "rl"


def test_kendall_tau_and_the_targets_lines() -> None:
    assert rl_benchmark.kendall_tau([3, 2, 1], [30, 20, 10]) == pytest.approx(1.0)
    assert rl_benchmark.kendall_tau([3, 2, 1], [10, 20, 30]) == pytest.approx(-1.0)
    assert rl_benchmark.kendall_tau([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(4 / 6)

    def row(steady: float, iqm: float, ci: tuple[float, float]) -> dict:
        return {"steady_median_rad": steady, "score_iqm": iqm, "ci95": list(ci), "runs": 5}

    summary = {
        "nominal": {"backstepping": row(1e-4, 1.0, (1.0, 1.0)), "sb3-x": row(2.9e-4, 0.9, (0.88, 0.92))},
        "mismatch": {"backstepping": row(3e-2, 0.44, (0.41, 0.47)), "sb3-x": row(1e-3, 0.46, (0.45, 0.5))},
    }
    text = "\n".join(rl_benchmark.targets(summary))
    assert "sb3-x, 5 runs) tracks at 2.90×" in text and "**met**" in text
    assert "(target: above it, CIs apart): **not met**" in text  # 0.45 is inside backstepping's CI


@pytest.mark.parametrize(
    "folder", sorted(p.name for p in rl_benchmark.COMMITTED_MODELS.iterdir() if p.is_dir())
)
def test_every_committed_model_loads_and_acts(folder: str) -> None:
    """The committed models were saved before the package moved to sync_env.agents: their
    pickled class paths (agents.central_critic) must not decide whether they load."""
    pytest.importorskip("stable_baselines3")
    from sync_env.agents.learned import LearnedPolicy

    from sync_env import describe_agents, make_scenario, parallel_env

    model = json.loads((rl_benchmark.COMMITTED_MODELS / folder / "model.json").read_text())
    scenario = make_scenario(model["train_config"]["scenario"])
    policy = LearnedPolicy.load(rl_benchmark.COMMITTED_MODELS / folder, describe_agents(scenario))
    env = parallel_env(scenario)
    obs, _ = env.reset(seed=0)
    actions = policy.act(obs)
    assert set(actions) == set(env.agents)
    assert all(np.all(np.isfinite(a)) for a in actions.values())


def test_a_run_file_made_with_other_settings_is_set_aside_and_redone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench"
    argv = ["--out", str(out), "--tasks", "nominal", "--only", "zero", "--episodes", "2"]
    assert rl_benchmark.main(argv) == 0
    path = out / "runs" / "nominal" / "zero" / "seed_0.json"
    record = json.loads(path.read_text())
    record["run"]["options"] = {"frames": 1}  # as if another profile had made it
    path.write_text(json.dumps(record))
    capsys.readouterr()
    assert rl_benchmark.main([*argv, "--plan"]) == 0  # the plan calls it stale, not done
    assert capsys.readouterr().out.startswith("stale  nominal/zero/seed_0 ")
    assert rl_benchmark.main(argv) == 0
    said = capsys.readouterr().out
    assert (
        "nominal/zero/seed_0: its file was made with other settings; set aside as seed_0.stale-0.json" in said
    )
    assert "1 runs, 0 already done, 1 to run" in said
    assert json.loads((path.parent / "seed_0.stale-0.json").read_text())["run"]["options"] == {"frames": 1}
    assert json.loads(path.read_text())["run"]["options"] == {}
    assert "| zero | 1 × 2 |" in (out / "tables.md").read_text()  # the set-aside file is not read


def test_rank_agreement_counts_diverged_rows_as_worst_and_refuses_nan() -> None:
    inf = float("inf")
    # scores (IQM) against minus the median error: two rows fully diverged tie in both
    assert rl_benchmark.kendall_tau([1.0, 0.5, -1.0, -1.0], [-1e-4, -1e-2, -inf, -inf]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="NaN"):
        rl_benchmark.kendall_tau([1.0, 0.0], [float("nan"), 1.0])


def test_two_instances_on_one_folder_skip_each_others_runs_and_keep_both_results(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "bench"
    argv = ["--out", str(out), "--tasks", "nominal", "--only", "zero", "pd", "--episodes", "2"]
    real = rl_benchmark.execute
    runs = {r.label: r for r in rl_benchmark.plan(rl_benchmark.PROFILES["quick"], ["nominal"])}

    def execute_and_meanwhile_the_other_instance_finishes_zero(run, *args, **kwargs):  # type: ignore[no-untyped-def]
        result = real(run, *args, **kwargs)
        if run.label == "pd":
            real(runs["zero"], *args, **kwargs)  # the other instance, between our two runs
        return result

    monkeypatch.setattr(rl_benchmark, "execute", execute_and_meanwhile_the_other_instance_finishes_zero)
    assert rl_benchmark.main(argv) == 0
    said = capsys.readouterr().out
    assert "[2/2] nominal/zero/seed_0: done meanwhile by another instance, skipped" in said
    # a run both instances finished: the first file stays, the second result is kept beside it
    zero = out / "runs" / "nominal" / "zero" / "seed_0.json"
    first = zero.read_text()
    real(runs["zero"], out, 2)
    assert zero.read_text() == first
    assert json.loads((zero.parent / "seed_0.duplicate-0.json").read_text())["scores"] == [0.0, 0.0]
    assert "another instance wrote this run meanwhile; this result is seed_0.duplicate-0.json" in (
        capsys.readouterr().out
    )


def test_a_benchmarl_training_whose_policy_acts_with_nan_is_a_result_at_the_floor(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("benchmarl")
    from sync_env.baselines import rl_benchmarl

    from sync_env.fronts.vector_env import SyncVectorEnv

    def unstable_training(*args: object, **kwargs: object) -> None:
        env = SyncVectorEnv("rl", num_envs=2)  # what the collector does with a NaN policy
        env.reset(seed=0)
        env.step(np.full((2, 3, 2), np.nan))

    monkeypatch.setattr(rl_benchmarl, "train_benchmarl", unstable_training)
    out = tmp_path / "bench"
    run = rl_benchmark.Run(
        "nominal", "benchmarl-mappo", "benchmarl", 0, "nominal", {"algorithm": "mappo", "frames": 10}
    )
    result = rl_benchmark.execute(run, out, episodes=2)
    assert "non-finite torques during training (torque batch is not finite" in result["training"]["failed"]
    assert result["scores"] == [rl_benchmark.scoring.SCORE_FLOOR] * 2
    assert all(e["diverged"] == 1.0 for e in result["episodes"])
    assert json.loads(run.result_path(out).read_text())["training"]["frames"] is None
    capsys.readouterr()
    assert rl_benchmark.main(["--out", str(out), "--report-only"]) == 0
    tables = (out / "tables.md").read_text()
    assert "| benchmarl-mappo | 1 × 2 | -1.000 [-1.000, -1.000] | no | — | — | — | 2/2 | — |" in tables
    assert "Trainings that failed" in tables and "benchmarl-mappo seed 0." in tables


def test_a_model_scored_on_two_tasks_shows_its_training_cpu_time_on_both(tmp_path: Path) -> None:
    def result(task: str, cpu: float) -> dict[str, object]:
        run = rl_benchmark.Run(task, "sb3-ppo", "sb3", 0, "nominal", {})
        episodes = [{"seed": 10_000, "steady": 1e-3, "transient": 0.1, "return": -300.0, "diverged": 0.0}]
        training = {
            "frames": 1000,
            "train_wall_s": 9.0,
            "train_cpu_s": cpu,
            "model": "train/nominal/sb3-ppo/seed_0",
        }
        return {"run": asdict(run), "episodes": episodes, "scores": [0.8], "training": training}

    # the mismatch run only reloaded the model (an old file recorded that reload's 0 CPU-s)
    text = rl_benchmark.report(tmp_path, [result("nominal", 250.0), result("mismatch", 0.0)])
    rows = [line for line in text.splitlines() if line.startswith("| sb3-ppo |")]
    assert len(rows) == 2 and all(row.endswith("| 1,000 | 250 | 9 |") for row in rows)


def test_benchmarl_frames_replace_the_profile_s_budget(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--out", str(tmp_path / "b"), "--profile", "full", "--only", "benchmarl-masac", "--plan"]
    assert rl_benchmark.main([*argv, "--benchmarl-frames", "masac=500000", "mappo=7"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("todo   nominal/benchmarl-masac/seed_0 ") and "frames   500,000" in lines[0]
    assert len(lines) == 11  # 5 seeds x (nominal, mismatch), then the total
    assert rl_benchmark.main([*argv, "--benchmarl-seeds", "3"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 7  # 3 seeds x 2 tasks, then the total
    assert rl_benchmark.main([*argv, "--min-seed", "3", "--max-seed", "4"]) == 0
    assert [line.split()[1] for line in capsys.readouterr().out.splitlines()[:-1]] == [
        "nominal/benchmarl-masac/seed_3",
        "mismatch/benchmarl-masac/seed_3",
    ]
    with pytest.raises(SystemExit):
        rl_benchmark.main([*argv, "--benchmarl-frames", "sac=5"])
    assert "give ALGO=FRAMES with ALGO one of ['iddpg', 'ippo', 'mappo', 'masac'], got 'sac=5'" in (
        capsys.readouterr().err
    )


def test_a_trained_benchmarl_policy_that_acts_with_nan_scores_the_floor(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("benchmarl")
    from sync_env.baselines import rl_benchmarl

    def nan_policy(obs: np.ndarray) -> np.ndarray:  # what NaN weights after the last update give
        return np.full((*obs.shape[:2], 2), np.nan)

    info = {"frames": 10, "iterations": 1, "final_train_return": -1.0}
    monkeypatch.setattr(rl_benchmarl, "train_benchmarl", lambda *args, **kwargs: (nan_policy, info))
    run = rl_benchmark.Run(
        "nominal", "benchmarl-ippo", "benchmarl", 1, "nominal", {"algorithm": "ippo", "frames": 10}
    )
    result = rl_benchmark.execute(run, tmp_path / "bench", episodes=2)
    assert result["training"]["failed"].startswith("the trained policy acted with non-finite torques (")
    assert result["training"]["frames"] == 10  # it trained; its policy is what failed
    assert result["scores"] == [rl_benchmark.scoring.SCORE_FLOOR] * 2
