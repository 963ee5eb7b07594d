"""The consensus PID law (sync_env.agents.pid): it synchronises the paper network where PD does
not, its anti-windup bounds the integral under saturation, and its state behaves as a
controller state must (batches, masked resets)."""

from __future__ import annotations

import numpy as np
import pytest
import sync_env.agents as agents
from sync_env.agents.pid import PRESETS, PIDController, integral_bound
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

import sync_env
from sync_env.fronts.vector_env import SyncVectorEnv


def tracking(r):
    return metrics.network(metrics.tracking_error(r))[:, 0]


@pytest.fixture(scope="module")
def paper_runs():
    """PID (paper preset), the same law without integral, and PD, 6 s of the paper case."""
    sc = sync_env.make_scenario("paper", horizon=6.0)
    specs = sync_env.describe_agents(sc)
    return {
        "pid": run(PIDController(specs), sc),
        "no_integral": run(PIDController(specs, ki=0.0), sc),
        "pd": run(agents.PDController(specs), sc),
    }


def test_pid_synchronises_the_paper_network(paper_runs):
    """Measured: within 0.05 rad from 1.68 s, at most 0.023 rad from 5 s on, RMS 0.0093
    rad over 3–6 s (worst follower); PD stays at 0.47 rad. The price: 3150 N·m at t = 0."""
    r = paper_runs["pid"]
    track = tracking(r)
    assert not r.diverged.any()
    assert metrics.settling_time(r.t, track, 0.05) < 2.0
    assert metrics.max_after(r.t, track, 5.0) < 0.03
    assert metrics.rms_tracking(r, (3.0, 6.0)).max() < 0.012
    pd_track = tracking(paper_runs["pd"])
    assert metrics.max_after(r.t, track, 5.0) < 0.1 * metrics.max_after(r.t, pd_track, 5.0)
    assert metrics.peak_torque(r).max() == pytest.approx(3150, rel=0.02)


def test_the_integral_halves_the_error_of_the_same_gains_without_it(paper_runs):
    with_i = metrics.rms_tracking(paper_runs["pid"], (3.0, 6.0)).max()
    without = metrics.rms_tracking(paper_runs["no_integral"], (3.0, 6.0)).max()
    assert with_i < 0.6 * without


def test_the_paper_gains_satisfy_the_linear_stability_bound():
    """K_i < K_d K_p λmin(H) / M_max on the paper graph (λmin = 0.278, λmax(M) ≤ 3.98 kg·m²)."""
    g = PRESETS["paper"]
    lam = float(np.linalg.eigvalsh(sync_env.make_scenario("paper").graph.h_matrix)[0])
    assert g.ki < integral_bound(g.kp, g.kd, lam, 3.98)
    assert integral_bound(40.0, 400.0, 0.278, 3.6) == pytest.approx(40 * 400 * 0.278 / 3.6)


@pytest.fixture(scope="module")
def saturated_runs():
    """The paper case under a 60 N·m torque limit, with and without anti-windup."""
    sc = sync_env.make_scenario("paper", horizon=4.0, torque_limit=60.0)
    specs = sync_env.describe_agents(sc)
    return {aw: run(PIDController(specs, anti_windup=aw), sc) for aw in (True, False)}


def test_anti_windup_bounds_the_integral_under_saturation(saturated_runs):
    """Measured: with anti-windup |K_i I| ≤ 12 N·m (the clamp is 100) and the error after
    3 s is 1.6 rad; without, |K_i I| reaches ≈ 7.4e3 N·m and the error 4.2 rad."""
    aw, wound = saturated_runs[True], saturated_runs[False]
    assert metrics.clip_fraction(aw).mean() > 0.3  # the limit does bind
    held_aw = np.abs(aw.signals["integral_torque"]).max()
    held_wound = np.abs(wound.signals["integral_torque"]).max()
    assert held_aw <= PRESETS["paper"].integral_limit + 1e-9
    assert held_wound > 50 * held_aw
    assert metrics.max_after(aw.t, tracking(aw), 3.0) < 0.5 * metrics.max_after(wound.t, tracking(wound), 3.0)


