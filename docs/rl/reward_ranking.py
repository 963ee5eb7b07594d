"""The reward-ranking figures of docs/RL.md: scripted laws on ``rl`` under a reward.

    python docs/rl/reward_ranking.py                # the default (log) reward
    python docs/rl/reward_ranking.py --quadratic    # round one's quadratic, for comparison

Prints a markdown table: the env's episode return per follower and the RMS tracking
error over 5-10 s (mean ± std over reset seeds 0-4, the evaluation seeds of
``sync-env evaluate``), for backstepping, backstepping with its torque scaled by 0.99
and 0.95, the RBF law, PD and zero torque.
"""

from __future__ import annotations

import argparse

import numpy as np
from sync_env.agents.residual import make_law
from sync_env.agents.scaled import ScaledPolicy
from sync_env.baselines import metrics
from sync_env.baselines.runner import run

from sync_env import describe_agents, make_scenario

SEEDS = (0, 1, 2, 3, 4)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quadratic", action="store_true", help="round one's reward (weights 1, 0.5, 1e-4)")
    args = p.parse_args()
    reward = {"shape": "quadratic", "tracking": 1.0, "sync": 0.5, "effort": 1e-4} if args.quadratic else {}
    sc = make_scenario("rl", reward=reward) if reward else make_scenario("rl")
    specs = describe_agents(sc)

    def law(name: str):  # type: ignore[no-untyped-def]
        return make_law(name, specs, scenario="rl")

    policies = {
        "backstepping": law("backstepping"),
        "backstepping × 0.99": ScaledPolicy(law("backstepping"), 0.99),
        "backstepping × 0.95": ScaledPolicy(law("backstepping"), 0.95),
        "rbf": law("rbf"),
        "pd": law("pd"),
        "zero torque": lambda obs: np.zeros((obs.shape[0], sc.num_followers, sc.n_dof)),
    }
    print(f"reward: {sc.reward}\n")
    print("| policy | return per follower | RMS tracking 5-10 s (rad) | effort term share |")
    print("|---|---|---|---|")
    for name, policy in policies.items():
        rets, errs, shares = [], [], []
        for seed in SEEDS:
            r = run(policy, sc, seed=seed)
            rets.append(r.returns.mean())
            errs.append(float(metrics.summarize(r, times=(1.0,), window=(5.0, 10.0))["rms_tracking"][0]))
            shares.append(_effort_share(policy, sc, seed))
        print(
            f"| {name} | {np.mean(rets):.1f} ± {np.std(rets):.1f} | {np.mean(errs):.3g} ± {np.std(errs):.2g} "
            f"| {np.mean(shares):.0%} |"
        )


def _effort_share(policy, scenario, seed: int) -> float:  # type: ignore[no-untyped-def]
    """The effort term's share of the episode return (a second rollout on the core)."""
    from sync_env.core import SyncCore

    core = SyncCore(scenario, num_envs=1, obs_dtype=np.float64)
    obs = core.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(num_envs=1)
    effort = total = 0.0
    for _ in range(scenario.max_steps):
        res = core.step(policy(obs))
        obs = res.obs
        effort += float(res.reward_terms["effort"].sum())
        total += float(res.reward.sum())
        if res.terminated.any():
            break
    return effort / total if total else 0.0


if __name__ == "__main__":
    main()
