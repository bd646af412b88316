#!/usr/bin/env bash
# Learning parity of bf16 against f32 (issue "The fastest SAC on a CPU", item 4): Walker2d
# 100k steps (configs/sac-moe-walker2d.toml: [256, 256] SAC networks, the MoE actor at its
# defaults, learning from step 10k, uniform curriculum A over walker-train), SAC and SAC-MoE,
# seeds 0 1 2, each in f32 and bf16, JOBS trainings at once (one core each), seed by seed; each
# run, once trained, is evaluated deterministically on 10 episodes of {1.0} and of the
# alternating {0.1, 1.0} (one JSON line per set into its parity.jsonl). At the end all lines go
# into OUT/parity.jsonl, experiments/bf16_parity_summary.py prints the table, and `sacmoe plot`
# draws the training curves (mean and 95% CI over seeds) of all four into
# OUT/walker-curves.png. Finished runs are kept; a stopped one is resumed.
# RACETRACK=1 adds one racetrack quick cell (SAC-MoE, curriculum C, 36k steps, the quick
# preset's sizes) in both modes.
#   OUT=~/.cache/sacmoe/experiments/bf16 JOBS=2 experiments/bf16_parity.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SACMOE=${SACMOE:-$root/sacmoe}
OUT=${OUT:-$HOME/.cache/sacmoe/experiments/bf16}
JOBS=${JOBS:-2}
STEPS=${STEPS:-100000}
SEEDS=${SEEDS:-0 1 2}
mkdir -p "$OUT"
jobs=()
# Seed by seed, so that every finished prefix compares the four on the same seeds.
for seed in $SEEDS; do
    for algo in sac sac-moe; do
        for precision in f32 bf16; do
            jobs+=("walker $algo $precision $seed")
        done
    done
done
if [ "${RACETRACK:-0}" = 1 ]; then
    for precision in f32 bf16; do
        for seed in $SEEDS; do jobs+=("racetrack sac-moe $precision $seed"); done
    done
fi
one() {
    read -r env algo precision seed <<<"$1"
    local run="$OUT/$env-$algo-$precision/seed_$seed" sets
    [ -s "$run/parity.jsonl" ] && return 0
    if [ "$env" = walker ]; then
        args=(--config "$root/configs/sac-moe-walker2d.toml" --steps "$STEPS" --set 'train.curriculum="A"')
        sets="walker-eval:1.0 walker-eval:0.1,1.0"
    else
        args=(--config "$root/configs/sac-moe-racetrack.toml" --steps 36000 --set 'train.curriculum="C"'
            --set 'env.racetrack.observation="state"' --set 'sac.actor_hidden=[128, 128]'
            --set 'sac.critic_hidden=[128, 128]')
        sets="track1-eval:H track1-eval:LMH"
    fi
    if [ -f "$run/done" ]; then
        :
    elif [ -d "$run" ]; then
        "$SACMOE" train --resume "$run" || return 1
    else
        "$SACMOE" train --algo "$algo" --precision "$precision" --seed "$seed" --out "$run" "${args[@]}" \
            --set train.eval_every=0 --set train.log_every=1000 || return 1
    fi
    touch "$run/done"
    local rows="$run/parity.jsonl.tmp"
    : >"$rows"
    for set in $sets; do
        "$SACMOE" eval --run "$run" --contexts "$set" --episodes 10 --json |
            python3 "$root/experiments/eval_row.py" env="$env" algo="$algo" precision="$precision" seed="$seed" set="$set" >>"$rows"
    done
    mv "$rows" "$run/parity.jsonl"
}
export -f one
export OUT STEPS SACMOE root
printf '%s\n' "${jobs[@]}" | xargs -P "$JOBS" -I{} bash -c 'one "$@"' _ {}
cat "$OUT"/*/seed_*/parity.jsonl >"$OUT/parity.jsonl"
python3 "$root/experiments/bf16_parity_summary.py" "$OUT"
"$SACMOE" plot "$OUT"/walker-sac-f32 "$OUT"/walker-sac-bf16 "$OUT"/walker-sac-moe-f32 "$OUT"/walker-sac-moe-bf16 \
    --out "$OUT/walker-curves.png"
