"""Recycled output arrays: reused only once nothing refers to them, so kept outputs stay intact."""

from __future__ import annotations

import numpy as np

from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.recycling import Recycler


def test_an_array_is_reused_only_when_nothing_refers_to_it() -> None:
    pool = Recycler(keep=2)
    a = pool.empty((3, 4), np.float32)
    assert a.shape == (3, 4) and a.dtype == np.float32
    b = pool.empty((3, 4), np.float32)
    assert b is not a  # a is held
    view = a[1:]
    del a
    c = pool.empty((3, 4), np.float32)
    assert c is not view.base and c is not b  # a view holds its base
    del view, b
    d = pool.empty((3, 4), np.float32)
    assert d.shape == (3, 4)
    address = d.__array_interface__["data"][0]
    del d
    assert pool.empty((3, 4), np.float32).__array_interface__["data"][0] == address  # dropped: reused
    assert pool.empty((3, 4), np.float64).dtype == np.float64  # one pool per shape and dtype


def test_outputs_a_caller_keeps_are_never_written_again() -> None:
    """Every step's observations, rewards, torques, state and autoreset outputs, kept,
    equal the copies taken when they were returned, however many steps follow."""
    env = SyncVectorEnv("rl", num_envs=8, horizon=0.1)
    obs, _ = env.reset(seed=0)
    kept, copies = [obs], [obs.copy()]
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, reward, _term, _trunc, infos = env.step(rng.uniform(-50, 50, (8, 3, 2)))
        outputs = [obs, reward, infos["torque"], infos["torque_clipped"], infos["diverged"], env.core.q]
        outputs += [infos[k] for k in ("final_obs", "final_state") if k in infos]
        kept += outputs
        copies += [x.copy() for x in outputs]
    for a, b in zip(kept, copies, strict=True):
        np.testing.assert_array_equal(a, b)


def test_dropped_outputs_are_written_into_again() -> None:
    """A loop that drops its observations reuses their arrays: no fresh pages per step."""
    env = SyncVectorEnv("paper", num_envs=4096)
    env.reset(seed=0)
    tau = np.zeros((4096, 3, 2))
    addresses = {env.step(tau)[0].__array_interface__["data"][0] for _ in range(10)}
    assert len(addresses) <= 2
