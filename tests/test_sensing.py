"""Realistic sensing (sync_env/options.py MeasurementNoise, sync_env/channel.py Encoder):
quantised encoder angles, velocities estimated from their differences, what neighbours
receive, the named preset level and its validation. The core is driven open-loop, so
the plant is the same with and without the encoder and only the observations differ."""

from __future__ import annotations

import numpy as np
import pytest
from test_imperfections import paper, record

from sync_env.core import SyncCore
from sync_env.options import SENSING_PRESETS, MeasurementNoise

COARSE = 2**10  # 6.1e-3 rad per count: every step of the open-loop motion crosses counts


def test_the_encoder_quantises_angles_and_differences_them_into_velocities() -> None:
    core, obs, q, qd = record(paper(noise=MeasurementNoise(encoder_counts=COARSE)))
    get, step = core.layout.get, 2 * np.pi / COARSE
    own_q, own_qd = get(obs, "own_q"), get(obs, "own_qd")
    counts = own_q / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)  # whole counts
    assert np.all(np.abs(own_q - q) <= step / 2 + 1e-12)  # the nearest count
    assert np.any(own_q != q)
    np.testing.assert_array_equal(own_qd[0], qd[0])  # at the reset: the true velocity
    np.testing.assert_allclose(own_qd[1:], (own_q[1:] - own_q[:-1]) / 1e-3, rtol=1e-12, atol=1e-9)
    assert core.channel.encoder.step == pytest.approx(step)


def test_the_second_order_difference_and_the_low_pass_follow_their_formulas() -> None:
    dt = 1e-3
    noise = MeasurementNoise(encoder_counts=COARSE, velocity_order=2, velocity_cutoff=50.0)
    core, obs, q, qd = record(paper(noise=noise))
    own_q, own_qd = core.layout.get(obs, "own_q"), core.layout.get(obs, "own_qd")
    a = np.exp(-2 * np.pi * 50.0 * dt)
    before = np.round((q[0] - qd[0] * dt) / (2 * np.pi / COARSE)) * (2 * np.pi / COARSE)
    previous = np.concatenate([before[None], own_q[:-2]])  # q̃ two samples back
    rate = (1.5 * own_q[1:] - 2.0 * own_q[:-1] + 0.5 * previous) / dt
    v = own_qd[0]
    for k in range(len(rate)):
        v = a * v + (1 - a) * rate[k]
        np.testing.assert_allclose(own_qd[k + 1], v, rtol=1e-9, atol=1e-9)


def test_the_second_order_difference_does_not_lag_like_the_first() -> None:
    """On a fine encoder and a smooth motion (the arms falling under a constant torque) the
    first-order difference is the mean velocity over the last period (dt/2 behind), the
    second-order one the slope at the sample. (Under torques that jump every period it
    is off by dt/4 times the jump in acceleration.)"""
    errors = {}
    for order in (1, 2):
        noise = MeasurementNoise(encoder_counts=2**30, velocity_order=order)
        core = SyncCore(paper(noise=noise), num_envs=2, obs_dtype=np.float64)
        obs = core.reset(seed=0)
        err = []
        for _ in range(50):
            obs = core.step(np.full((2, core.m, 2), 5.0)).obs
            err.append(np.abs(core.layout.get(obs, "own_qd") - core.qd).max())
        errors[order] = max(err[2:])
    assert errors[2] < 0.01 * errors[1]


def test_neighbours_receive_the_senders_measurement() -> None:
    noise = MeasurementNoise(encoder_counts=COARSE, velocity_cutoff=100.0)
    core, obs, _, _ = record(paper(noise=noise))
    get = core.layout.get
    real = core.nbr_mask.astype(bool)  # (m, K)
    for i, k in zip(*np.nonzero(real), strict=True):
        j = core.nbr_index[i, k]
        np.testing.assert_array_equal(get(obs, "nbr_q")[:, :, i, k], get(obs, "own_q")[:, :, j])
        np.testing.assert_array_equal(get(obs, "nbr_qd")[:, :, i, k], get(obs, "own_qd")[:, :, j])


def test_gaussian_noise_acts_on_top_of_the_encoder_and_the_plant_is_untouched() -> None:
    core, obs_enc, q_enc, _ = record(paper(noise=MeasurementNoise(encoder_counts=COARSE)))
    _, obs_both, q_both, _ = record(paper(noise=MeasurementNoise(encoder_counts=COARSE, own_q=0.01)))
    get = core.layout.get
    extra = get(obs_both, "own_q") - get(obs_enc, "own_q")
    assert extra.std() == pytest.approx(0.01, rel=0.15)
    np.testing.assert_array_equal(get(obs_both, "own_qd"), get(obs_enc, "own_qd"))  # estimated before
    np.testing.assert_array_equal(q_both, q_enc)


def test_the_encoder_preset_is_a_named_level() -> None:
    enc = MeasurementNoise.preset("encoder")
    assert enc is SENSING_PRESETS["encoder"] and enc.enabled and enc.encoder
    assert enc.encoder_counts == 2**17 and enc.resolution == pytest.approx(4.79e-5, rel=1e-3)
    assert not MeasurementNoise().enabled and MeasurementNoise().resolution == 0.0
    with pytest.raises(ValueError, match="unknown sensing preset 'laser'"):
        MeasurementNoise.preset("laser")


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"encoder_counts": -1}, "encoder_counts must be an integer >= 0"),
        ({"encoder_counts": 1.5}, "encoder_counts must be an integer >= 0"),
        ({"encoder_counts": 2**41}, "at most 2\\*\\*40"),
        ({"velocity_cutoff": 50.0}, "set encoder_counts too"),
        ({"encoder_counts": 2**17, "velocity_cutoff": 0.0}, "must be > 0 Hz"),
        ({"encoder_counts": 2**17, "velocity_cutoff": float("inf")}, "finite number"),
        ({"encoder_counts": 2**17, "velocity_order": 3}, "velocity_order must be 1 or 2"),
    ],
)
def test_bad_sensing_options_raise_clear_errors(options, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=match):
        MeasurementNoise(**options)


@pytest.mark.parametrize("suite_name", ["default", "robots"])
def test_the_benchmark_suites_run_the_encoder_preset_as_a_condition(suite_name: str) -> None:
    if suite_name == "robots":
        pytest.importorskip("pinocchio", reason="the urdf extra is not installed")
    from sync_env.baselines.benchmark.suite import load_suite

    suite = load_suite(suite_name, quick=True)
    sensing = [c for c in suite.conditions if c.group == "sensing"]
    assert [c.name for c in sensing] == ["encoder sensing: 17-bit, velocities from filtered differences"]
    assert suite.scenario_for(sensing[0]).noise == MeasurementNoise.preset("encoder")
