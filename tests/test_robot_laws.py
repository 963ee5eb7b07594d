"""The laws on models other than the two-link arm (issue 14 part 3), the robot presets
in ``sync-env reproduce --scenario`` and the robots benchmark suite."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sync_env.agents import BacksteppingController, PDController, RBFAdaptiveController
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

from sync_env.graph import ring
from sync_env.leader import SinusoidLeader
from sync_env.options import InitialState
from sync_env.planar_arm import PlanarArm, PlanarArmParams
from sync_env.scenario import Scenario, make_scenario
from sync_env.spec import describe_agents


def planar_network(n: int, horizon: float = 3.0) -> Scenario:
    return Scenario(
        name=f"planar{n}",
        graph=ring(3, pinned=[0]),
        robots=(PlanarArmParams.uniform(n, mass=1.0, length=0.4, armature=0.05),),
        model=PlanarArm(n),
        leader=SinusoidLeader(
            amplitude=(0.3,) * n,
            frequency=(0.2,) * n,
            phase=tuple(0.5 * k for k in range(n)),
            offset=(0.2,) * n,
        ),
        initial=InitialState(q=np.full(n, 0.2), qd=np.zeros(n), q_spread=0.1),
        dt=1e-3,
        horizon=horizon,
        torque_limit=1000.0,
    )


def test_backstepping_matrix_form_on_the_planar_two_link_arm_is_the_written_out_law() -> None:
    """The same law through the model interface (PlanarArm(2): matrix form) and written
    out for TwoLinkArm give the same torques along a closed-loop run."""
    builtin = make_scenario("paper", horizon=0.5)
    planar = builtin.replace(model=PlanarArm(2), robots=(PlanarArmParams(),))
    runs = [run(BacksteppingController(describe_agents(sc)), sc) for sc in (builtin, planar)]
    np.testing.assert_allclose(runs[1].tau, runs[0].tau, rtol=0, atol=1e-8 * np.abs(runs[0].tau).max())


def test_backstepping_synchronises_a_network_of_three_link_arms() -> None:
    sc = planar_network(3)
    r = run(BacksteppingController(describe_agents(sc), k=10.0, p=100.0, k_z=20.0), sc)
    track = metrics.network(metrics.tracking_error(r))[:, 0]
    assert track[0] > 0.05  # it starts off the leader
    assert track[-1] < 1e-3
    assert not r.diverged.any()


def test_pd_and_rbf_run_on_other_models() -> None:
    one, two = planar_network(1, horizon=1.0), planar_network(2, horizon=1.0)
    cases = [
        (one, PDController(describe_agents(one), kp=50.0, kd=2.0)),
        (two, RBFAdaptiveController(describe_agents(two), k=10.0, p=40.0, k_z=5.0)),
    ]
    for sc, controller in cases:
        r = run(controller, sc)
        assert r.tau.shape[-1] == sc.n_dof and np.isfinite(r.tau).all()
        assert not r.diverged.any()


def test_reproduce_ur5_writes_the_table_and_figures(tmp_path: Path) -> None:
    pytest.importorskip("pinocchio", reason="the urdf extra is not installed")
    from sync_env.baselines import reproduce

    out = tmp_path / "ur5"
    code = reproduce.main(
        [
            "--scenario",
            "ur5",
            "--horizon",
            "0.5",
            "--cases",
            "ur5-backstepping,ur5-pd",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    names = {p.name for p in out.iterdir()}
    assert {
        "table.md",
        "table.csv",
        "table.json",
        "ur5_controllers_compared.png",
        "ur5_joint_angles.png",
    } <= names
    rows = json.loads((out / "table.json").read_text())["rows"]
    assert [r["key"] for r in rows] == ["ur5-backstepping", "ur5-pd"]
    assert rows[0]["metrics"]["peak_torque"] <= 150.0  # the URDF's effort limit
    again = ["--scenario", "ur5", "--horizon", "0.05", "--cases", "ur5-pd", "--out", str(out), "--overwrite"]
    assert reproduce.main([*again, "--no-progress"]) == 0  # its own earlier output is replaced
    assert [r["key"] for r in json.loads((out / "table.json").read_text())["rows"]] == ["ur5-pd"]


def test_a_case_that_cannot_be_built_is_reported_not_run(tmp_path: Path) -> None:
    from sync_env.baselines import reproduce

    def refuse(specs: object) -> None:
        raise reproduce.CaseUnavailableError("too large for this test")

    case = reproduce.Case("big", "planar10", "refused law", refuse, scenario="planar10")
    ok = reproduce.Case(
        "pd", "planar10", "PD", lambda s: PDController(s, kp=200.0, kd=10.0), scenario="planar10"
    )
    skipped: dict[str, str] = {}
    rollouts = reproduce.run_cases([case, ok], 0.05, progress=False, skipped=skipped)
    assert set(rollouts) == {"pd"} and skipped == {"big": "too large for this test"}
    rows = reproduce.build_rows([case, ok], rollouts, skipped)
    table = reproduce.markdown_table(rows, reference=False)
    assert "refused law (not run: too large for this test)" in table
    assert "big" in reproduce.csv_table(rows)


def test_memory_cap_turns_an_oversized_allocation_into_memory_error() -> None:
    from sync_env.baselines import reproduce

    with pytest.raises(MemoryError), reproduce.memory_cap(2**28):
        np.ones(2**31)  # 16 GB
    np.ones(2**24)  # the cap is lifted afterwards


def test_robots_suite_loads_with_the_preset_models_parameters() -> None:
    pytest.importorskip("pinocchio", reason="the urdf extra is not installed")
    from sync_env.baselines.benchmark.suite import load_suite

    suite = load_suite("robots", quick=True)
    assert suite.scenario == "ur5"
    conditions = {c.name.split(":")[0]: c for c in suite.conditions}
    sc = suite.scenario_for(conditions["heterogeneous arms"])
    np.testing.assert_array_equal(sc.plant_params[:, 0], [1.0, 1.2, 0.8, 1.5])
    sc = suite.scenario_for(conditions["masses +30%, the laws' model nominal"])
    np.testing.assert_array_equal(sc.plant_params[:, 0], 1.3)
    np.testing.assert_array_equal(sc.nominal_params[:, 0], 1.0)
