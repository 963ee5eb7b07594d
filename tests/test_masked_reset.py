"""A masked reset observes only the envs it resets, with the same bits as observing them all."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import switching_three_followers

from sync_env import FormationTask, graph, make_scenario
from sync_env.core import SyncCore
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.options import CommDelay, MeasurementNoise, PacketLoss

B = 6
OFFSETS = np.array([[0.1, 0.0], [0.0, 0.2], [-0.1, 0.1]])  # δ (3, 2) rad


CASES = {
    "paper": ("paper", {}),
    "rl features": ("rl", {}),
    "mismatch": ("rl-mismatch", {}),
    "aggregated": ("rl", {"graph": graph.star(7, pinned=[0, 3]), "neighbour_obs": "aggregated"}),
    "switching": ("rl", {"topology": switching_three_followers()}),
    "switching aggregated": ("rl", {"topology": switching_three_followers(), "neighbour_obs": "aggregated"}),
    "channel": (
        "rl",
        {
            "noise": MeasurementNoise(own_q=1e-3, nbr_q=1e-2, nbr_qd=1e-2, encoder_counts=4096),
            "delay": CommDelay(steps=1, max_steps=3, leader=True),
            "loss": PacketLoss(probability=0.3),
        },
    ),
    "channel aggregated": (
        "rl",
        {
            "noise": MeasurementNoise(nbr_q=1e-3),
            "loss": PacketLoss(probability=0.3),
            "neighbour_obs": "aggregated",
        },
    ),
    "formation": ("paper", {"task": FormationTask(offsets_rad=OFFSETS)}),
    "float64": ("rl", {}),
}


def _pair(case: str, backend: str) -> tuple[SyncCore, SyncCore]:
    preset, overrides = CASES[case]
    sc = make_scenario(preset, horizon=0.2, **overrides)
    dtype = np.float64 if case == "float64" else np.float32
    return tuple(SyncCore(sc, num_envs=B, obs_dtype=dtype, backend=backend) for _ in range(2))  # type: ignore[return-value]


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("case", list(CASES))
def test_a_masked_reset_gives_the_bits_of_observing_every_env(case: str, backend: str) -> None:
    """``reset(mask, current=...)`` (only the reset envs observed) against ``reset(mask)``
    (all observed) on twin cores, through steps that move every env (and the switching
    graph) away from its start; then autoresets through ``restart_done`` alike."""
    if backend == "numba":
        pytest.importorskip("numba")
    fast, full = _pair(case, backend)
    np.testing.assert_array_equal(fast.reset(seed=3), full.reset(seed=3))
    rng = np.random.default_rng(0)
    limit = 50.0 if fast.torque_limit is None else float(np.max(fast.torque_limit))
    for i in range(14):
        tau = rng.uniform(-limit, limit, (B, fast.m, fast.n))
        res_fast, res_full = fast.step(tau), full.step(tau)
        np.testing.assert_array_equal(res_fast.obs, res_full.obs)
        mask = rng.random(B) < 0.4
        mask[i % B] = True  # at least one, never all but by chance
        current = res_fast.obs.copy()
        got = fast.reset(mask=mask, current=current)
        want = full.reset(mask=mask)
        assert got is current and got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(fast.observe(np.flatnonzero(mask)), want[mask])
    # autoreset: the done envs' new observations, the others' the step's
    fast.steps[:2] = full.steps[:2] = fast.scenario.max_steps - 1
    tau = rng.uniform(-limit, limit, (B, fast.m, fast.n))
    res_fast, res_full = fast.step(tau), full.step(tau)
    done = res_full.terminated | res_full.truncated
    assert 0 < done.sum() < B
    obs, state = fast.restart_done(res_fast)
    want_state = full.state()
    np.testing.assert_array_equal(obs, full.reset(mask=done))
    np.testing.assert_array_equal(state, want_state)
    assert not np.shares_memory(obs, res_fast.obs)  # the final observations are kept as they were
    np.testing.assert_array_equal(res_fast.obs, res_full.obs)


def test_current_observations_must_fit_the_batch() -> None:
    core = SyncCore(make_scenario("paper"), num_envs=3)
    core.reset(seed=0)
    mask = np.array([True, False, False])
    with pytest.raises(ValueError, match=r"current observations must be float32 of shape \(3, 3, "):
        core.reset(mask=mask, current=np.zeros((3, 3, 2), dtype=np.float32))
    with pytest.raises(ValueError, match="must be float32"):
        core.reset(mask=mask, current=np.zeros(core.observe().shape))


def test_vector_env_autoreset_matches_a_full_observation() -> None:
    """The vector env over whole rl episodes under a random policy (envs diverge and
    reset every few steps) against its core observed afresh after every step."""
    env = SyncVectorEnv("rl", num_envs=16, horizon=0.3)
    env.reset(seed=1)
    rng = np.random.default_rng(2)
    resets = 0
    for _ in range(60):
        obs, *_, infos = env.step(rng.uniform(-50, 50, (16, 3, 2)))
        resets += int(infos["done"].sum())
        np.testing.assert_array_equal(obs, env.core.observe())
    assert resets > 16
