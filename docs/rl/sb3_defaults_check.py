"""PPO with stable-baselines3's defaults on the SB3 adapter and the env's default reward.

Checks that nobody needs a wrapper to keep a learner from diverging on purpose: it
logs the mean episode length (of the last 100 episodes) during training. Run with

    python docs/rl/sb3_defaults_check.py --out docs/rl/sb3_defaults_seed0.csv --seed 0

Writes a CSV (timesteps, ep_len_mean in steps, ep_len_mean as a fraction of the
horizon, ep_rew_mean) and prints the last row. ``--plot a.csv b.csv ... --out x.png``
draws the episode-length curves of several runs instead.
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

from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv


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


def plot(csvs: list[Path], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for path in csvs:
        with open(path) as f:
            rows = list(csv.DictReader(f))
        ax.plot(
            [int(r["timesteps"]) for r in rows],
            [100 * float(r["ep_len_fraction"]) for r in rows],
            label=path.stem,
        )
    ax.axhline(90, color="k", ls=":", lw=1, label="90% of the horizon")
    ax.set(xlabel="timesteps (agent-steps)", ylabel="mean episode length (% of horizon)", ylim=(0, 105))
    ax.set_title("PPO with SB3's defaults on SyncSB3VecEnv('rl')")
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, out)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timesteps", type=int, default=300_000)
    p.add_argument("--plot", type=Path, nargs="+", help="CSV files to draw into --out (a .png)")
    p.add_argument("--quadratic", action="store_true", help="round one's quadratic reward instead")
    args = p.parse_args()
    if args.out.exists():
        raise SystemExit(f"{args.out} exists; choose another --out")
    if args.plot:
        plot(args.plot, args.out)
        return
    import torch

    torch.set_num_threads(1)
    quadratic = {"reward": {"shape": "quadratic", "tracking": 1.0, "sync": 0.5, "effort": 1e-4}}
    adapter = SyncSB3VecEnv("rl", **(quadratic if args.quadratic else {}))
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
