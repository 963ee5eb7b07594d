"""The robots benchmark suite (``sync-env benchmark --suite robots``): its laws, and an
RBF network named in a suite (``network = "leader-structured"``) placed on the run's
scenario's leader."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_SUITE as TINY
from sync_env.agents.rbf import RBFAdaptiveController
from sync_env.baselines.benchmark import SuiteError, load_suite, runner

RBF_ON_THE_LEADER = """
[controllers.rbf]
class = "rbf"
network = "leader-structured"
"""
LEADERS = """
[[conditions]]
name = "small leader"
overrides = { leader = { kind = "sinusoid", amplitude = [0.2, 0.1], frequency = [1.0, 1.0] } }

[[conditions]]
name = "large leader"
overrides = { leader = { kind = "sinusoid", amplitude = [0.6, 0.3], frequency = [1.0, 1.0] } }
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "suite.toml"
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def q_axes(controller: RBFAdaptiveController) -> np.ndarray:
    """Each joint's basis span [first, last centre] (rad), (n, 2), of a joint-basis
    structured network: the blocks' Gaussian (non-linear) q dimensions."""
    spans: dict[int, tuple[float, float]] = {}
    for block in controller.network.blocks:
        for d, axis, linear in zip(block.dims, block.axes, block.linear, strict=True):
            if not linear:
                spans[d] = (float(axis[0]), float(axis[-1]))
    return np.array([spans[d] for d in sorted(spans)])


def test_robots_suite_has_the_missing_laws_with_reproduce_s_rbf() -> None:
    pytest.importorskip("pinocchio", reason="the urdf extra is not installed")
    from sync_env.baselines.reproduce import UR5_RBF_COMPOSITE

    suite = load_suite("robots", quick=True)
    assert set(suite.controllers) == {"backstepping", "pd", "pid", "computed_torque", "rbf", "rbf_filtered"}
    assert suite.controllers["pid"].target == "sync_env.agents.pid:PIDController"
    target = "sync_env.agents.computed_torque:ComputedTorqueController"
    assert suite.controllers["computed_torque"].target == target
    rbf = suite.controllers["rbf"]
    assert rbf.target == "sync_env.agents.rbf:RBFAdaptiveController"
    # the law `sync-env reproduce --scenario ur5` runs: the same gains and learning
    assert rbf.options == {"network": "leader-structured", **UR5_RBF_COMPOSITE}
    ideal = next(c for c in suite.conditions if c.name == "ideal")
    controller = rbf.build(suite.scenario_for(ideal))
    assert isinstance(controller, RBFAdaptiveController)
    assert controller.network.num_features == 126  # 3n(1 + n), n = 6


def test_a_leader_network_is_placed_on_each_run_s_own_leader(tmp_path: Path) -> None:
    suite = load_suite(write(tmp_path, TINY + RBF_ON_THE_LEADER + LEADERS))
    spans = {}
    for cond in suite.conditions:
        if cond.name.endswith("leader"):
            scenario = suite.scenario_for(cond)
            q, _, _ = scenario.leader.evaluate(np.arange(0.0, scenario.horizon + 1e-9, 0.01))
            spans[cond.name] = q_axes(suite.controllers["rbf"].build(scenario))
            # the basis spans the leader's range over the run, 0.2 rad wider each side
            np.testing.assert_allclose(spans[cond.name][:, 0], q.min(0) - 0.2)
            np.testing.assert_allclose(spans[cond.name][:, 1], q.max(0) + 0.2)
    assert np.all(spans["large leader"][:, 1] > spans["small leader"][:, 1])
    # the record keys the name with the scenario it is placed on: the two runs differ
    keys = {r.condition.name: r.key for r in suite.runs() if r.controller.name == "rbf" and r.seed == 0}
    assert keys["small leader"] != keys["large leader"]


def test_a_preset_network_name_still_passes_through(tmp_path: Path) -> None:
    suite = load_suite(write(tmp_path, TINY + RBF_ON_THE_LEADER.replace("leader-structured", "working")))
    ideal = next(c for c in suite.conditions if c.name == "ideal")
    controller = suite.controllers["rbf"].build(suite.scenario_for(ideal))
    assert controller.network.num_features == 178  # the working network for n = 2


@pytest.mark.parametrize("network", ['"leader-structure"', '"grid"', "3"])
def test_an_unknown_network_is_a_clear_error(tmp_path: Path, network: str) -> None:
    text = TINY + RBF_ON_THE_LEADER.replace('"leader-structured"', network)
    with pytest.raises(
        SuiteError,
        match=r"\[controllers.rbf\] network .* is neither an RBF network preset \['full', 'paper', "
        r"'structured', 'ur5', 'working'\] nor a network placed on the scenario's leader \['leader', "
        r"'leader-structured'\]",
    ):
        load_suite(write(tmp_path, text))


@pytest.mark.slow
def test_quick_robots_suite_runs_the_rbf_law_on_its_leader_network() -> None:
    pytest.importorskip("pinocchio", reason="the urdf extra is not installed")
    suite = load_suite("robots", quick=True)
    spec = next(r for r in suite.runs() if r.controller.name == "rbf" and r.condition.name == "ideal")
    record = runner.execute(spec)
    assert record["controller_config"]["network"]["num_features"] == 126
    assert np.isnan(float(record["diverged_at"]))  # "nan": never diverged
    assert record["metrics"]["tracking_max_after_0.2s"] < 0.2  # rad; starts ≤ 0.2 rad off
