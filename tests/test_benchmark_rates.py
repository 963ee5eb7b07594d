"""Convergence rates in the benchmark: the log-error fit (sync_env.baselines.metrics.decay_rate),
the laws' predicted rates (sync_env.baselines.benchmark.runner.predicted_rate) and the summary's
table of one against the other."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_SUITE
from sync_env.agents import BacksteppingController
from sync_env.agents.computed_torque import ComputedTorqueController
from sync_env.agents.pid import PIDController
from sync_env.baselines import metrics
from sync_env.baselines.benchmark import SuiteError, load_suite, report
from sync_env.baselines.benchmark.runner import predicted_rate
from sync_env.baselines.cli import main as cli_main
from sync_env.baselines.runner import run

import sync_env
from sync_env import graph

# ----------------------------------------------------------------------------- the fit


def test_the_fit_returns_the_rate_of_an_exponential_and_stops_at_the_floor():
    t = np.linspace(0.0, 10.0, 1001)
    fast_and_slow = 0.3 * np.exp(-20.0 * t) + 0.1 * np.exp(-2.0 * t)
    floored = np.maximum(fast_and_slow, 1e-7)  # a floor below RATE_FLOOR bends nothing
    err = np.stack([0.2 * np.exp(-3.0 * t), floored, np.full_like(t, 0.01)], axis=1)
    rate = metrics.decay_rate(t, err)
    assert rate[0] == pytest.approx(3.0, rel=1e-9)
    assert rate[1] == pytest.approx(2.0, rel=1e-3)  # the slow mode, once the fast one is gone
    assert rate[2] == pytest.approx(0.0, abs=1e-9)  # no decay: rate 0


def test_the_fit_is_nan_for_a_diverged_or_too_short_run_and_checks_its_arguments():
    t = np.linspace(0.0, 1.0, 101)
    diverged = np.exp(-t)
    diverged[50:] = np.nan
    instant = np.where(t < 0.05, 1.0, 1e-9)  # at the floor within 5 samples
    assert np.isnan(metrics.decay_rate(t, np.stack([diverged, instant], axis=1))).all()
    with pytest.raises(ValueError, match="floor must be > 0"):
        metrics.decay_rate(t, np.exp(-t), floor=0.0)
    with pytest.raises(ValueError, match="min_samples must be >= 2"):
        metrics.decay_rate(t, np.exp(-t), min_samples=1)


# ----------------------------------------------------------------------------- prediction


@pytest.mark.slow  # 10 s of a 10-follower network: ≈ 20 s
def test_backstepping_on_a_ring_decays_at_the_predicted_rate():
    """A ring of 10 with one pinned follower, 10 s: the graph's slow mode
    λmin(H)·(k + p/k_z) = 0.0522·45 = 2.35 1/s is well below the z-loop's k_z/λmax(M) = 5.0,
    so it governs; measured 2.45 1/s (4% above: the z-loop's finite speed). Within 10%."""
    sc = sync_env.make_scenario(
        "paper",
        graph=graph.ring(10, pinned=[0]),
        horizon=10.0,
        initial={"q": [0.0, 0.0], "q_spread": 0.35, "qd_spread": 0.0},
    )
    law = BacksteppingController(sync_env.describe_agents(sc))
    lam = float(np.linalg.eigvalsh(sc.graph.h_matrix)[0])
    predicted = predicted_rate(law, sc)
    assert predicted == pytest.approx(45.0 * lam)
    r = run(law, sc, seed=0, stride=10)
    measured = metrics.decay_rate(r.t, metrics.network(metrics.tracking_error(r)))[0]
    assert measured == pytest.approx(predicted, rel=0.1)


def test_the_predictions_of_each_kind_of_law():
    """On the paper graph backstepping's z-loop (k_z/λmax(M) = 20/3.98 1/s) is slower
    than its graph mode (13.7 1/s); measured there: 5.4 1/s. The computed-torque law
    gives its closed loop's rate; PID has none."""
    sc = sync_env.make_scenario("paper")
    specs = sync_env.describe_agents(sc)
    assert predicted_rate(BacksteppingController(specs), sc) == pytest.approx(20.0 / 3.975, rel=1e-3)
    ct = ComputedTorqueController(specs)
    assert predicted_rate(ct, sc) == pytest.approx(ct.convergence_rate(sc.graph.h_matrix))
    assert predicted_rate(PIDController(specs), sc) is None


# ----------------------------------------------------------------------------- the report


def test_the_summary_sets_measured_against_predicted_rates(tmp_path: Path):
    text = TINY_SUITE.replace("sync_tol = 0.5\n", 'sync_tol = 0.5\nrate_groups = ["conditions"]\n')
    suite_file = tmp_path / "suite.toml"
    suite_file.write_text(text)
    out = tmp_path / "out"
    assert (
        cli_main(["benchmark", "--suite", str(suite_file), "--out", str(out), "--no-progress", "--no-plots"])
        == 0
    )
    summary = (out / "summary.md").read_text()
    section = summary.split("## Convergence rate against the prediction")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| ideal |")]
    assert [row.split(" | ")[1] for row in rows] == ["bs"]  # PD has no prediction
    runs = json.loads((out / "runs.json").read_text())["runs"]
    bs = [r for r in runs if r["controller"] == "bs" and r["condition"] == "ideal"]
    # the row shows the records' prediction and the mean of their finite measured rates
    measured = [float(r["measured_rate_per_s"]) for r in bs]
    finite = [x for x in measured if np.isfinite(x)]
    cells = rows[0].split(" | ")
    assert cells[4] == report._g(bs[0]["predicted_rate_per_s"])
    assert cells[5].startswith(report._g(float(np.mean(finite))) if finite else "—")
    assert all(r["predicted_rate_per_s"] is None for r in runs if r["controller"] == "pd")
    no_table = tmp_path / "plain"
    (tmp_path / "plain.toml").write_text(TINY_SUITE)
    assert (
        cli_main(
            [
                "benchmark",
                "--suite",
                str(tmp_path / "plain.toml"),
                "--out",
                str(no_table),
                "--no-progress",
                "--no-plots",
            ]
        )
        == 0
    )
    assert "Convergence rate" not in (no_table / "summary.md").read_text()


def test_rate_groups_must_name_groups_of_the_suite(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY_SUITE.replace("sync_tol = 0.5\n", 'sync_tol = 0.5\nrate_groups = ["graph size"]\n'))
    with pytest.raises(SuiteError, match="rate_groups names unknown group"):
        load_suite(bad)
