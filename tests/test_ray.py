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
