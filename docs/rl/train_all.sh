#!/usr/bin/env bash
# Every training run behind docs/RL.md's tables: four configurations x three training
# seeds, and PPO with SB3's defaults (episode lengths), two runs at a time (2 cores).
# Usage: bash docs/rl/train_all.sh [RUNS_DIR]   (default runs/; existing runs are skipped)
set -euo pipefail
runs=${1:-runs}
mkdir -p "$runs"
export RL_SCRIPTS; RL_SCRIPTS=$(cd "$(dirname "$0")" && pwd)
jobs=()
for s in 0 1 2; do
  jobs+=("train --out $runs/ppo_plain_s$s --seed $s --total-timesteps 3000000")
  jobs+=("train --out $runs/mappo_s$s --seed $s --critic central --total-timesteps 3000000")
  jobs+=("train --out $runs/ppo_residual_s$s --seed $s --mode residual --residual-scale 0.5 --gae-lambda 1.0 --net-arch 64 64 --total-timesteps 500000")
  jobs+=("train --out $runs/ppo_residual_mass130_s$s --seed $s --mode residual --residual-scale 10 --mass-mismatch 0.3 --gae-lambda 1.0 --net-arch 64 64 --total-timesteps 1000000")
  jobs+=("defaults --out $runs/sb3_defaults_s$s.csv --seed $s")
done
run_one() {
  set -- $1
  kind=$1; shift
  out=$2
  if [ -e "$out" ]; then echo "skip $out (exists)"; return 0; fi
  if [ "$kind" = train ]; then
    cmd=(sync-env train --checkpoint-every 500000 "$@")
  else
    cmd=(python "$RL_SCRIPTS/sb3_defaults_check.py" "$@")
  fi
  if "${cmd[@]}" > "$out.log" 2>&1; then echo "done $out"; else echo "FAILED $out (see $out.log)"; return 1; fi
}
export -f run_one
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run_one "$@"' _ {}
