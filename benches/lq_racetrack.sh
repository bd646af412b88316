#!/usr/bin/env bash
# Learning-quality runs on Track 1 (README "Learning quality"): trains ALGO with curriculum
# CURRICULUM for STEPS steps on each seed in SEEDS (the quick preset's sizes: state
# observation, [128, 128] networks; EXTRA adds --set overrides), then evaluates each run
# deterministically on EPISODES episodes of every set in EVAL_SETS, and writes one JSON line
# per run and set to OUT/results.jsonl. Runs that finished are evaluated again, not retrained.
#
#   ALGO=sac CURRICULUM=C STEPS=150000 SEEDS="0 1 2" OUT=~/.cache/sacmoe/experiments/lq benches/lq_racetrack.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SACMOE=${SACMOE:-$root/sacmoe}
ALGO=${ALGO:-sac}
CURRICULUM=${CURRICULUM:-C}
STEPS=${STEPS:-150000}
SEEDS=${SEEDS:-0 1 2}
EPISODES=${EPISODES:-50}
EVAL_SETS=${EVAL_SETS:-track1-eval:H track1-eval:LMH}
OUT=${OUT:-$HOME/.cache/sacmoe/experiments/lq}
TAG=${TAG:-$ALGO-$CURRICULUM-$STEPS}
EXTRA=${EXTRA:-}
mkdir -p "$OUT/runs"
for seed in $SEEDS; do
    run="$OUT/runs/$TAG/seed_$seed"
    if [ ! -f "$run/checkpoint.ckpt" ] || ! grep -q "steps = $STEPS" "$run/config.toml" 2>/dev/null; then
        sets=(--set 'env.racetrack.observation="state"' --set 'sac.actor_hidden=[128, 128]'
            --set 'sac.critic_hidden=[128, 128]' --set "train.curriculum=\"$CURRICULUM\""
            --set 'train.eval_every=0' --set 'train.log_every=1000')
        for e in $EXTRA; do sets+=(--set "$e"); done
        if [ -d "$run" ]; then
            "$SACMOE" train --resume "$run" --steps "$STEPS"
        else
            "$SACMOE" train --env racetrack-track1 --algo "$ALGO" --steps "$STEPS" --seed "$seed" --out "$run" "${sets[@]}"
        fi
    fi
    for set in $EVAL_SETS; do
        json=$("$SACMOE" eval --run "$run" --contexts "$set" --episodes "$EPISODES" --json)
        python3 -c '
import json, sys
v = json.loads(sys.argv[1]); m = v["metrics"]
print(json.dumps({"tag": sys.argv[2], "seed": int(sys.argv[3]), "set": sys.argv[4],
    "laps": m["laps"]["mean"], "lap_time": m["lap_time"]["mean"], "crash_rate": m["crashed"]["mean"],
    "return": v["mean_return"]}))' "$json" "$TAG" "$seed" "$set" >> "$OUT/results.jsonl"
    done
done
