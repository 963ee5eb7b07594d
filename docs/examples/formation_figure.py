"""The formation task under backstepping on ``paper`` and ``ur5``: the error to each
follower's target q0 + δ_i over time (writes docs/formation/formation.png and .json).

    python docs/examples/formation_figure.py [OUT_FOLDER]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from sync_env.agents import make_controller

import sync_env
from sync_env.tasks import FormationTask

OFFSETS = {
    "paper": np.array([[0.1, -0.1], [0.0, 0.05], [-0.1, 0.1]]),
    "ur5": 0.05
    * np.array(
        [[1, -1, 1, -1, 1, -1], [-1, 1, 0, 1, -1, 0], [0.5, 0.5, -1, 0, 1, -0.5], [-1, 0, 1, -1, 0, 1]]
    ),
}  # rad


def run(preset: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(t s, per-follower ‖q_i − δ_i − q0‖∞ (steps, m) rad, peak |τ| N·m) of one episode."""
    offsets = OFFSETS[preset]
    env = sync_env.parallel_env(preset, task=FormationTask(offsets_rad=offsets))
    law = make_controller("backstepping", env.agent_specs)  # the preset's gains
    obs, _ = env.reset(seed=0)
    t, err, peak = [], [], 0.0
    while env.agents:
        obs, _, _, _, infos = env.step(law.act(obs))
        q0 = env.core.leader()[0][0]
        t.append(env.core.t[0])
        err.append(np.abs(env.core.q[0] - offsets - q0).max(axis=-1))
        peak = max(peak, max(float(np.abs(i["torque"]).max()) for i in infos.values()))
    return np.array(t), np.array(err), peak


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    summary = {}
    for ax, preset in zip(axes, OFFSETS, strict=True):
        t, err, peak = run(preset)
        for i in range(err.shape[1]):
            ax.semilogy(t, np.maximum(err[:, i], 1e-12), lw=1, label=f"follower_{i + 1}")
        ax.axhline(1e-3, color="grey", ls=":", lw=0.8)
        ax.set_title(f"{preset}: backstepping, formation offsets δ_i")
        ax.set_xlabel("time t (s)")
        ax.grid(True, alpha=0.3)
        after = t >= 5.0
        summary[preset] = {
            "max_error_after_5s_rad": float(err[after].max()),
            "error_at_1s_rad": float(err[np.argmin(np.abs(t - 1.0))].max()),
            "peak_torque_Nm": peak,
        }
    axes[0].set_ylabel("‖q_i − δ_i − q0‖∞ (rad)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "formation.png", dpi=110)
    (out / "formation.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/formation"))
