"""URDF robots through Pinocchio (sync_env.urdf_model): a two-link URDF is the built-in
arm, the UR5's dynamics pass the physics checks, its limits reach the scenario, and the
ur5 preset steps, renders and pickles."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio", reason='the urdf extra (pip install "lagrangian-sync-env[urdf]") is missing')

from sync_env.integrator import rk4_zoh
from sync_env.robot import TWO_LINK_ARM, TwoLinkParams
from sync_env.urdf_model import URDFModel, URDFParams, resolve_urdf, urdf_bounds

TWO_LINK_URDF = """<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="link1">
    <inertial><origin xyz="{l1} 0 0"/><mass value="{m1}"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="link2">
    <inertial><origin xyz="{l2} 0 0"/><mass value="{m2}"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="tip"/>
  <!-- rotation about -y lifts +x towards +z (up): q is measured from the horizontal -->
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0"/><axis xyz="0 -1 0"/><limit lower="-3" upper="3" effort="{effort}" velocity="10"/>
  </joint>
  <joint name="elbow" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="{l1} 0 0"/><axis xyz="0 -1 0"/><limit lower="-2" upper="2" effort="{effort}" velocity="10"/>
  </joint>
  <joint name="tool" type="fixed"><parent link="link2"/><child link="tip"/><origin xyz="{l2} 0 0"/></joint>
