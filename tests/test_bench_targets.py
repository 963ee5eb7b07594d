"""``sync-env bench``'s issue-13 target table: the flop count and the derived peak, how
rows are judged (only at the issue's sizes), the row that says a feature is missing,
and the B = 1 glue profile. No timing is asserted."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from sync_env.baselines import bench

from sync_env import kernels

# a plan small enough for the fast tier: one repeat of a few calls each
TINY = replace(
    bench.QUICK, repeats=1, budget=0.001, target_batch=4, target_m=20, star_m=8, rbf_batch=2, small_batch=2
)


def test_flop_count_and_peak_are_derived_as_documented() -> None:
    assert bench.FLOPS_ARITHMETIC == 188
    assert bench.FLOPS_PER_ARM_STEP == 188 + 16 * 17.5 == 468
    peak = bench.Peak(mhz=2600.0, lanes=8, fma=True, fma_ports=2, cores=2)
    assert peak.flops_per_core == pytest.approx(83.2e9)
    assert peak.arm_steps_per_s(1) == pytest.approx(83.2e9 / 468)  # ≈ 178M, the issue's 180M
    assert peak.arm_steps_per_s(2) == pytest.approx(2 * peak.arm_steps_per_s(1))
    assert "83.2 GFLOP/s per core" in peak.describe() and "not measured" in peak.describe()
    assert bench.Peak(2000.0, 4, False, 2, 1).flops_per_core == pytest.approx(16e9)


def test_peak_note_gives_the_fractions() -> None:
    row = bench.Row("targets", "r", 1e6, "env-steps/s")
    peak = bench.Peak(2600.0, 8, True, 2, 2)
    bench._peak_note(row, 30.0, peak)  # 30 arm-steps per env-step
    assert row.config["arm_steps_per_s"] == 30e6
    assert row.config["peak_fraction"]["1_core"] == pytest.approx(30e6 / peak.arm_steps_per_s(1))
    assert "of 1-core peak" in row.note and "of 2-core" in row.note


def test_rows_are_judged_only_at_the_issue_sizes() -> None:
    assert bench.FULL.judged and not bench.QUICK.judged
    row = bench._judge(
        bench.Row("targets", "r", 70e3, "steps/s", cpu=50e3), "parallel_paper_steps_per_s", bench.FULL
    )
    assert (row.met, row.met_cpu, row.target) == (True, False, "≥ 60,000")
    quick = bench._judge(
        bench.Row("targets", "r", 70e3, "steps/s"), "parallel_paper_steps_per_s", bench.QUICK
    )
    assert quick.met is None and quick.target == "≥ 60,000" and "not judged" in quick.note
    # a figure that could not be measured is a missed target, not a pass
    nan = bench._judge(bench.Row("targets", "r", float("nan"), "ms"), "star_aggregated_step_ms", bench.FULL)
    assert nan.met is False
    table = bench.format_table([row, quick, nan])
    assert "wall met, cpu MISSED" in table and "not judged" in table


def test_the_aggregated_star_row_says_when_the_mode_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bench, "_has_scenario_field", lambda name: False)
    padded, aggregated = bench._target_star(TINY)
    assert padded.unit == "ms" and padded.value > 0 and padded.config["neighbour_obs"] == "padded"
    assert math.isnan(aggregated.value) and "not available" in aggregated.note
    assert aggregated.config["target_key"] == "star_aggregated_step_ms"


def test_every_target_row_is_printed() -> None:
    rows = bench.bench_targets(TINY)
    keys = [r.config.get("target_key") for r in rows]
    expected = set(bench.ISSUE13_TARGETS)
    assert expected <= set(keys)
    assert all(r.met is None for r in rows)  # tiny sizes: nothing judged
    assert rows[-1].name == "peak assumed"
    for r in rows:
        if r.config.get("target_key") and r.unit in (
            "env-steps/s",
            "steps/s",
            "agent-steps/s",
            "arm-steps/s",
        ):
            assert "arm_steps_per_s" in r.config, r.name
    threads = [r for r in rows if r.config.get("target_key", "").startswith("threads")]
    assert all("load average" in r.note or "numba" in r.note for r in threads)
    printed = bench.format_table(rows)
    for r in rows:
        assert r.name in printed


def test_glue_profile_covers_the_step() -> None:
    rows = {r.name.split(": ", 1)[1]: r for r in bench.bench_glue(TINY)}
    stages = ["whole step", "action dict -> torques", "core step", "core advance", "core rewards"]
    stages += ["core observations", "core leader", "front dicts and infos"]
    stages += ["core bookkeeping (core step minus its stages)", "in sequence (whole minus its three parts)"]
    for stage in stages:
        assert rows[stage].unit == "µs"
    assert all(np.isfinite(r.value) for r in rows.values())
    if kernels.jit_unavailable_reason() is None:
        assert rows["whole step / RK4 kernel"].unit == "x"
