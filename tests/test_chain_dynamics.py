"""The compiled chain dynamics (sync_env.chain_dynamics): without Pinocchio, a planar
chain is the planar arm, energy is conserved without torque and a constant torque's work
is τ·Δq, g is the potential's gradient and ½ q̇ᵀ M q̇ the kinetic energy; with Pinocchio,
the ABA, gravity and energies agree with Pinocchio's to round-off on random states, the
compiled advance with its RK4, and the ur5 env's 10 s episode with the numpy backend's."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sync_env import SyncCore, make_scenario
from sync_env import chain_dynamics as cd
from sync_env.planar_arm import PlanarArm, PlanarArmParams
from sync_env.reward import reward_terms

needs_jit = pytest.mark.needs_jit


def _has_pinocchio() -> bool:
    try:
        import pinocchio  # noqa: F401
    except ImportError:
        return False
    return True


needs_pin = pytest.mark.skipif(not _has_pinocchio(), reason="the urdf extra (pin) is not installed")


def planar_chain(p: PlanarArmParams) -> cd.Chain:
    """The planar arm as a chain: joints about −y (a positive angle lifts +x towards +z,
    against gravity along −z), links along x, each centre of mass on its link."""
    n = p.n_links
    translation = np.zeros((n, 3))
    translation[1:, 0] = p.lengths[:-1]
    com = np.zeros((n, 3))
    com[:, 0] = p.com  # type: ignore[index]
    inertia = np.array([np.diag([0.3 * i, i, 0.7 * i]) for i in p.inertia])  # type: ignore[union-attr]
    return cd.Chain(
        parent=np.arange(n) - 1, rotation=np.tile(np.eye(3), (n, 1, 1)), translation=translation,
        axis=np.tile([0.0, -1.0, 0.0], (n, 1)), prismatic=np.zeros(n, dtype=bool), mass=np.array(p.masses),
        com=com, inertia=inertia, armature=np.array(p.armature),
    )  # fmt: skip


def rotation(rng: np.random.Generator) -> np.ndarray:
    """A random rotation matrix (QR of a Gaussian matrix, det +1)."""
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def random_chain(rng: np.random.Generator, n: int) -> cd.Chain:
    """A random tree of n joints (some prismatic, axes unaligned) with random bodies."""
    axes = rng.normal(size=(n, 3))
    inertia = []
    for _ in range(n):
        A = rng.normal(size=(3, 3)) * 0.3
        inertia.append(A @ A.T + 0.05 * np.eye(3))
    return cd.Chain(
        parent=np.array([-1] + [int(rng.integers(-1, i)) for i in range(1, n)]),
        rotation=np.array([rotation(rng) for _ in range(n)]),
        translation=rng.normal(size=(n, 3)) * 0.4,
        axis=axes / np.linalg.norm(axes, axis=-1, keepdims=True),
        prismatic=rng.random(n) < 0.3,
        mass=rng.uniform(0.5, 3.0, n),
        com=rng.normal(size=(n, 3)) * 0.2,
        inertia=np.array(inertia),
        armature=rng.uniform(0.0, 0.1, n),
    )


def aba(packed: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, g0: float) -> np.ndarray:
    work = cd.scratch(packed.shape[0])
    out = np.empty(packed.shape[0])
    cd.chain_aba(packed, q, qd, tau, g0, work[0], work[1], work[2], work[3], out)
    return out


def gravity(packed: np.ndarray, q: np.ndarray, g0: float) -> np.ndarray:
    work = cd.scratch(packed.shape[0])
    out = np.empty(packed.shape[0])
    cd.chain_gravity(packed, q, g0, work[0], work[1], out)
    return out


def energy(packed: np.ndarray, q: np.ndarray, qd: np.ndarray, g0: float) -> tuple[float, float]:
    work = cd.scratch(packed.shape[0])
    return cd.chain_energy(packed, q, qd, g0, work[0], work[1], work[5])  # type: ignore[no-any-return]


Arrays = tuple[np.ndarray, np.ndarray]


def advance(packed: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, params: np.ndarray,
            h: float, substeps: int, friction: np.ndarray | None = None) -> Arrays:  # fmt: skip
    """The compiled advance on (B, m, n) joint arrays, no limits: (q, q̇) after ``substeps`` of h s."""
    built = cd.compiled()
    assert built is not None
    B, m, n = q.shape
    q_out, qd_out, applied = np.empty_like(q), np.empty_like(q), np.empty_like(q)
    clipped, diverged = np.empty((B, m), dtype=bool), np.empty(B, dtype=bool)
    built[0](packed, q, qd, tau, None, np.full(n, np.inf), params, h, substeps, 1e9, 1e9, q_out, qd_out,
             applied, clipped, diverged, friction)  # fmt: skip
    assert not diverged.any()
    return q_out, qd_out


def close(got: np.ndarray, want: np.ndarray, rel: float) -> None:
    """|got − want| ≤ rel · max|want| (relative to the vector's size, not entry by entry)."""
    assert np.max(np.abs(got - want)) <= rel * max(np.max(np.abs(want)), 1e-300), (got, want)


# ----------------------------------------------------------------------------- without Pinocchio


@pytest.mark.parametrize(("n", "seed"), [(1, 0), (3, 1), (10, 2)])
def test_a_planar_chain_is_the_planar_arm(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    params = PlanarArmParams(
        masses=tuple(rng.uniform(0.5, 2.0, n)), lengths=tuple(rng.uniform(0.2, 1.0, n)),
        com=tuple(rng.uniform(0.05, 0.2, n)), inertia=tuple(rng.uniform(0.0, 0.1, n)),
        armature=tuple(rng.uniform(0.0, 0.05, n)), g0=9.81,
    )  # fmt: skip
    arm, p = PlanarArm(n), PlanarArm(n).stack_params((params,))[0]
    packed = planar_chain(params).packed()
    for _ in range(5):
        q, qd, tau = rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(-5, 5, n)
        close(aba(packed, q, qd, tau, 9.81), arm.forward_dynamics(q, qd, tau, p), 1e-12)
        close(gravity(packed, q, 9.81), arm.gravity(q, p), 1e-12)
        kinetic, potential = energy(packed, q, qd, 9.81)
        assert kinetic + potential == pytest.approx(arm.energy(q, qd, p), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gravity_is_the_potential_gradient_and_kinetic_energy_half_qd_m_qd(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 5
    packed = random_chain(rng, n).packed()
    q, qd = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
    eps = 1e-6
    gradient = [
        (energy(packed, q + eps * e, qd, 9.81)[1] - energy(packed, q - eps * e, qd, 9.81)[1]) / (2 * eps)
        for e in np.eye(n)
    ]
    close(gravity(packed, q, 9.81), np.array(gradient), 1e-7)
    # M⁻¹'s columns are the ABA's q̈ for unit torques at rest without gravity
    inverse = np.array([aba(packed, q, np.zeros(n), e, 0.0) for e in np.eye(n)]).T
    np.testing.assert_allclose(inverse, inverse.T, rtol=0, atol=1e-12 * np.abs(inverse).max())
    M = np.linalg.inv(inverse)
    assert np.all(np.linalg.eigvalsh(0.5 * (M + M.T)) > 0)
    assert energy(packed, q, qd, 9.81)[0] == pytest.approx(0.5 * qd @ M @ qd, rel=1e-10)


@needs_jit
@pytest.mark.parametrize("seed", [0, 1])
def test_energy_is_conserved_without_torque_and_a_constant_torque_does_tau_dq_of_work(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 6
    packed = random_chain(rng, n).packed()
    q0, qd0 = rng.uniform(-1, 1, (1, 2, n)), rng.uniform(-1, 1, (1, 2, n))
    tau = np.stack([np.zeros(n), rng.uniform(-3, 3, n)])[None]  # arm 0 free, arm 1 driven
    params = np.array([[[1.0, 9.81], [1.0, 9.81]]])
    q, qd = advance(packed, q0, qd0, tau, params, 1e-4, 5000)  # 0.5 s
    before = [sum(energy(packed, q0[0, i], qd0[0, i], 9.81)) for i in range(2)]
    after = [sum(energy(packed, q[0, i], qd[0, i], 9.81)) for i in range(2)]
    assert np.abs(q - q0).max() > 0.1  # the arms moved
    assert after[0] == pytest.approx(before[0], rel=1e-9, abs=1e-9)
    work = float(tau[0, 1] @ (q[0, 1] - q0[0, 1]))
    assert abs(work) > 1e-2
    assert after[1] - before[1] == pytest.approx(work, rel=1e-8, abs=1e-9)


@needs_jit
def test_the_compiled_advance_is_the_python_rk4_and_scales_mass_and_gravity() -> None:
    rng = np.random.default_rng(3)
    n = 4
    packed = random_chain(rng, n).packed()
    q, qd, tau = rng.uniform(-1, 1, (2, 3, n)), rng.uniform(-1, 1, (2, 3, n)), rng.uniform(-2, 2, (2, 3, n))
    params = np.stack([rng.uniform(0.5, 2.0, (2, 3)), rng.uniform(0.0, 12.0, (2, 3))], axis=-1)
    friction = rng.uniform(0.0, 0.5, n)
    got_q, got_qd = advance(packed, q, qd, tau, params, 1e-3, 2, friction)
    work = cd.scratch(n)
    for b in range(2):
        for i in range(3):
            want_q, want_qd = np.empty(n), np.empty(n)
            s, g0 = params[b, i]
            state = (q[b, i], qd[b, i], tau[b, i])
            cd.rk4_chain(packed, *state, s, g0, 1e-3, 2, friction, work, want_q, want_qd)
            close(got_q[b, i], want_q, 1e-14)
            close(got_qd[b, i], want_qd, 1e-13)


def test_the_mass_scale_is_every_inertia_times_it() -> None:
    """ABA(τ/s) of a chain (what the advance integrates) is the ABA(τ) of the chain with
    every mass, inertia and armature × s."""
    rng = np.random.default_rng(4)
    chain = random_chain(rng, 5)
    s = 1.7
    fields = {name: getattr(chain, name) for name in cd.Chain.__dataclass_fields__}
    heavy = cd.Chain(**{**fields, **{k: s * fields[k] for k in ("mass", "inertia", "armature")}})
    q, qd, tau = rng.uniform(-1, 1, 5), rng.uniform(-1, 1, 5), rng.uniform(-2, 2, 5)
    close(aba(chain.packed(), q, qd, tau / s, 9.81), aba(heavy.packed(), q, qd, tau, 9.81), 1e-13)
    close(s * gravity(chain.packed(), q, 9.81), gravity(heavy.packed(), q, 9.81), 1e-14)


def test_a_bad_chain_is_rejected_naming_what_to_fix() -> None:
    good = random_chain(np.random.default_rng(0), 3)
    fields = {name: getattr(good, name) for name in cd.Chain.__dataclass_fields__}
    with pytest.raises(ValueError, match="parents before children"):
        cd.Chain(**{**fields, "parent": np.array([-1, 2, 0])})
    with pytest.raises(ValueError, match="unit vectors"):
        cd.Chain(**{**fields, "axis": 2.0 * good.axis})
    with pytest.raises(ValueError, match="rotation matrices"):
        cd.Chain(**{**fields, "rotation": 1.1 * good.rotation})
    with pytest.raises(ValueError, match="symmetric positive semi-definite"):
        cd.Chain(**{**fields, "inertia": -good.inertia})
    with pytest.raises(ValueError, match=r"Chain.com must be finite with shape \(3, 3\)"):
        cd.Chain(**{**fields, "com": np.zeros((3, 2))})


# ----------------------------------------------------------------------------- against Pinocchio


def _pinocchio_tree() -> object:
    """A Pinocchio model with every joint kind the chain takes, in a tree."""
    import pinocchio as pin

    rng = np.random.default_rng(7)
    model = pin.Model()
    kinds = [
        pin.JointModelRZ(), pin.JointModelRevoluteUnaligned(np.array([0.0, 0.6, 0.8])), pin.JointModelPX(),
        pin.JointModelRY(), pin.JointModelPrismaticUnaligned(np.array([0.6, 0.0, 0.8])), pin.JointModelRX(),
    ]  # fmt: skip
    parents = [0, 1, 2, 2, 1, 5]
    for k, (kind, parent) in enumerate(zip(kinds, parents, strict=True)):
        placement = pin.SE3(rotation(rng), rng.normal(size=3) * 0.3)
        joint = model.addJoint(parent, kind, placement, f"j{k}")
        A = rng.normal(size=(3, 3)) * 0.3
        body = pin.Inertia(rng.uniform(0.5, 3.0), rng.normal(size=3) * 0.2, A @ A.T + 0.05 * np.eye(3))
        model.appendBodyToJoint(joint, body, pin.SE3.Identity())
    model.armature = rng.uniform(0.0, 0.05, model.nv)
    return model


@needs_pin
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.sampled_from(["ur5", "tree"]),
    q=hnp.arrays(float, 6, elements=st.floats(-np.pi, np.pi)),
    qd=hnp.arrays(float, 6, elements=st.floats(-4.0, 4.0)),
    tau=hnp.arrays(float, 6, elements=st.floats(-60.0, 60.0)),
    g0=st.floats(0.0, 12.0),
)
def test_aba_gravity_and_energy_agree_with_pinocchio(
    which: str, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, g0: float
) -> None:
    import pinocchio as pin

    from sync_env.urdf_model import URDFModel, pinocchio_chain

    model = URDFModel("ur5")._model if which == "ur5" else _pinocchio_tree()
    model.gravity.linear = np.array([0.0, 0.0, -g0])
    data = model.createData()
    chain = pinocchio_chain(model)
    assert chain is not None
    packed = chain.packed()
    close(aba(packed, q, qd, tau, g0), pin.aba(model, data, q, qd, tau), 1e-12)
    if g0 > 0:
        close(gravity(packed, q, g0), pin.computeGeneralizedGravity(model, data, q), 1e-12)
    kinetic, potential = energy(packed, q, qd, g0)
    # ½ q̇ᵀ M q̇ with the CRBA's M (armature on its diagonal): Pinocchio 4.1's kinetic energy
    # differs from it when there is armature (17.4346 against 17.4379 J measured), so it is
    # the reference for ur5 (no armature) alone
    M = np.triu(pin.crba(model, data, q))
    assert kinetic == pytest.approx(0.5 * qd @ (M + np.triu(M, 1).T) @ qd, rel=1e-12, abs=1e-14)
    if which == "ur5":
        assert kinetic == pytest.approx(pin.computeKineticEnergy(model, data, q, qd), rel=1e-12, abs=1e-14)
    assert potential == pytest.approx(pin.computePotentialEnergy(model, data, q), rel=1e-12, abs=1e-12)


@needs_pin
@needs_jit
def test_ur5_compiled_advance_and_gravity_agree_with_the_pinocchio_rk4() -> None:
    from sync_env.integrator import rk4_zoh
    from sync_env.perturbations import FrictionModel
    from sync_env.urdf_model import URDFModel

    model = URDFModel("ur5")
    rng = np.random.default_rng(0)
    q, qd = rng.uniform(-3, 3, (2, 3, 6)), rng.uniform(-2, 2, (2, 3, 6))
    tau = rng.uniform(-30, 30, (2, 3, 6))
    params = np.stack([rng.uniform(0.7, 1.3, (2, 3)), rng.uniform(9.0, 10.0, (2, 3))], axis=-1)
    friction = np.array([0.5, 0.4, 0.3, 0.2, 0.1, 0.05])
    for c in (None, friction):
        plant = model if c is None else FrictionModel(model, c)
        want_q, want_qd = rk4_zoh(plant, q, qd, tau, params, 2e-3, 2)
        got_q, got_qd = advance(model._packed, q, qd, tau, params, 1e-3, 2, c)
        close(got_q, want_q, 1e-14)
        close(got_qd, want_qd, 1e-12)
    out = np.empty_like(q)
    model.compiled_gravity()(q, params, out)
    close(out, model.gravity(q, params), 1e-13)


@needs_pin
@needs_jit
@pytest.mark.slow
@pytest.mark.parametrize(
    ("obs_dtype", "q_tol", "reward_tol"), [(np.float64, 1e-12, 1e-9), (np.float32, 1e-7, 1e-5)]
)
def test_ur5_episode_on_the_compiled_chain_matches_the_pinocchio_backend(
    obs_dtype: type, q_tol: float, reward_tol: float
) -> None:
    """10 s of the ur5 preset under its backstepping law: the numba backend (the compiled
    chain) and the numpy backend (Pinocchio, the numba backend's dynamics before the chain)
    stay within ``q_tol`` rad, their rewards within ``reward_tol``. Measured: 4.4e-16 rad
    and 5.2e-13 with float64 observations; 7.6e-9 rad and 8.2e-7 with float32 ones (the
    default), whose rounding passes the state's last-bit differences on to the law's torques."""
    from sync_env.agents.registry import make_controller

    from sync_env.spec import describe_agents

    sc = make_scenario("ur5")
    runs = []
    for backend in ("numba", "numpy"):
        core = SyncCore(sc, num_envs=1, obs_dtype=obs_dtype, backend=backend)
        law = make_controller("backstepping", describe_agents(sc))
        obs = core.reset(seed=0)
        law.reset(num_envs=1)
        q, rewards = [], []
        for _ in range(sc.max_steps):
            result = core.step(law(obs))
            obs = result.obs
            q.append(core.q.copy())
            rewards.append(result.reward)
        runs.append((core, np.array(q), np.array(rewards)))
    (fast, q_fast, r_fast), (slow, q_slow, r_slow) = runs
    assert fast.plan.names["advance"] == "model kernel" and slow.plan.names["advance"] == "numpy RK4"
    assert len(q_fast) == 10_000
    np.testing.assert_allclose(q_fast, q_slow, rtol=0, atol=q_tol)
    np.testing.assert_allclose(r_fast, r_slow, rtol=0, atol=reward_tol)
    assert np.abs(q_slow[-1] - fast.leader()[0][:, None]).max() < 1e-5  # the followers track the leader


# ----------------------------------------------------------------------------- the reward path


@needs_jit
@pytest.mark.parametrize("preset", ["planar10", pytest.param("ur5", marks=needs_pin)])
def test_robot_rewards_run_compiled_on_the_numpy_formulas(preset: str) -> None:
    """planar10's and ur5's rewards go through the any-model kernel on the model's
    compiled static load: planar10's gravity is numpy's bits, so are its rewards; ur5's
    load is the chain's, within 1e-15 N·m relative of Pinocchio's."""
    core = SyncCore(make_scenario(preset), num_envs=2, backend="numba")
    core.reset(seed=3)
    stage = core.plan.rewards
    assert getattr(stage, "kernel", None) is core.kernels.any_model_rewards(core.n, core.nbr_index.shape[1])
    rng = np.random.default_rng(0)
    limit = np.asarray(core.torque_limit if core.torque_limit is not None else 10.0)
    spec = core.scenario.reward
    for _ in range(4):
        q_applied = core.q.copy()
        result = core.step(rng.uniform(-limit, limit, (2, core.m, core.n)))
        load = core.model.gravity(q_applied, core.plant_params)
        want = reward_terms(spec, core.q, core.leader()[0], result.torque, load, core.nbr_index,
                            core.nbr_weight, core.effort_normaliser, None)  # fmt: skip
        for name in ("tracking", "sync", "effort"):
            if preset == "planar10":
                np.testing.assert_array_equal(result.reward_terms[name], want[name], err_msg=name)
            else:
                np.testing.assert_allclose(result.reward_terms[name], want[name], rtol=1e-12, err_msg=name)
