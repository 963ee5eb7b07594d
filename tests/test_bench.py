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
    sections = (
        "[parallel]",
        "[vector]",
        "[stages]",
        "[controller]",
        "[scale]",
        "[targets]",
        "[glue]",
        "[issue23]",
    )
    for section in sections:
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
    keys23 = {r["config"].get("target_key") for r in record["rows"] if r["section"] == "issue23"}
    assert keys23 - {None} == set(bench.ISSUE23_TARGETS)  # every issue-23 target has its row
    for r in record["rows"]:
        if r["section"] in ("targets", "glue", "issue23"):  # unavailable rows are NaN; differences may be < 0
            continue
        assert math.isfinite(r["value"]), r["name"]
        if r["unit"] in ("steps/s", "env-steps/s", "agent-steps/s", "agent-actions/s", "µs", "s", "MiB", "x"):
            assert r["value"] > 0 or "remainder" in r["name"], r["name"]
    # a quick run judges no target: they are for the full sizes
    sections_judged = ("vector", "scale", "targets", "issue23")
    assert all(r["met"] is None for r in record["rows"] if r["section"] in sections_judged)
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
    step = bench.Timing(wall=np.array([2.0, 4.0, 3.0]), cpu=np.array([1.0, 1.2, 1.1]))
    kernel = bench.Timing(wall=np.array([1.0, 4.0, 1.0]), cpu=np.array([1.0, 0.9, 1.5]))
    row = bench._ratio("vector", "r", step, kernel)
    assert row.value == 2.0  # median of (2, 1, 3), not median(step) / median(kernel) = 3
    assert row.spread == (1.0, 3.0)
    # CPU time: each contender's least over the repeats (a neighbour only adds to it)
    assert row.cpu == pytest.approx(1.0 / 0.9)
    bench._check(row, 1.5, at_least=False)
    assert (row.met, row.met_cpu, row.target) == (False, True, "≤ 1.5")
    rate = bench._rate("vector", "rate", kernel, per_call=10.0, unit="env-steps/s")
    assert rate.value == 10.0 and rate.cpu == pytest.approx(10.0 / 0.9)
    table = bench.format_table([row, rate])
    assert "wall MISSED, cpu met" in table and "[vector]" in table
    # a threaded speed-up has no CPU-time figure (CPU time counts every thread)
    assert bench._ratio("targets", "threads", step, kernel, wall_only=True).cpu is None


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


def test_the_reference_kernel_agrees_with_ours() -> None:
    """The C reference that the kernel is measured against computes the same RK4 step
    (another implementation: to rounding, not bit for bit)."""
    from sync_env.baselines import kernel_bench

    from sync_env import kernels

    k = kernels.load()
    if k is None:
        pytest.skip("numba unavailable")
    rng = np.random.default_rng(0)
    B, m = 50, 3
    q, qd, tau = rng.uniform(-2, 2, (B, m, 2)), rng.uniform(-3, 3, (B, m, 2)), rng.uniform(-20, 20, (B, m, 2))
    params = np.array([[1.0, 0.8, 1.0, 0.8, 9.81]] * m)
    ref = kernel_bench.reference_kernel(q, qd, tau, params, 1e-3, 1, 256)
    if isinstance(ref, str):
        pytest.skip(ref)
    run, state = ref
    run()
    out = [np.empty_like(q), np.empty_like(q), np.empty_like(q), np.empty((B, m), bool), np.empty(B, bool)]
    k.advance_two_link(
        q, qd, tau, None, np.full(2, np.inf), params[None], 1e-3, 1, np.inf, np.inf, *out, None
    )
    ours = [out[0][..., 0], out[0][..., 1], out[1][..., 0], out[1][..., 1]]
    for a, b in zip(state, ours, strict=True):
        np.testing.assert_allclose(a, b.ravel(), rtol=0, atol=1e-13)
