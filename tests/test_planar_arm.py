"""The n-link planar arm (sync_env.planar_arm): physics invariants, the two-link arm as
its n = 2 case, and the compiled step against the numpy one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sync_env.core import SyncCore
from sync_env.integrator import rk4_zoh
from sync_env.kernels import jit_unavailable_reason
from sync_env.leader import SinusoidLeader
from sync_env.planar_arm import PlanarArm, PlanarArmParams
from sync_env.robot import TWO_LINK_ARM, TwoLinkParams
from sync_env.scenario import make_scenario

needs_jit = pytest.mark.skipif(jit_unavailable_reason() is not None, reason=str(jit_unavailable_reason()))


def random_params(rng: np.random.Generator, n: int) -> PlanarArmParams:
    lengths = rng.uniform(0.2, 1.2, n)
    masses = rng.uniform(0.2, 2.0, n)
    return PlanarArmParams(
        masses=tuple(masses),
        lengths=tuple(lengths),
        com=tuple(lengths * rng.uniform(0.0, 1.0, n)),
        inertia=tuple(masses * lengths**2 * rng.uniform(0.0, 0.2, n)),
        armature=tuple(rng.uniform(0.0, 0.1, n)),
        g0=9.81,
    )


def arm_and_state(seed: int, n: int, batch: int = 3) -> tuple[PlanarArm, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    arm = PlanarArm(n)
    params = arm.stack_params(tuple(random_params(rng, n) for _ in range(batch)))
    return arm, params, rng.uniform(-np.pi, np.pi, (batch, n)), rng.normal(size=(batch, n))


sizes = st.integers(min_value=1, max_value=8)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, n=sizes)
def test_mass_matrix_is_symmetric_positive_definite(seed: int, n: int) -> None:
    arm, params, q, _ = arm_and_state(seed, n)
    M = arm.mass_matrix(q, params)
    assert M.shape == (3, n, n)
    np.testing.assert_allclose(M, np.swapaxes(M, -1, -2), rtol=0, atol=1e-12)
    assert np.linalg.eigvalsh(M).min() > 0


@settings(max_examples=30, deadline=None)
@given(seed=seeds, n=sizes)
def test_mdot_minus_2c_is_skew_symmetric(seed: int, n: int) -> None:
    arm, params, q, qd = arm_and_state(seed, n)
    h = 1e-6  # Ṁ along q̇ by central differences (error O(h²))
    m_dot = (arm.mass_matrix(q + h * qd, params) - arm.mass_matrix(q - h * qd, params)) / (2 * h)
    S = m_dot - 2 * arm.coriolis_matrix(q, qd, params)
    scale = np.abs(m_dot).max() + 1.0
    np.testing.assert_allclose(S + np.swapaxes(S, -1, -2), 0.0, atol=1e-7 * scale)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, n=sizes)
def test_coriolis_is_the_christoffel_term_and_gravity_the_potential_gradient(seed: int, n: int) -> None:
    """C q̇ = Ṁ q̇ − ∂T/∂q (Lagrange's equations) and g = ∂P/∂q, by central differences."""
    arm, params, q, qd = arm_and_state(seed, n)
    h, eye = 1e-6, np.eye(n)

    def kinetic(qq: np.ndarray) -> np.ndarray:
        return 0.5 * np.einsum("...i,...ij,...j->...", qd, arm.mass_matrix(qq, params), qd)

    dT = np.stack([(kinetic(q + h * eye[k]) - kinetic(q - h * eye[k])) / (2 * h) for k in range(n)], -1)
    dP = np.stack(
        [
            (arm.potential_energy(q + h * eye[k], params) - arm.potential_energy(q - h * eye[k], params))
            / (2 * h)
            for k in range(n)
        ],
        -1,
    )
    m_dot = (arm.mass_matrix(q + h * qd, params) - arm.mass_matrix(q - h * qd, params)) / (2 * h)
    c_qd = np.einsum("...ij,...j->...i", arm.coriolis_matrix(q, qd, params), qd)
    scale = 1.0 + np.abs(dT).max() + np.abs(c_qd).max()
    np.testing.assert_allclose(c_qd, np.einsum("...ij,...j->...i", m_dot, qd) - dT, atol=1e-6 * scale)
    np.testing.assert_allclose(arm.gravity(q, params), dP, atol=1e-6 * (1.0 + np.abs(dP).max()))


@settings(max_examples=20, deadline=None)
@given(seed=seeds, n=sizes)
def test_forward_dynamics_solves_the_equations_of_motion(seed: int, n: int) -> None:
    arm, params, q, qd = arm_and_state(seed, n)
    tau = np.random.default_rng(seed).normal(size=q.shape) * 5.0
    qdd = arm.forward_dynamics(q, qd, tau, params)
    lhs = np.einsum("...ij,...j->...i", arm.mass_matrix(q, params), qdd)
    rhs = tau - np.einsum("...ij,...j->...i", arm.coriolis_matrix(q, qd, params), qd) - arm.gravity(q, params)
    np.testing.assert_allclose(lhs, rhs, atol=1e-9 * (1.0 + np.abs(rhs).max()))


@pytest.mark.parametrize("n", [1, 3, 7])
def test_energy_is_conserved_without_torque(n: int) -> None:
    arm, params, q, qd = arm_and_state(n, n)
    q, qd = q[:, None], qd[:, None] * 0.5  # (B, 1, n)
    e0 = arm.energy(q, qd, params[:, None])
    for _ in range(200):  # 0.2 s of RK4 at 1 ms
        q, qd = rk4_zoh(arm, q, qd, np.zeros_like(q), params[:, None], 1e-3, 1)
    drift = np.abs(arm.energy(q, qd, params[:, None]) - e0).max()
    assert drift < 1e-6 * (1.0 + np.abs(e0).max())


def test_rk4_is_fourth_order() -> None:
    arm, params, q, qd = arm_and_state(5, 4, batch=1)
    q, qd, tau = q[None], qd[None], np.full((1, 1, 4), 0.3)

    def error(h: float) -> float:
        ref_q, _ = rk4_zoh(arm, q, qd, tau, params, 0.2, 400)
        got_q, _ = rk4_zoh(arm, q, qd, tau, params, 0.2, round(0.2 / h))
        return float(np.abs(got_q - ref_q).max())

    ratio = error(0.02) / error(0.01)
    assert 12.0 < ratio < 20.0, ratio  # 2⁴ = 16


def test_two_link_point_mass_arm_is_the_builtin_arm_to_machine_precision() -> None:
    rng = np.random.default_rng(3)
    arm = PlanarArm(2)
    for m1, m2, l1, l2 in [(1.0, 0.8, 1.0, 0.8), tuple(rng.uniform(0.3, 2.0, 4))]:
        ours = arm.stack_params((PlanarArmParams(masses=(m1, m2), lengths=(l1, l2)),))
        theirs = TWO_LINK_ARM.stack_params((TwoLinkParams(m1=m1, m2=m2, l1=l1, l2=l2),))
        q, qd, tau = (rng.uniform(-3, 3, (50, 2)) for _ in range(3))
        pairs = [
            (arm.mass_matrix(q, ours), TWO_LINK_ARM.mass_matrix(q, theirs)),
            (arm.coriolis_matrix(q, qd, ours), TWO_LINK_ARM.coriolis_matrix(q, qd, theirs)),
            (arm.gravity(q, ours), TWO_LINK_ARM.gravity(q, theirs)),
            (arm.forward_dynamics(q, qd, tau, ours), TWO_LINK_ARM.forward_dynamics(q, qd, tau, theirs)),
            (arm.energy(q, qd, ours), TWO_LINK_ARM.energy(q, qd, theirs)),
            (arm.forward_kinematics(q, ours), TWO_LINK_ARM.forward_kinematics(q, theirs)),
            (arm.reach(ours), TWO_LINK_ARM.reach(theirs)),
        ]
        for got, want in pairs:  # a few ulps of the largest entry (the summation order differs)
            np.testing.assert_allclose(
                got, want, rtol=0, atol=8 * np.finfo(float).eps * (1 + np.abs(want).max())
            )


def test_bad_parameters_are_rejected_with_a_clear_error() -> None:
    with pytest.raises(ValueError, match="lengths has 1 entries"):
        PlanarArmParams(masses=(1.0, 1.0), lengths=(1.0,))
    with pytest.raises(ValueError, match="masses entries must be finite and > 0"):
        PlanarArmParams(masses=(1.0, -1.0))
    with pytest.raises(ValueError, match="positive integer"):
        PlanarArm(0)
    with pytest.raises(ValueError, match="has 2 links but the model is PlanarArm"):
        PlanarArm(3).stack_params((PlanarArmParams(),))
    with pytest.raises(TypeError, match="PlanarArm needs PlanarArmParams"):
        PlanarArm(2).stack_params((TwoLinkParams(),))


def test_scaled_params_scale_mass_and_length() -> None:
    p = PlanarArmParams.uniform(3, mass=2.0, length=0.5, armature=0.1)
    s = p.scaled(mass_factor=2.0, length_factor=3.0)
    assert s.masses == (4.0,) * 3 and s.lengths == (1.5,) * 3 and s.com == (0.75,) * 3
    np.testing.assert_allclose(s.inertia, np.array(p.inertia) * 18.0)
    assert s.armature == p.armature


@needs_jit
@pytest.mark.parametrize(("n", "friction"), [(1, 0.0), (2, 0.0), (5, 0.0), (10, 0.0), (5, 0.3)])
def test_compiled_step_matches_numpy(n: int, friction: float) -> None:
    """The numba kernel (per-arm Cholesky) and the numpy step (batched LU) differ only in
    round-off: below 1e-12 rad after 200 control steps of a forced chain."""
    arm = PlanarArm(n)
    scenario = make_scenario(
        "planar10",
        model=arm,
        robots=(random_params(np.random.default_rng(n), n),),
        leader=SinusoidLeader(
            amplitude=(0.2,) * n, frequency=(0.3,) * n, phase=(0.0,) * n, offset=(0.0,) * n
        ),
        initial={"q": np.zeros(n), "qd": np.zeros(n), "q_spread": 0.3},
        torque_limit=5.0,
        substeps=2,
        friction={"coefficient": (friction,)},
    )
    cores = [SyncCore(scenario, num_envs=2, backend=b) for b in ("numba", "numpy")]
    tau = np.random.default_rng(0).normal(size=(200, 2, scenario.num_followers, n)) * 4.0
    results = []
    for core in cores:
        core.reset(seed=1)
        applied = [core.step(t).torque for t in tau]
        results.append((core.q.copy(), core.qd.copy(), np.array(applied)))
    assert cores[0]._model_advance is not None and cores[1]._model_advance is None
    np.testing.assert_allclose(results[0][0], results[1][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(results[0][1], results[1][1], rtol=0, atol=1e-10)
    np.testing.assert_array_equal(results[0][2], results[1][2])  # the same clipping
    assert np.abs(results[0][2]).max() == 5.0  # the limit was reached


@needs_jit
def test_compiled_step_with_friction_matches_the_friction_model() -> None:
    from sync_env.perturbations import FrictionModel

    arm, params, q, qd = arm_and_state(4, 4, batch=3)
    q, qd, tau = q[None], qd[None], np.full((1, 3, 4), 0.5)
    c = np.array([0.1, 0.4, 0.2, 0.3])
    want_q, want_qd = rk4_zoh(FrictionModel(arm, c), q, qd, tau, params, 2e-3, 2)
    got_q, got_qd, applied = np.empty_like(q), np.empty_like(q), np.empty_like(q)
    clipped, diverged = np.empty((1, 3), dtype=bool), np.empty(1, dtype=bool)
    arm.compiled_advance()(
        q,
        qd,
        tau,
        None,
        np.full(4, np.inf),
        params[None],
        1e-3,
        2,
        1e9,
        1e9,
        got_q,
        got_qd,
        applied,
        clipped,
        diverged,
        c,
    )
    np.testing.assert_allclose(got_q, want_q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got_qd, want_qd, rtol=0, atol=1e-11)
    assert not clipped.any() and not diverged.any()
    plain_q = np.empty_like(q)
    arm.compiled_advance()(
        q, qd, tau, None, np.full(4, np.inf), params[None], 1e-3, 2, 1e9, 1e9, plain_q, got_qd, applied,
        clipped, diverged,
    )  # fmt: skip
    assert np.abs(plain_q - got_q).max() > 1e-8  # friction changed the step


def test_planar10_preset_renders_frames() -> None:
    from sync_env.fronts.parallel_env import SyncParallelEnv

    env = SyncParallelEnv("planar10", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.min() < 128  # something was drawn on the white figure
    env.close()
