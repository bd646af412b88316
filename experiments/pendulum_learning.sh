#!/usr/bin/env bash
# Learning check of the SAC core and MoE issues: SAC (or SAC-MoE with ALGO=sac-moe) on
# Pendulum-v1 for 15000 steps, seeds 0 1 2, then a 10-episode deterministic evaluation of each.
# Prints one line per seed and the mean. PRECISION=bf16 trains with bf16 products.
#   [ALGO=sac-moe] [PRECISION=bf16] experiments/pendulum_learning.sh [OUT_DIR] [SEEDS...]
# SACMOE_BIN runs a given binary instead of the launcher.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin=${SACMOE_BIN:-$root/sacmoe}
algo=${ALGO:-sac}
precision=${PRECISION:-f32}
out=${1:-$root/runs/pendulum-learning-$algo-$precision}
shift || true
seeds=("${@:-0 1 2}")
# shellcheck disable=SC2206
seeds=(${seeds[@]})
mkdir -p "$out"
for s in "${seeds[@]}"; do
    run="$out/seed_$s"
    [ -f "$run/checkpoint.ckpt" ] || "$bin" train --env pendulum --algo "$algo" --steps 15000 --seed "$s" --precision "$precision" --out "$run"
    "$bin" eval --run "$run" --episodes 10 --json > "$run/final_eval.json"
    python3 -c "import json,sys; d=json.load(open('$run/final_eval.json')); print(f'seed $s: mean_return {d[\"mean_return\"]:.1f} +- {d[\"std_return\"]:.1f}')"
done
python3 - "$out" "${seeds[@]}" <<'PY'
import json, sys
out, seeds = sys.argv[1], sys.argv[2:]
r = [json.load(open(f"{out}/seed_{s}/final_eval.json"))["mean_return"] for s in seeds]
print(f"mean over {len(r)} seeds: {sum(r) / len(r):.1f}; worst {min(r):.1f}")
PY
