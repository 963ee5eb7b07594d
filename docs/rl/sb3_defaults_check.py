"""PPO with stable-baselines3's defaults on the SB3 adapter and the env's default reward.

Checks that nobody needs a wrapper to keep a learner from diverging on purpose: it
logs the mean episode length (of the last 100 episodes) during training. Run with

    python docs/rl/sb3_defaults_check.py --out docs/rl/sb3_defaults_seed0.csv --seed 0

Writes a CSV (timesteps, ep_len_mean in steps, ep_len_mean as a fraction of the
horizon, ep_rew_mean) and prints the last row.
"""

from __future__ import annotations

import argparse
import csv
import os
from pathlib import Path

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor

from sync_env.sb3_vec_env import SyncSB3VecEnv


class LengthLog(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, float, float]] = []

    def _on_rollout_end(self) -> None:
        buf = self.model.ep_info_buffer
        if buf:
            self.rows.append(
                (
                    self.num_timesteps,
                    float(np.mean([e["l"] for e in buf])),
                    float(np.mean([e["r"] for e in buf])),
                )
            )

    def _on_step(self) -> bool:
        return True


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timesteps", type=int, default=300_000)
    args = p.parse_args()
    if args.out.exists():
        raise SystemExit(f"{args.out} exists; choose another --out")
    import torch

    torch.set_num_threads(1)
    adapter = SyncSB3VecEnv("rl")
    horizon = adapter.scenario.max_steps
    model = PPO("MlpPolicy", VecMonitor(adapter), seed=args.seed, device="cpu")
    log = LengthLog()
    model.learn(args.timesteps, callback=log, progress_bar=True)
    tmp = args.out.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["timesteps", "ep_len_mean", "ep_len_fraction", "ep_rew_mean"])
        for t, length, ret in log.rows:
            w.writerow([t, f"{length:.1f}", f"{length / horizon:.3f}", f"{ret:.2f}"])
    os.replace(tmp, args.out)
    t, length, ret = log.rows[-1]
    print(
        f"seed {args.seed}: at {t} steps ep_len_mean = {length:.1f} steps "
        f"({length / horizon:.1%} of {horizon}), "
        f"ep_rew_mean = {ret:.1f}; min over training {min(r[1] for r in log.rows) / horizon:.1%}"
    )


if __name__ == "__main__":
    main()
