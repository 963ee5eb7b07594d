"""The vectorised advance kernel (issue 13, parts 1, 2, 4).

- the polynomial sincos against libm over the range the kernels see, and its
  non-finite inputs staying non-finite;
- numba and numpy evaluate the same sincos bit for bit;
- viscous friction and disturbances run in the compiled kernel, bit for bit the numpy
  path's (``FrictionModel`` through ``rk4_zoh``);
- the threaded kernel gives the serial kernel's bits at 1 and 2 threads.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sync_env import SyncCore, kernels, make_scenario
from sync_env.integrator import rk4_two_link, rk4_zoh
from sync_env.perturbations import FrictionModel, NoiseDisturbance, StepDisturbance, ViscousFriction
from sync_env.robot import SINCOS_EXACT_RANGE, TWO_LINK_ARM, sincos

SINCOS_ABS_TOL = 2.0**-52  # the docstring's measured maximum is 2⁻⁵³; one more bit of slack


@settings(max_examples=400, deadline=None)
@given(st.floats(-2100.0, 2100.0, allow_nan=False))
def test_sincos_matches_libm_over_the_position_bound(x: float) -> None:
    s, c = sincos(np.float64(x))
    assert abs(s - math.sin(x)) <= SINCOS_ABS_TOL
    assert abs(c - math.cos(x)) <= SINCOS_ABS_TOL


@settings(max_examples=200, deadline=None)
@given(st.floats(-SINCOS_EXACT_RANGE, SINCOS_EXACT_RANGE, allow_nan=False))
def test_sincos_matches_libm_over_its_exact_range(x: float) -> None:
    s, c = sincos(np.float64(x))
    assert abs(s - math.sin(x)) <= SINCOS_ABS_TOL
    assert abs(c - math.cos(x)) <= SINCOS_ABS_TOL


def test_sincos_dense_grid_and_identity() -> None:
    x = np.linspace(-2100.0, 2100.0, 400_001)
    s, c = sincos(x)
    ref_s = np.array([math.sin(v) for v in x[::50]])
    ref_c = np.array([math.cos(v) for v in x[::50]])
    assert np.abs(s[::50] - ref_s).max() <= SINCOS_ABS_TOL
    assert np.abs(c[::50] - ref_c).max() <= SINCOS_ABS_TOL
    assert np.abs(s * s + c * c - 1.0).max() <= 4 * 2.0**-52


def test_sincos_of_non_finite_is_nan() -> None:
    with np.errstate(all="ignore"):
        s, c = sincos(np.array([np.nan, np.inf, -np.inf]))
    assert np.isnan(s).all() and np.isnan(c).all()


@pytest.mark.needs_jit
def test_sincos_numba_equals_numpy_bit_for_bit(rng: np.random.Generator) -> None:
    import numba

    assert kernels.load() is not None
    compiled = numba.njit(error_model="numpy")(
        sincos.__wrapped__ if hasattr(sincos, "__wrapped__") else sincos
    )

    @numba.njit(error_model="numpy")
    def loop(x, s, c):  # type: ignore[no-untyped-def]
        for i in range(x.shape[0]):
            s[i], c[i] = compiled(x[i])

    x = np.concatenate([rng.uniform(-2100, 2100, 5000), rng.uniform(-1, 1, 1000), [0.0, -0.0, 1e5, -1e5]])
    s, c = np.empty_like(x), np.empty_like(x)
    loop(x, s, c)
    ref_s, ref_c = sincos(x)
    assert np.array_equal(s, ref_s) and np.array_equal(c, ref_c)


def test_rk4_two_link_with_friction_equals_friction_model_bit_for_bit(rng: np.random.Generator) -> None:
    B, m, h, substeps = 4, 3, 1e-3, 5
    q, qd = rng.uniform(-2, 2, (B, m, 2)), rng.uniform(-3, 3, (B, m, 2))
    tau = rng.uniform(-20, 20, (B, m, 2))
    params = np.array([[1.0, 0.8, 1.0, 0.8, 9.81]] * m)
    model = FrictionModel(TWO_LINK_ARM, (0.3, 0.7))
    want_q, want_qd = rk4_zoh(model, q, qd, tau, params, h * substeps, substeps)
    p = [params[..., k] for k in range(5)]
    got = rk4_two_link(
        *(q[..., 0], q[..., 1], qd[..., 0], qd[..., 1], tau[..., 0], tau[..., 1]), *p, h, substeps, 0.3, 0.7
    )
    assert np.array_equal(np.stack(got[:2], -1), want_q)
    assert np.array_equal(np.stack(got[2:], -1), want_qd)


def _run(scenario, backend: str, B: int, steps: int, seed: int = 3):  # type: ignore[no-untyped-def]
    core = SyncCore(scenario, B, backend=backend)
    core.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        res = core.step(rng.uniform(-30, 30, (B, core.m, core.n)))
        out.append((core.q.copy(), core.qd.copy(), res.reward.copy(), res.terminated.copy()))
    return out


@pytest.mark.needs_jit
@pytest.mark.parametrize(
    "options",
    [
        {"friction": ViscousFriction((0.5,))},
        {
            "friction": ViscousFriction((0.2, 1.5)),
            "disturbances": (StepDisturbance((2.0,)), NoiseDisturbance()),
        },
    ],
    ids=["friction", "friction+disturbances"],
)
def test_friction_runs_compiled_and_equals_numpy_bit_for_bit(options: dict) -> None:
    scenario = make_scenario("rl", horizon=0.2, **options)
    core = SyncCore(scenario, 2, backend="numba")
    assert core._fused_rk4 and core._friction is not None  # the compiled path, not rk4_zoh
    fast, slow = _run(scenario, "numba", 3, 12), _run(scenario, "numpy", 3, 12)
    for (q, qd, reward, done), (q_, qd_, reward_, done_) in zip(fast, slow, strict=True):
        assert np.array_equal(q, q_) and np.array_equal(qd, qd_) and np.array_equal(done, done_)
        np.testing.assert_array_equal(reward, reward_)  # both use fastmath.log1p


@pytest.mark.needs_jit
def test_friction_dissipates_energy_in_the_compiled_kernel() -> None:
    scenario = make_scenario("paper", friction=ViscousFriction((2.0,)))
    core = SyncCore(scenario, 1, backend="numba")
    core.reset(seed=0, q=np.full((3, 2), 0.5), qd=np.full((3, 2), 2.0))
    hold = core.model.gravity(core.q, core.plant_params)  # gravity compensation at the start only
    e0 = core.energy()
    for _ in range(50):
        core.step(np.zeros((1, 3, 2)) + 0 * hold)
    frictionless = SyncCore(make_scenario("paper"), 1, backend="numba")
    frictionless.reset(seed=0, q=np.full((3, 2), 0.5), qd=np.full((3, 2), 2.0))
    for _ in range(50):
        frictionless.step(np.zeros((1, 3, 2)))
    lost, kept = e0 - core.energy(), e0 - frictionless.energy()
    assert (lost > 1e-3).all() and (np.abs(kept) < 1e-6).all()


@pytest.mark.needs_jit
@pytest.mark.parametrize("substeps", [1, 10])
def test_threaded_kernel_is_bit_identical_at_any_thread_count(
    substeps: int, rng: np.random.Generator
) -> None:
    import numba

    k = kernels.load()
    assert k is not None
    B, m = 700, 3  # several ARM_BLOCKs, the last one partial
    q, qd, tau = rng.uniform(-2, 2, (B, m, 2)), rng.uniform(-3, 3, (B, m, 2)), rng.uniform(-80, 80, (B, m, 2))
    params = rng.uniform(0.5, 1.5, (B, m, 5))
    friction = np.array([0.1, 0.4])

    def run(fn):  # type: ignore[no-untyped-def]
        outs = [
            np.empty_like(q),
            np.empty_like(q),
            np.empty_like(q),
            np.empty((B, m), bool),
            np.empty(B, bool),
        ]
        fn(q, qd, tau, None, np.full(2, 50.0), params, 1e-3, substeps, 100.0, 50.0, *outs, friction)
        return outs

    serial = run(k.advance_two_link)
    before = numba.get_num_threads()
    try:
        for threads in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(threads)
            for a, b in zip(run(k.advance_two_link_threaded.threaded), serial, strict=True):
                assert np.array_equal(a, b)
    finally:
        numba.set_num_threads(before)
    want = rk4_two_link(
        q[..., 0], q[..., 1], qd[..., 0], qd[..., 1], *np.clip(tau, -50, 50).transpose(2, 0, 1),
        *params.transpose(2, 0, 1), 1e-3, substeps, 0.1, 0.4,
    )  # fmt: skip
    assert np.array_equal(serial[0], np.stack(want[:2], -1))
    assert serial[3].any() and not serial[3].all()  # some torques were clipped


@pytest.mark.needs_jit
def test_core_steps_are_bit_identical_with_one_and_two_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    import numba

    monkeypatch.setattr(kernels, "PARALLEL_MIN_ARM_STEPS", 4096)
    monkeypatch.setattr(kernels, "PARALLEL_MIN_AGENTS", 300)
    monkeypatch.setattr(kernels, "THREADS_AFTER", 0.0)  # the threaded builds from the first steps
    scenario = make_scenario("rl", horizon=0.1)
    B = -(-kernels.PARALLEL_MIN_ARM_STEPS // (3 * scenario.substeps)) + 5  # over the threshold
    before = numba.get_num_threads()
    try:
        runs = []
        for threads in sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)}):
            numba.set_num_threads(threads)
            runs.append(_run(scenario, "numba", B, 5))
    finally:
        numba.set_num_threads(before)
    assert SyncCore(scenario, B)._threaded
    for a, b in zip(runs[0], runs[-1], strict=True):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)


@pytest.mark.needs_jit
@pytest.mark.parametrize("preset", ["paper", "rl"])
def test_threaded_observation_feature_reward_kernels(preset: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The threaded builds give the serial builds' bits; against numpy the observations
    and the rewards are equal too (both backends use fastmath.log1p)."""
    monkeypatch.setattr(kernels, "THREADS_AFTER", 0.0)  # the threaded calls from the first steps
    scenario = make_scenario(preset, horizon=0.05)
    B = -(-4096 // scenario.num_followers)  # the threaded builds at the threshold below
    monkeypatch.setattr(kernels, "PARALLEL_MIN_AGENTS", 10**9)  # the serial builds: bound at construction
    serial = SyncCore(scenario, B, backend="numba")
    monkeypatch.setattr(kernels, "PARALLEL_MIN_AGENTS", 4096)
    threaded, numpy_core = (SyncCore(scenario, B, backend=b) for b in ("numba", "numpy"))
    k, K = kernels.load(), serial.nbr_index.shape[1]
    assert k is not None
    assert threaded.plan.rewards.kernel is k.rewards(K, True)
    assert serial.plan.rewards.kernel is k.rewards(K, False)
    starts = tuple(serial.layout.slice(name).start for name in kernels.OBSERVATION_FIELDS)
    assert threaded._observation_kernel is k.observations(serial.n, K, starts, True)
    assert serial._observation_kernel is k.observations(serial.n, K, starts, False)
    cores = (threaded, serial, numpy_core)
    rng = np.random.default_rng(1)
    obs = [core.reset(seed=5) for core in cores]
    assert np.array_equal(obs[0], obs[1]) and np.array_equal(obs[0], obs[2])
    for _ in range(3):
        tau = rng.uniform(-30, 30, (B, scenario.num_followers, 2))
        a, b, c = (core.step(tau) for core in cores)
        assert np.array_equal(a.obs, b.obs) and np.array_equal(a.reward, b.reward)
        assert np.array_equal(a.obs, c.obs) and np.array_equal(a.reward, c.reward)


@pytest.mark.needs_jit
def test_wide_and_default_builds_have_separate_disk_caches() -> None:
    """numba's cache key leaves out the pipeline: shared files would serve one build as the other."""
    k = kernels.load()
    assert k is not None
    if k.cache != "disk":
        pytest.skip(f"no disk cache here: {k.cache}")
    compile_fn, _ = kernels.compiler()
    wide, default = k.advance_two_link._cache._impl, compile_fn(kernels.advance_two_link)._cache._impl
    assert wide.filename_base != default.filename_base
    assert wide.locator.get_source_stamp() == default.locator.get_source_stamp()


@pytest.mark.needs_jit
def test_the_advance_kernel_is_vectorised_512_bits_wide_where_the_cpu_allows() -> None:
    import numba

    with open("/proc/cpuinfo", encoding="utf-8") as f:
        if "avx512f" not in f.read():
            pytest.skip("no AVX-512 here")
    assert kernels.load() is not None
    pipeline = kernels._wide_pipeline(512)
    assert pipeline is not None
    # a build of its own, not cached (numba shows no assembly of cached code)
    fn = numba.njit(error_model="numpy", pipeline_class=pipeline)(
        kernels._rebound(kernels.advance_two_link, frozenset(kernels._INLINED_FUNCTIONS))
    )
    B, m = 4, 3
    fn(np.zeros((B, m, 2)), np.zeros((B, m, 2)), np.zeros((B, m, 2)), None, np.full(2, np.inf),
       np.ones((1, m, 5)), 1e-3, 1, 1e3, 1e3, np.empty((B, m, 2)), np.empty((B, m, 2)),
       np.empty((B, m, 2)), np.empty((B, m), bool), np.empty(B, bool), None)  # fmt: skip
    asm = next(iter(fn.inspect_asm().values()))
    assert re.search(r"vmulpd\s+%zmm", asm)  # packed 8-double multiplies
