#!/usr/bin/env bash
# Learning-quality runs (docs/results "Learning quality"): trains ALGO on ENV with curriculum
# CURRICULUM for STEPS steps on each seed in SEEDS, then evaluates each run deterministically
# on EPISODES episodes of every set in EVAL_SETS and writes one JSON line per run and set
# (every metric's mean, and the return) to OUT/results.jsonl. Runs that finished are evaluated
# again, not retrained; a run folder left by a stopped run is resumed.
#   racetrack-track1 (default): the quick preset's sizes (state observation, [128, 128]
#     networks), sets {H} and {L, M, H} of track1-eval;
#   walker2d: configs/sac-moe-walker2d.toml (SAC's [256, 256] networks, learning_starts 10k),
#     sets {1.0}, {0.1} and alternating {0.1, 1.0} of walker-eval.
# EXTRA adds --set overrides (space-separated KEY=VALUE words).
#
#   ALGO=sac CURRICULUM=C STEPS=150000 SEEDS="0 1 2" OUT=~/.cache/sacmoe/experiments/lq experiments/lq_runs.sh
#   ENV=walker2d CURRICULUM=A STEPS=300000 OUT=~/.cache/sacmoe/experiments/lq experiments/lq_runs.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SACMOE=${SACMOE:-$root/sacmoe}
ENV=${ENV:-racetrack-track1}
ALGO=${ALGO:-sac}
CURRICULUM=${CURRICULUM:-C}
STEPS=${STEPS:-150000}
SEEDS=${SEEDS:-0 1 2}
OUT=${OUT:-$HOME/.cache/sacmoe/experiments/lq}
EXTRA=${EXTRA:-}
case "$ENV" in
    racetrack-track1)
        EPISODES=${EPISODES:-50}
        EVAL_SETS=${EVAL_SETS:-track1-eval:H track1-eval:LMH}
        TAG=${TAG:-$ALGO-$CURRICULUM-$STEPS}
        base=(--env racetrack-track1 --set 'env.racetrack.observation="state"'
            --set 'sac.actor_hidden=[128, 128]' --set 'sac.critic_hidden=[128, 128]') ;;
    walker2d)
        EPISODES=${EPISODES:-10}
        EVAL_SETS=${EVAL_SETS:-walker-eval:1.0 walker-eval:0.1 walker-eval:0.1,1.0}
        TAG=${TAG:-walker-$ALGO-$CURRICULUM-$STEPS}
        base=(--config "$root/configs/sac-moe-walker2d.toml") ;;
    *) echo "lq_runs.sh: ENV must be racetrack-track1 or walker2d, not $ENV" >&2; exit 2 ;;
esac
mkdir -p "$OUT/runs"
for seed in $SEEDS; do
    run="$OUT/runs/$TAG/seed_$seed"
    # `done` is written only after a training that exited 0: a stopped run (Ctrl-C, the end of
    # a session) has a checkpoint too, and is resumed, not evaluated half-trained.
    if [ ! -f "$run/done" ] || ! grep -q "steps = $STEPS" "$run/config.toml" 2>/dev/null; then
        sets=("${base[@]}" --set "train.curriculum=\"$CURRICULUM\"" --set 'train.eval_every=0'
            --set 'train.log_every=1000')
        for e in $EXTRA; do sets+=(--set "$e"); done
        if [ -d "$run" ]; then
            "$SACMOE" train --resume "$run" --steps "$STEPS"
        else
            "$SACMOE" train --algo "$ALGO" --steps "$STEPS" --seed "$seed" --out "$run" "${sets[@]}"
        fi
        touch "$run/done"
    fi
    for set in $EVAL_SETS; do
        "$SACMOE" eval --run "$run" --contexts "$set" --episodes "$EPISODES" --json |
            python3 "$root/experiments/eval_row.py" tag="$TAG" seed="$seed" set="$set" >> "$OUT/results.jsonl"
    done
done
