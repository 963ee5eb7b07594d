"""Physics invariants of the two-link arm model, the RK4 integrator and the batched core.

The model is checked against things it was not written from: M against the kinetic
energy of the point masses (forward kinematics), g against the gradient of the
potential energy, and the Ṁ − 2C skew-symmetry that passivity-based laws rely on.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import rollout, run_steps
from hypothesis import given, settings
from hypothesis import strategies as st

from sync_env import TWO_LINK_ARM, SyncCore, TwoLinkParams, make_scenario
from sync_env.integrator import rk4_zoh

ARM = TWO_LINK_ARM
PAPER_PARAMS = np.array([1.0, 0.8, 1.0, 0.8, 9.81])  # m1, m2 [kg], l1, l2 [m], g0 [m/s²]

angles = st.floats(-2 * np.pi, 2 * np.pi)
speeds = st.floats(-20.0, 20.0)
joint_pair = st.tuples(angles, angles).map(np.array)
speed_pair = st.tuples(speeds, speeds).map(np.array)
# heterogeneous plants: masses 0.1–10 kg, lengths 0.1–3 m, gravity 0–20 m/s²
params_st = st.tuples(
    st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.floats(0.1, 3.0), st.floats(0.1, 3.0), st.floats(0.0, 20.0)
).map(np.array)


def random_params(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    lo = np.array([0.1, 0.1, 0.1, 0.1, 0.0])
    hi = np.array([10.0, 10.0, 3.0, 3.0, 20.0])
    return rng.uniform(lo, hi, (*shape, 5))


# ----------------------------------------------------------------------------- M


@settings(max_examples=200, deadline=None)
@given(q=joint_pair, params=params_st)
def test_mass_matrix_symmetric_positive_definite(q: np.ndarray, params: np.ndarray) -> None:
    M = ARM.mass_matrix(q, params)
    assert M.shape == (2, 2)
    assert M[0, 1] == M[1, 0]
    # det M = m2 l1² l2² (m1 + m2 sin² q2) > 0 and M11 > 0: positive definite
    assert np.linalg.eigvalsh(M).min() > 0
    m1, m2, l1, l2, _ = params
    det = m2 * l1**2 * l2**2 * (m1 + m2 * np.sin(q[1]) ** 2)
    assert np.linalg.det(M) == pytest.approx(det, rel=1e-9)


def test_mass_matrix_spd_over_many_samples(rng: np.random.Generator) -> None:
    q = rng.uniform(-np.pi, np.pi, (20_000, 3, 2))
    params = random_params(rng, (20_000, 3))
    M = ARM.mass_matrix(q, params)
    np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
    assert np.linalg.eigvalsh(M).min() > 0


def test_smallest_eigenvalue_of_paper_mass_matrix() -> None:
    """λ_min(M) over q2 for the paper's arm is smallest at the stretched-out pose q2 = 0,
    where M = [[3.592, 1.152], [1.152, 0.512]] kg·m² (closed form below)."""
    q2 = np.linspace(-np.pi, np.pi, 20_001)
    q = np.stack([np.zeros_like(q2), q2], -1)
    lam = np.linalg.eigvalsh(ARM.mass_matrix(q, PAPER_PARAMS))[:, 0]
    tr, det = 3.592 + 0.512, 3.592 * 0.512 - 1.152**2
    expected = (tr - np.sqrt(tr**2 - 4 * det)) / 2  # ≈ 0.1288 kg·m²
    assert lam.min() == pytest.approx(expected, rel=1e-9)
    assert abs(q2[lam.argmin()]) < 1e-3


@settings(max_examples=100, deadline=None)
@given(q=joint_pair, qd=speed_pair, params=params_st)
def test_mass_matrix_matches_kinetic_energy_of_the_point_masses(
    q: np.ndarray, qd: np.ndarray, params: np.ndarray
) -> None:
    # Cartesian velocities of elbow and tip by a central difference of the kinematics
    eps = 1e-6
    vel = (ARM.forward_kinematics(q + eps * qd, params) - ARM.forward_kinematics(q - eps * qd, params)) / (
        2 * eps
    )
    m1, m2 = params[0], params[1]
    kinetic = 0.5 * (m1 * vel[1] @ vel[1] + m2 * vel[2] @ vel[2])
    M = ARM.mass_matrix(q, params)
    assert 0.5 * qd @ M @ qd == pytest.approx(kinetic, rel=1e-6, abs=1e-8)


@settings(max_examples=100, deadline=None)
@given(q=joint_pair, params=params_st)
def test_gravity_is_gradient_of_potential_energy(q: np.ndarray, params: np.ndarray) -> None:
    eps = 1e-6
    grad = np.array(
        [
            (ARM.potential_energy(q + eps * e, params) - ARM.potential_energy(q - eps * e, params))
            / (2 * eps)
            for e in np.eye(2)
        ]
    )
    scale = params[4] * (params[0] + params[1]) * (params[2] + params[3]) + 1e-12
    np.testing.assert_allclose(ARM.gravity(q, params), grad, atol=1e-7 * scale)


# ----------------------------------------------------------------------------- C


@settings(max_examples=200, deadline=None)
@given(q=joint_pair, qd=speed_pair, params=params_st)
def test_mdot_minus_2c_is_skew_symmetric(q: np.ndarray, qd: np.ndarray, params: np.ndarray) -> None:
    # Ṁ = Σ_k ∂M/∂q_k q̇_k: a central difference of M along q̇ (error O(ε²) ≈ 1e-12 relative)
    eps = 1e-6
    Mdot = (ARM.mass_matrix(q + eps * qd, params) - ARM.mass_matrix(q - eps * qd, params)) / (2 * eps)
    N = Mdot - 2 * ARM.coriolis_matrix(q, qd, params)
    m2, l1, l2 = params[1], params[2], params[3]
    scale = m2 * l1 * l2 * (np.abs(qd).sum() + 1.0)  # size of the entries of C and Ṁ
    np.testing.assert_allclose(N + N.T, 0.0, atol=1e-6 * scale)
    # the property controllers use: q̇ᵀ(Ṁ − 2C)q̇ = 0
    assert qd @ N @ qd == pytest.approx(0.0, abs=1e-6 * scale * (qd @ qd + 1.0))


@settings(max_examples=200, deadline=None)
@given(q=joint_pair, qd=speed_pair, tau=speed_pair.map(lambda x: 10 * x), params=params_st)
def test_forward_dynamics_solves_the_equation_of_motion(
    q: np.ndarray, qd: np.ndarray, tau: np.ndarray, params: np.ndarray
) -> None:
    qdd = ARM.forward_dynamics(q, qd, tau, params)
    M, C, g = ARM.mass_matrix(q, params), ARM.coriolis_matrix(q, qd, params), ARM.gravity(q, params)
    lhs = M @ qdd + C @ qd + g
    scale = np.abs(tau).max() + np.abs(C @ qd).max() + np.abs(g).max() + np.abs(M @ qdd).max() + 1e-300
    cond = np.linalg.cond(M)  # an ill-conditioned M (a very light link 2) amplifies round-off
    np.testing.assert_allclose(lhs, tau, rtol=0, atol=1e-13 * cond * scale)


# ----------------------------------------------------------------------------- batching


def test_model_functions_batched_equal_per_sample(rng: np.random.Generator) -> None:
    N, m = 64, 3
    q = rng.uniform(-np.pi, np.pi, (N, m, 2))
    qd = rng.uniform(-5, 5, (N, m, 2))
    tau = rng.uniform(-50, 50, (N, m, 2))
    params = random_params(rng, (m,))  # (m, 5): broadcast over the batch axis
    batched = {
        "M": ARM.mass_matrix(q, params),
        "C": ARM.coriolis_matrix(q, qd, params),
        "g": ARM.gravity(q, params),
        "qdd": ARM.forward_dynamics(q, qd, tau, params),
        "E": ARM.energy(q, qd, params),
        "fk": ARM.forward_kinematics(q, params),
    }
    for b in range(N):
        for i in range(m):
            p = params[i]
            one = {
                "M": ARM.mass_matrix(q[b, i], p),
                "C": ARM.coriolis_matrix(q[b, i], qd[b, i], p),
                "g": ARM.gravity(q[b, i], p),
                "qdd": ARM.forward_dynamics(q[b, i], qd[b, i], tau[b, i], p),
                "E": ARM.energy(q[b, i], qd[b, i], p),
                "fk": ARM.forward_kinematics(q[b, i], p),
            }
            for key, value in one.items():
                # elementwise formulas agree bit for bit; the energy's einsum may sum in
                # another order for another shape, so allow a few ulps
                np.testing.assert_allclose(batched[key][b, i], value, rtol=4e-15, atol=0, err_msg=key)


def test_core_with_b_envs_equals_b_cores_of_one(rng: np.random.Generator) -> None:
    B = 4
    robots = (TwoLinkParams(), TwoLinkParams(m1=1.5, l2=0.6), TwoLinkParams(m2=0.5, l1=1.2))
    scenario = make_scenario("rl", robots=robots)
    batched = SyncCore(scenario, num_envs=B)
    batched.reset(seed=3)
    singles = [SyncCore(scenario, num_envs=1) for _ in range(B)]
    for b, core in enumerate(singles):
        core.reset(q=batched.q[b], qd=batched.qd[b])
    for _ in range(50):
        tau = rng.uniform(-60, 60, (B, 3, 2))  # some beyond the 50 N·m limit: clipping too
        res = batched.step(tau)
        for b, core in enumerate(singles):
            one = core.step(tau[b : b + 1])
            np.testing.assert_allclose(res.obs[b], one.obs[0], rtol=1e-15, atol=0)
            np.testing.assert_allclose(res.reward[b], one.reward[0], rtol=1e-15, atol=0)
            np.testing.assert_array_equal(res.clipped[b], one.clipped[0])
            np.testing.assert_allclose(batched.q[b], core.q[0], rtol=1e-15, atol=0)
            np.testing.assert_allclose(batched.qd[b], core.qd[0], rtol=1e-15, atol=0)
            assert res.terminated[b] == one.terminated[0] and res.truncated[b] == one.truncated[0]


def test_masked_reset_touches_only_the_masked_envs(rng: np.random.Generator) -> None:
    core = SyncCore(make_scenario("rl"), num_envs=4)
    core.reset(seed=0)
    run_steps(core, 20, lambda _: rng.uniform(-20, 20, (4, 3, 2)))
    q, qd, t = core.q.copy(), core.qd.copy(), core.t.copy()
    mask = np.array([False, True, False, True])
    obs = core.reset(mask=mask)
    keep = ~mask
    np.testing.assert_array_equal(core.q[keep], q[keep])
    np.testing.assert_array_equal(core.qd[keep], qd[keep])
    np.testing.assert_array_equal(core.t[keep], t[keep])
    np.testing.assert_array_equal(core.t[mask], 0.0)
    np.testing.assert_array_equal(core.steps[mask], 0)
    assert np.abs(core.q[mask]).max() <= core.scenario.initial.q_spread  # a fresh random start
    assert not np.array_equal(core.q[1], core.q[3])  # each env draws its own start
    np.testing.assert_array_equal(obs, core.observe())
    core.reset(mask=np.zeros(4, bool))  # an empty mask changes nothing
    np.testing.assert_array_equal(core.q[keep], q[keep])


# ----------------------------------------------------------------------------- energy


@pytest.mark.slow
def test_energy_conserved_without_torque_over_20_s() -> None:
    """Paper preset, τ = 0, 20 000 RK4 steps of 1 ms.

    RK4's energy error per unit time scales like h⁴; at h = 1 ms the measured worst
    |E(t) − E(0)| over the 20 s is ≈ 9.5e-8 J on follower energies of 5–10 J. The
    tolerance 1e-6 J keeps a 10x margin over that and is still far below what a wrong
    model gives: flipping the sign of C q̇ drifts by 48 J within 5 s.
    """
    scenario = make_scenario("paper")
    core = SyncCore(scenario, num_envs=1)
    core.reset()
    e0 = core.energy()
    worst = 0.0
    for res in rollout(core, scenario.max_steps):
        assert not res.terminated[0]
        worst = max(worst, float(np.abs(core.energy() - e0).max()))
    assert core.t[0] == pytest.approx(20.0)
    assert np.abs(core.qd).max() > 1.0  # the arms really swung (a double pendulum under gravity)
    assert worst < 1e-6  # J


def test_work_of_a_held_torque_equals_the_energy_change(rng: np.random.Generator) -> None:
    """With τ constant, E(T) − E(0) = ∫ q̇ᵀτ dt = τᵀ(q(T) − q(0)) exactly, so the torque
    enters the dynamics with the right sign and gain."""
    scenario = make_scenario("rl", initial={"q_spread": 0.3, "qd_spread": 0.3})
    core = SyncCore(scenario, num_envs=2)
    core.reset(seed=5)
    tau = rng.uniform(-20, 20, (2, 3, 2))
    e0, q0 = core.energy(), core.q.copy()
    for res in rollout(core, 50, tau):  # 0.5 s, slow enough to stay far under the speed bound
        assert not res.terminated.any()
    work = np.sum(tau * (core.q - q0), axis=-1)
    # RK4 at 1 ms leaves a relative error of ~1e-8 on this fast (hundreds of J) motion
    np.testing.assert_allclose(core.energy() - e0, work, rtol=1e-7, atol=1e-9)  # J
    assert np.abs(work).min() > 0.1  # the torque did real work


def test_rk4_is_fourth_order() -> None:
    """Halving the step divides the error at t = 0.5 s by ≈ 2⁴ (measured orders 4.01–4.06)."""
    q = np.deg2rad([[[20.0, 20.0], [10.0, 10.0], [-10.0, -10.0]]])
    qd = np.zeros_like(q)
    tau = np.full_like(q, 3.0)
    ref = rk4_zoh(ARM, q, qd, tau, PAPER_PARAMS, 0.5, 4096)[0]
    errors = [np.abs(rk4_zoh(ARM, q, qd, tau, PAPER_PARAMS, 0.5, k)[0] - ref).max() for k in (16, 32, 64)]
    orders = np.log2([errors[0] / errors[1], errors[1] / errors[2]])
    assert np.all((3.8 < orders) & (orders < 4.3)), orders


def test_substeps_split_the_control_period(rng: np.random.Generator) -> None:
    """dt = 10 ms with 10 substeps is the same physics as 10 steps of 1 ms."""
    coarse = SyncCore(make_scenario("paper", dt=0.01, substeps=10), num_envs=1)
    fine = SyncCore(make_scenario("paper"), num_envs=1)
    coarse.reset()
    fine.reset()
    for _ in range(20):
        tau = rng.uniform(-30, 30, (1, 3, 2))
        coarse.step(tau)
        run_steps(fine, 10, tau)
    np.testing.assert_allclose(coarse.q, fine.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(coarse.qd, fine.qd, rtol=0, atol=1e-11)
    assert coarse.t[0] == pytest.approx(fine.t[0])
