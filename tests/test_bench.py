"""``sync-env bench``: it runs end to end with ``--quick``, writes its JSON, never
overwrites a result, and builds its figures correctly. No timing is asserted here:
performance figures belong to the benchmark's output, not to tests."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from sync_env.baselines import bench, cli


@pytest.mark.slow
def test_quick_bench_prints_the_table_and_saves_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--quick", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for section in ("[parallel]", "[vector]", "[stages]", "[controller]", "[scale]", "[targets]", "[glue]"):
        assert section in printed
    assert f"saved {out}" in printed
    record = json.loads(out.read_text(encoding="utf-8"))
    assert record["command"].startswith("sync-env bench --quick")
    machine = record["machine"]
    assert machine["cpu_count"] >= 1 and machine["versions"]["numpy"] == np.__version__
    assert "NUMBA_NUM_THREADS" in machine["threads"]
    rows = {r["name"]: r for r in record["rows"]}
    backends = ("numba", "numpy") if machine["jit"] == "numba kernels" else ("numpy",)
    for preset in ("paper", "rl"):
        for B in bench.QUICK.batches:
            for backend in backends:
                row = rows[f"{preset} B={B} {backend}: env-steps/s"]
                assert row["config"] == {
                    "preset": preset,
                    "num_envs": B,
                    "substeps": 1 if preset == "paper" else 10,
                    "backend": backend,
                }
                agent = rows[f"{preset} B={B} {backend}: agent-steps/s"]
                assert agent["value"] == pytest.approx(3 * row["value"])  # 3 followers per env
    for kind in ("ring", "random"):
        for m in bench.QUICK.scale_sizes:
            assert rows[f"{kind} m={m}: agent-steps/s"]["config"]["m"] == m
        assert rows[f"{kind} m={max(bench.QUICK.scale_sizes)}: peak memory while stepping"]["unit"] == "MiB"
    assert "backstepping B=1: agent-actions/s" in rows
    for r in record["rows"]:
        if r["section"] in ("targets", "glue"):  # unavailable rows are NaN; glue differences may be < 0
            continue
        assert math.isfinite(r["value"]), r["name"]
        if r["unit"] in ("steps/s", "env-steps/s", "agent-steps/s", "agent-actions/s", "µs", "s", "MiB", "x"):
            assert r["value"] > 0 or "remainder" in r["name"], r["name"]
    # a quick run judges no target: they are for the full sizes
    assert all(r["met"] is None for r in record["rows"] if r["section"] in ("vector", "scale", "targets"))
    keys = {r["config"].get("target_key") for r in record["rows"] if r["section"] == "targets"}
    assert keys >= set(bench.ISSUE13_TARGETS) - (
        {"bare_kernel_arm_steps_per_s"} if len(backends) == 1 else set()
    )


def test_bench_never_overwrites_a_result(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "earlier.json"
    out.write_text("{}", encoding="utf-8")
    assert bench.main(["--quick", "--out", str(out), "--no-progress"]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_text(encoding="utf-8") == "{}"


def test_default_output_is_timestamped() -> None:
    path = bench.default_out()
    assert path.parent == Path("results") / "bench"
    assert path.name.startswith("bench-") and path.suffix == ".json"


def test_ratios_pair_the_repeats_and_targets_judge_both_clocks() -> None:
    step = bench.Timing(wall=np.array([2.0, 4.0, 3.0]), cpu=np.array([1.0, 1.0, 1.0]))
    kernel = bench.Timing(wall=np.array([1.0, 4.0, 1.0]), cpu=np.array([1.0, 0.5, 1.0]))
    row = bench._ratio("vector", "r", step, kernel)
    assert row.value == 2.0  # median of (2, 1, 3), not median(step) / median(kernel) = 3
    assert row.cpu == 1.0 and row.spread == (1.0, 3.0)
    bench._check(row, 1.5, at_least=False)
    assert (row.met, row.met_cpu, row.target) == (False, True, "≤ 1.5")
    rate = bench._rate("vector", "rate", kernel, per_call=10.0, unit="env-steps/s")
    assert rate.value == 10.0 and rate.cpu == 10.0
    table = bench.format_table([row, rate])
    assert "wall MISSED, cpu met" in table and "[vector]" in table


def test_only_runs_the_chosen_sections(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "parallel.json"
    assert bench.main(["--quick", "--only", "jit,parallel", "--out", str(out), "--no-progress"]) == 0
    sections = {r["section"] for r in json.loads(out.read_text(encoding="utf-8"))["rows"]}
    assert sections == {"parallel"}


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--repeats", "0"], "argument --repeats: must be an integer >= 1"),
        (["--only", "vector,gpu"], "unknown section(s) ['gpu']"),
    ],
)
def test_bad_arguments_are_refused(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