def test_conditional_integration_freezes_the_integral_that_pushes_into_the_limit():
    """At a torque limit every torque exceeds, an error whose integral would push τ further
    out is not integrated (τ·ξ < 0); where τ·ξ ≥ 0 the integral moves back."""
    sc = sync_env.make_scenario("paper", torque_limit=1e-6)
    env = SyncVectorEnv(sc, num_envs=2, obs_dtype="float64")
    obs, _ = env.reset(seed=1)
    # a clamp far away, so that only the conditional integration acts
    ctl = PIDController(env.agent_specs, kd=0.0, integral_limit=1e9, hold_compensation=False)
    state = ctl.init_state(2)
    errors = ctl._errors(obs)
    # a preset integral that opposes the P term on joint 0 of follower 0 (τ·ξ ≥ 0 there)
    integral = np.zeros((2, ctl.m, ctl.n))
    integral[:, 0, 0] = -2.0 * ctl.kp[0] * errors.xi[:, 0, 0] / ctl.ki[0]
    state = agents.State(state.prev_tau, state.has_prev, type(state.law)(integral.copy()))
    new, tau = ctl.step(state, obs)
    moved = new.law.integral - integral
    pushes = tau * errors.xi < 0
    assert pushes.any() and (~pushes).any()
    np.testing.assert_array_equal(moved[pushes], 0.0)
    np.testing.assert_allclose(moved[~pushes], ctl.dt * errors.xi[~pushes])


def test_batches_are_independent_and_a_masked_reset_clears_only_those_integrals():
    env = SyncVectorEnv("paper", num_envs=3, obs_dtype="float64")
    obs, _ = env.reset(seed=3)
    batch = PIDController(env.agent_specs)
    singles = [PIDController(env.agent_specs) for _ in range(3)]
    for _ in range(5):
        tau = batch(obs)
        for b, single in enumerate(singles):
            np.testing.assert_array_equal(single(obs[b : b + 1])[0], tau[b])
        obs, *_ = env.step(tau)
    integral = batch.state.law.integral.copy()
    assert np.all(np.abs(integral) > 0)
    batch.reset(mask=np.array([False, True, False]))
    np.testing.assert_array_equal(batch.state.law.integral[1], 0.0)
    np.testing.assert_array_equal(batch.state.law.integral[[0, 2]], integral[[0, 2]])
    # the reset env then runs as a fresh controller does
    fresh = PIDController(env.agent_specs)
    np.testing.assert_array_equal(batch(obs)[1], fresh(obs[1:2])[0])


def test_the_rl_preset_runs_on_the_rl_scenario_without_diverging():
    sc = sync_env.make_scenario("rl", horizon=3.0)
    law = agents.make_controller("pid", sync_env.describe_agents(sc), preset="rl")
    r = run(law, sc, num_envs=4, seed=0)
    assert not r.diverged.any()
    assert np.abs(r.signals["integral_torque"]).max() <= PRESETS["rl"].integral_limit + 1e-9


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"kp": -1.0}, "kp must be > 0"),
        ({"kd": -1.0}, "kd must be >= 0"),
        ({"ki": -5.0}, "ki must be >= 0"),
        ({"ki": [1.0, 2.0]}, "one value per follower"),
        ({"integral_limit": 0.0}, "integral_limit must be > 0"),
        ({"ki": np.nan}, "ki must be finite"),
        ({"preset": "fast"}, "unknown PID preset"),
    ],
)
def test_bad_gains_are_refused_with_what_to_fix(kwargs, match):
    specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    with pytest.raises(ValueError, match=match):
        PIDController(specs, **kwargs)


def test_anti_windup_must_be_a_bool_and_the_leader_signals_must_be_there():
    specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    with pytest.raises(TypeError, match="anti_windup must be True or False"):
        PIDController(specs, anti_windup="yes")
    blind = sync_env.describe_agents(sync_env.make_scenario("paper", broadcast={"velocity": False}))
    with pytest.raises(ValueError, match="velocity"):
        PIDController(blind)
    assert PIDController(blind, kd=0.0).kd.tolist() == [0.0] * 3  # no ξ̇, no q̇0 needed
