#!/usr/bin/env bash
# The two results tables of docs/RL.md, from the runs of train_all.sh (or the committed
# models: bash docs/rl/evaluate_all.sh docs/models OUT_DIR).
# Usage: bash docs/rl/evaluate_all.sh [RUNS_DIR] [OUT_DIR]   (defaults: runs results/rl)
set -euo pipefail
runs=${1:-runs}
out=${2:-results/rl}
mkdir -p "$out"
seeds=(--seeds 0 1 2 3 4)
group() {  # --policy LABEL=RUNS/NAME_s0 --policy LABEL=RUNS/NAME_s1 ...
  for s in 0 1 2; do printf -- '--policy %s=%s/%s_s%s ' "$1" "$runs" "$2" "$s"; done
}
# shellcheck disable=SC2046
sync-env evaluate --scenario rl "${seeds[@]}" --out "$out/nominal" \
  --policy backstepping --policy rbf --policy pd \
  $(group ppo-plain ppo_plain) $(group mappo mappo) $(group ppo-residual ppo_residual) \
  $(group ppo-residual-mass130 ppo_residual_mass130)
# shellcheck disable=SC2046
sync-env evaluate --scenario rl --mass-mismatch 0.3 "${seeds[@]}" --out "$out/mass130" \
  --policy backstepping --policy rbf --policy pd \
  $(group ppo-plain ppo_plain) $(group mappo mappo) $(group ppo-residual ppo_residual) \
  $(group ppo-residual-mass130 ppo_residual_mass130)