</robot>
"""


@pytest.fixture(scope="module")
def ur5() -> URDFModel:
    return URDFModel("ur5")


def write_two_link(tmp_path: Path, m1: float, m2: float, l1: float, l2: float, effort: float = 80.0) -> Path:
    path = tmp_path / "two_link.urdf"
    path.write_text(TWO_LINK_URDF.format(m1=m1, m2=m2, l1=l1, l2=l2, effort=effort))
    return path


@pytest.mark.parametrize("values", [(1.0, 0.8, 1.0, 0.8), (0.5, 1.7, 0.6, 1.3)])
def test_two_link_urdf_is_the_builtin_arm(tmp_path: Path, values: tuple[float, ...]) -> None:
    m1, m2, l1, l2 = values
    model = URDFModel(write_two_link(tmp_path, *values))
    assert model.n_dof == 2
    ours = model.stack_params((URDFParams(),))
    theirs = TWO_LINK_ARM.stack_params((TwoLinkParams(m1=m1, m2=m2, l1=l1, l2=l2),))
    rng = np.random.default_rng(0)
    q, qd, tau = (rng.uniform(-2, 2, (20, 2)) for _ in range(3))
    pairs = [
        (model.mass_matrix(q, ours), TWO_LINK_ARM.mass_matrix(q, theirs)),
        (model.coriolis_matrix(q, qd, ours), TWO_LINK_ARM.coriolis_matrix(q, qd, theirs)),
        (model.gravity(q, ours), TWO_LINK_ARM.gravity(q, theirs)),
        (model.forward_dynamics(q, qd, tau, ours), TWO_LINK_ARM.forward_dynamics(q, qd, tau, theirs)),
        (model.energy(q, qd, ours), TWO_LINK_ARM.energy(q, qd, theirs)),
        (model.forward_kinematics(q, ours), TWO_LINK_ARM.forward_kinematics(q, theirs)),
        (model.reach(ours), TWO_LINK_ARM.reach(theirs)),
    ]
    for got, want in pairs:
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * (1 + np.abs(want).max()))


def test_mass_scale_and_gravity_parameters(tmp_path: Path) -> None:
    model = URDFModel(write_two_link(tmp_path, 1.0, 0.8, 1.0, 0.8))
    heavy = model.stack_params((URDFParams(mass_scale=2.0, g0=3.0),))
    theirs = TWO_LINK_ARM.stack_params((TwoLinkParams(m1=2.0, m2=1.6, g0=3.0),))
    q, qd, tau = np.array([[0.3, -0.7]]), np.array([[1.0, 0.5]]), np.array([[4.0, -2.0]])
    np.testing.assert_allclose(model.gravity(q, heavy), TWO_LINK_ARM.gravity(q, theirs), atol=1e-12)
    np.testing.assert_allclose(
        model.forward_dynamics(q, qd, tau, heavy),
        TWO_LINK_ARM.forward_dynamics(q, qd, tau, theirs),
        atol=1e-12,
    )


def test_ur5_energy_is_conserved_without_torque(ur5: URDFModel) -> None:
    params = ur5.stack_params((URDFParams(), URDFParams(mass_scale=1.3)))
    rng = np.random.default_rng(1)
    q, qd = rng.uniform(-2, 2, (1, 2, 6)), rng.normal(size=(1, 2, 6))
    e0 = ur5.energy(q, qd, params)
    for _ in range(300):  # 0.3 s at 1 ms
        q, qd = rk4_zoh(ur5, q, qd, np.zeros_like(q), params, 1e-3, 1)
    assert np.abs(ur5.energy(q, qd, params) - e0).max() < 1e-6 * (1 + np.abs(e0).max())


def test_ur5_mdot_minus_2c_is_skew_symmetric(ur5: URDFModel) -> None:
    params = ur5.stack_params((URDFParams(),))
    rng = np.random.default_rng(2)
    q, qd = rng.uniform(-3, 3, (5, 6)), rng.normal(size=(5, 6))
    M = ur5.mass_matrix(q, params)
    np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
    assert np.linalg.eigvalsh(M).min() > 0
    h = 1e-6
    m_dot = (ur5.mass_matrix(q + h * qd, params) - ur5.mass_matrix(q - h * qd, params)) / (2 * h)
    S = m_dot - 2 * ur5.coriolis_matrix(q, qd, params)
    np.testing.assert_allclose(S + np.swapaxes(S, -1, -2), 0.0, atol=1e-7 * (1 + np.abs(m_dot).max()))
    # and the forward dynamics solves M q̈ + C q̇ + g = τ
    tau = rng.normal(size=(5, 6)) * 10
    qdd = ur5.forward_dynamics(q, qd, tau, params)
    rhs = tau - np.einsum("...ij,...j->...i", ur5.coriolis_matrix(q, qd, params), qd) - ur5.gravity(q, params)
    np.testing.assert_allclose(
        np.einsum("...ij,...j->...i", M, qdd), rhs, atol=1e-9 * (1 + np.abs(rhs).max())
    )


def test_urdf_limits_feed_the_scenario(tmp_path: Path, ur5: URDFModel) -> None:
    from sync_env.scenario import make_scenario

    bounds = urdf_bounds(ur5)
    np.testing.assert_array_equal(ur5.effort_limit, [150, 150, 150, 28, 28, 28])
    assert bounds["torque_limit"] == (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # per joint
    assert bounds["position_limits"].shape == (2, 6)
    sc = make_scenario("ur5")
    assert sc.torque_limit == bounds["torque_limit"]
    np.testing.assert_array_equal(sc.position_limits, ur5.position_limits)
    q0 = sc.leader.evaluate(np.linspace(0, 60, 6001))[0]
    low, high = bounds["position_limits"]
    assert np.all(q0 > low) and np.all(q0 < high)  # the leader stays inside the joint limits
    two = URDFModel(write_two_link(tmp_path, 1.0, 0.8, 1.0, 0.8, effort=42.0))
    assert urdf_bounds(two)["torque_limit"] == (42.0, 42.0)
    np.testing.assert_array_equal(two.position_limits, [[-3, -2], [3, 2]])


def test_ur5_preset_steps_renders_and_pickles() -> None:
    from sync_env.fronts.parallel_env import SyncParallelEnv

    env = SyncParallelEnv("ur5", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert len(obs) == 4
    actions = {a: np.zeros(6, dtype=np.float32) for a in env.agents}
    env.step(actions)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.min() < 128
    axes = env._renderer._arms.ax  # the UR5 is drawn in its vertical x–z projection
    assert (axes.get_xlabel(), axes.get_ylabel()) == ("x [m]", "z [m]")
    clone = pickle.loads(pickle.dumps(env.core))
    np.testing.assert_array_equal(clone.q, env.core.q)
    assert clone.model == env.core.model
    env.close()


def test_ur5_backstepping_transient_stays_within_the_urdf_effort_limits(ur5: URDFModel) -> None:
    from sync_env.agents import BacksteppingController
    from sync_env.baselines.runner import run

    from sync_env.scenario import make_scenario
    from sync_env.spec import describe_agents

    sc = make_scenario("ur5")
    r = run(
        BacksteppingController(describe_agents(sc), gains="rl"), sc, horizon=0.5
    )  # the peaks are at the start
    peak = np.abs(r.tau).max(axis=(0, 1, 2))
    assert np.all(peak <= ur5.effort_limit), peak
    assert peak[3:].max() > 10.0  # the wrists do work: the bound is not vacuous


def test_resolve_urdf_explains_what_to_give() -> None:
    assert resolve_urdf("ur5").name == "ur5_robot.urdf"
    with pytest.raises(FileNotFoundError, match="give a file path"):
        resolve_urdf("no_such_robot")


def test_import_sync_env_does_not_import_pinocchio() -> None:
    code = "import sys, sync_env, sync_env.scenario; print('pinocchio' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
