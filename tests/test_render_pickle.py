"""Rendering (rgb_array), pickling, and the import-time dependency promise."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from helpers import run_steps

import sync_env
from sync_env.reward import REWARD_INFO_KEYS

AGENTS = ["follower_1", "follower_2", "follower_3"]


def test_rgb_array_render_is_an_image() -> None:
    env = sync_env.parallel_env("paper", render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 50 and img.shape[1] > 50
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3  # arms drawn, not a blank canvas
    # RLlib's wrapper passes one positional argument; it is accepted and ignored
    np.testing.assert_array_equal(env.render(None), img)
    run_steps(env, 300)  # the arms move, so the picture changes
    moved = env.render()
    assert moved.shape == img.shape and not np.array_equal(moved, img)
    env.close()


def test_no_render_mode_renders_nothing() -> None:
    env = sync_env.parallel_env("paper")
    env.reset()
    assert env.render() is None and env.render(None) is None
    with pytest.raises(ValueError, match=r"render_mode must be None or one of \['rgb_array', 'human'\]"):
        sync_env.parallel_env("paper", render_mode="rgb")


def test_pickled_env_steps_identically() -> None:
    env = sync_env.parallel_env("rl", render_mode="rgb_array")
    env.reset(seed=9)
    rng = np.random.default_rng(0)
    run_steps(env, 10, lambda _: {a: rng.uniform(-50, 50, 2).astype(np.float32) for a in env.agents})
    env.render()  # a live figure must not stop pickling
    copy = pickle.loads(pickle.dumps(env))
    assert copy is not env and copy.core is not env.core
    np.testing.assert_array_equal(copy.state(), env.state())
    for _ in range(30):
        actions = {a: rng.uniform(-60, 60, 2).astype(np.float32) for a in env.agents}
        obs_a, rew_a, term_a, trunc_a, info_a = env.step(actions)
        obs_b, rew_b, term_b, trunc_b, info_b = copy.step(actions)
        for agent in AGENTS:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
            assert all(info_a[agent][k] == info_b[agent][k] for k in REWARD_INFO_KEYS)
        assert rew_a == rew_b and term_a == term_b and trunc_a == trunc_b
    # the generator travelled too: the next random reset is the same
    env.reset()
    copy.reset()
    np.testing.assert_array_equal(env.core.q, copy.core.q)
    img = copy.render()
    assert img is not None and img.dtype == np.uint8
    env.close()
    copy.close()


def test_aec_env_pickles() -> None:
    aec = sync_env.env("rl")
    aec.reset(seed=1)
    copy = pickle.loads(pickle.dumps(aec))
    copy.reset(seed=1)
    np.testing.assert_array_equal(copy.observe("follower_2"), aec.observe("follower_2"))


def test_import_does_not_pull_torch_or_matplotlib() -> None:
    code = (
        "import sys, numpy as np, sync_env\n"
        "env = sync_env.parallel_env('paper'); env.reset(seed=0)\n"
        "env.step({a: np.zeros(2, np.float32) for a in env.agents})\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'matplotlib',"
        " 'stable_baselines3'))\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "", f"import sync_env pulled in: {out.stdout.strip()}"


@pytest.mark.slow
def test_human_render_mode_draws_without_a_display() -> None:
    # "human" opens a pyplot window; with the non-interactive Agg backend (no display
    # here) it must still draw every step, return None and close cleanly.
    code = (
        "import numpy as np, sync_env\n"
        "env = sync_env.parallel_env('paper', render_mode='human')\n"
        "env.reset(seed=0)\n"
        "assert env.render() is None\n"
        "for _ in range(3):\n"
        "    env.step({a: np.zeros(2) for a in env.agents})\n"
        "import matplotlib.pyplot as plt\n"
        "assert plt.get_fignums(), 'human mode should keep a pyplot figure open'\n"
        "env.close()\n"
        "assert not plt.get_fignums(), 'close() should close the figure'\n"
    )
    env = {**os.environ, "MPLBACKEND": "Agg"}
    subprocess.run([sys.executable, "-W", "error", "-c", code], check=True, env=env, timeout=120)
