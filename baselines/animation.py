"""An animation of a network of arms under a scripted law, as mp4 bytes (extra ``video``).

The frames are the env's own ``rgb_array`` renders (each follower's arm, the leader's
pose dashed), taken every 1/fps s of simulated time.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from sync_env.agents.registry import law as registered_law

from sync_env import parallel_env
from sync_env.extras import MissingExtraError, install_hint


def animation_mp4(
    scenario: str = "paper", law: str = "backstepping", seconds: float = 5.0, fps: int = 25
) -> bytes:
    """The first ``seconds`` s of ``scenario`` under ``law`` (its gain preset for the
    scenario) as an H.264 mp4 at ``fps`` frames per second."""
    try:
        from moviepy import ImageSequenceClip
    except ImportError:
        raise MissingExtraError(f"the animation needs moviepy: {install_hint('video')}") from None
    env = parallel_env(scenario, render_mode="rgb_array", horizon=seconds)
    entry = registered_law(law)
    policy = entry.build(tuple(env.agent_specs.values()), **entry.scenario_options(scenario))
    stride = max(1, round(1.0 / (fps * env.scenario.dt)))
    obs, _ = env.reset(seed=0)
    frames, step = [env.render()], 0
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
        step += 1
        if step % stride == 0:
            frames.append(env.render())
    env.close()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "animation.mp4"
        ImageSequenceClip(frames, fps=fps).write_videofile(str(path), logger=None, audio=False)
        return path.read_bytes()
