"""A reward term of your own, outside the package: a penalty on joint-limit proximity.

Run it (the tests do): ``python docs/examples/joint_limit_task.py``; or evaluate a law
with it: ``sync-env evaluate --task joint_limit_task:task --policy backstepping --out R``
(with this folder on ``PYTHONPATH``). Nothing in the package is edited: the term is
registered by name, and the task names it.
"""

from __future__ import annotations

import numpy as np

import sync_env
from sync_env.tasks import ConsensusTask, RewardTerm, StepContext, register_term

SOFT_LIMIT_RAD = 1.0  # |q| beyond this costs; the paper's arms swing up to about 0.4 rad


def joint_limit_proximity(ctx: StepContext) -> np.ndarray:
    """−Σ_k max(0, |q_ik| − q_soft)² / n, at least −1 (B, m): zero inside the soft limit."""
    excess = np.maximum(np.abs(ctx.q) - SOFT_LIMIT_RAD, 0.0)  # (B, m, n), rad
    return -np.minimum((excess**2).mean(axis=-1), 1.0)


JOINT_LIMIT = register_term(
    RewardTerm(
        "joint_limit",
        joint_limit_proximity,
        scale=0.5,
        bounds=(-1.0, 0.0),
        description="squared excess of |q| over 1 rad, mean over joints",
    ),
    replace=True,  # a re-run (a notebook cell) registers it again
)


def task() -> ConsensusTask:
    """The consensus task with the joint-limit penalty after tracking, sync and effort."""
    return ConsensusTask(extra_terms=("joint_limit",))


if __name__ == "__main__":
    env = sync_env.parallel_env("rl", task=task())
    obs, infos = env.reset(seed=0)
    total = 0.0
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
        total += infos["follower_1"]["reward_joint_limit"]
    print(f"follower_1's joint-limit return under random torques: {total:.3f}")
