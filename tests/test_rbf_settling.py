"""The working RBF preset settles (issue 14 part 5) and keeps learning sane at the
torque limit: the paper-case targets against backstepping on the same run, the
anti-windup under a tight limit, and the learn_limit's validation."""

from __future__ import annotations

import numpy as np
import pytest
from sync_env.agents import BacksteppingController, RBFAdaptiveController
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

import sync_env
import sync_env.core


@pytest.mark.slow
def test_working_preset_meets_the_paper_case_targets():
    """Within 1e-3 rad from 5 s on, RMS ≤ 1e-4 rad over 5–20 s, peak torque ≤ 1.1x
    backstepping's (measured: 5.5e-4 rad, 6.6e-5 rad, 1.05x)."""
    sc = sync_env.make_scenario("paper")
    specs = sync_env.describe_agents(sc)
    rbf, bs = run(RBFAdaptiveController(specs), sc), run(BacksteppingController(specs), sc)
    track = metrics.network(metrics.tracking_error(rbf))[:, 0]
    assert metrics.max_after(rbf.t, track, 5.0) < 1e-3
    assert np.sqrt(np.mean(metrics.rms_tracking(rbf, (5.0, 20.0)) ** 2)) <= 1e-4
    assert metrics.peak_torque(rbf).max() <= 1.1 * metrics.peak_torque(bs).max()


def test_anti_windup_keeps_the_working_preset_in_sync_at_a_tight_torque_limit():
    """At |τ| ≤ 100 N·m (the benchmark's torque-limit sweep) the weights wound up
    against the limit without it (measured: 2.7 rad after 2 s over seeds 0–2)."""
    start = {"q": np.zeros(2), "q_spread": 0.35, "qd_spread": 0.0}  # the benchmark suite's
    sc = sync_env.make_scenario("paper", horizon=4.0, torque_limit=100.0, initial=start)
    specs = sync_env.describe_agents(sc)
    late = {}
    for on in (True, False):
        r = run(RBFAdaptiveController(specs, anti_windup=on), sc, seed=0)
        assert not r.diverged.any()
        late[on] = metrics.max_after(r.t, metrics.network(metrics.tracking_error(r))[:, 0], 2.0)
    assert late[True] < 0.01 < late[False]


def test_learn_limit_and_anti_windup_options():
    specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    law = RBFAdaptiveController(specs)
    assert law.learn_limit == 0.1 and law.anti_windup
    assert law.config()["learn_limit"] == 0.1 and law.config()["anti_windup"] is True
    everyone = sync_env.describe_agents(sync_env.make_scenario("paper", broadcast={"position": "all"}))
    faithful = RBFAdaptiveController(everyone, preset="paper", variant="paper")
    assert faithful.learn_limit is None and not faithful.anti_windup  # the paper's law, untouched
    for bad in (0.0, -1.0, float("inf"), "fast"):
        with pytest.raises(ValueError, match="learn_limit must be"):
            RBFAdaptiveController(specs, learn_limit=bad)  # type: ignore[arg-type]


def test_clipped_update_only_limits_the_weight_step(rng):
    """The feedback sees the full z: with Γ = 0 the law is the same with or without the
    clip; with learning, a large z moves the weights by at most dtΓ·learn_limit·φ."""
    sc = sync_env.make_scenario("paper")
    specs = sync_env.describe_agents(sc)
    core = sync_env.core.SyncCore(sc, num_envs=4, obs_dtype=np.float64)
    obs = core.reset(seed=3)
    a = RBFAdaptiveController(specs, gamma=0.0, learn_limit=1e-6)
    b = RBFAdaptiveController(specs, gamma=0.0, learn_limit=10.0)
    np.testing.assert_array_equal(a(obs), b(obs))
    law = RBFAdaptiveController(specs)
    law(obs)
    phi_max = 1.0
    step = law.dt * law.gamma[:, None, None] * law.learn_limit * phi_max  # (m, 1, 1)
    assert np.all(np.abs(law.weights) <= step[None] + 1e-15)
