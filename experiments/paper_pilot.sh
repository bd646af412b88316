#!/usr/bin/env bash
# Training speed of one run at the paper preset's sizes, on one core each (what a Slurm task of
# `reproduce --preset paper` gets): SAC and SAC-MoE on Track 1 (the grid-state observation,
# [256, 256] networks) and on Walker2d, STEPS steps each with learning from step 100, two runs
# at a time (one per core). Prints one line per run: env, algo, steps/s. The README's table of
# what a paper-preset table costs on a cluster comes from these numbers.
#   STEPS=3000 experiments/paper_pilot.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SACMOE=${SACMOE:-$root/sacmoe}
STEPS=${STEPS:-3000}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
pilot() {
    local env=$1 algo=$2 config=$3
    local line
    line=$("$SACMOE" train --config "$config" --algo "$algo" --steps "$STEPS" --out "$tmp/$env-$algo" \
        --set sac.learning_starts=100 --set train.eval_every=0 2>&1 | grep -o '([0-9]* steps/s)' | tr -d '()')
    echo "$env $algo ${line% steps/s}"
}
cores=$(nproc)
pilot racetrack sac "$root/configs/sac-moe-racetrack.toml" &
[ "$cores" -ge 2 ] || wait
pilot racetrack sac-moe "$root/configs/sac-moe-racetrack.toml" &
wait
pilot walker2d sac "$root/configs/sac-moe-walker2d.toml" &
[ "$cores" -ge 2 ] || wait
pilot walker2d sac-moe "$root/configs/sac-moe-walker2d.toml" &
wait
