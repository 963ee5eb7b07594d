"""Does the env's return rank policies the way their errors do? Reads the results.json
of ``sync-env evaluate`` and prints Spearman's rank correlation between the return and
the RMS tracking error, over the table's rows (configurations) and over every single
rollout (each training run on each evaluation seed).

    python docs/rl/rank_agreement.py results/rl/nominal/results.json
"""

from __future__ import annotations

import json
import sys

import numpy as np


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Rank correlation (no ties expected in these continuous figures)."""
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def main(path: str) -> None:
    results = json.load(open(path))
    rows, returns, errors = [], [], []
    for label, entry in results["policies"].items():
        ret = np.asarray(entry["per_seed"]["return"])
        err = np.asarray(entry["per_seed"]["rms_tracking"])
        rows.append((label, ret.mean(), err.mean()))
        returns.extend(ret)
        errors.extend(err)
    rows.sort(key=lambda r: -r[1])
    print("by return:", " > ".join(f"{label} ({ret:.0f}, {err:.2g} rad)" for label, ret, err in rows))
    by_row = spearman(np.array([r[1] for r in rows]), -np.array([r[2] for r in rows]))
    by_rollout = spearman(np.array(returns), -np.array(errors))
    head = f"Spearman(return, -RMS tracking): rows {by_row:.3f} ({len(rows)}), "
    print(head + f"rollouts {by_rollout:.3f} ({len(returns)})")


if __name__ == "__main__":
    main(sys.argv[1])
