#!/usr/bin/env bash
# Issue 36 (docs/results/router/): one seed of Walker2d's SAC-MoE (curriculum A, the paper's
# configuration: cell sac-moe-A of configs/tables/router-walker2d.toml) trained past the medium
# budget towards the paper's 1M steps, and analysed on the authors' five frictions at the
# given budgets (thousands of steps; 300 is the medium cell itself).
#   experiments/router_walker_long.sh SEED OUT 300 400 500 ...
# Resumable: rerunning the same command continues the training where it stopped and skips the
# snapshots taken (a continued run equals an uninterrupted one). Layout in OUT:
#   walker2d/runs/sac-moe-A/seed_SEED   the medium cell (300k), as `reproduce` makes it
#   walker2d-long/seed_SEED             a copy of it continued to 1M (`train --resume`)
#   snaps/walker-A-sSEED-<k>k, analysis/walker-A-sSEED-<k>k   (experiments/router_snapshots.sh)
# Runs at the stop-watch of one core (--threads 1). SACMOE_BIN runs a given binary instead of
# the launcher: give a copy outside the clone, so that rebuilding the clone changes no run.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin=${SACMOE_BIN:-$root/sacmoe}
[ $# -ge 3 ] || { echo "usage: $0 SEED OUT K [K ...] (budgets in thousands of steps, from 300)" >&2; exit 2; }
seed=$1 out=$2
shift 2
table="$root/configs/tables/router-walker2d.toml"
cell="$out/walker2d/runs/sac-moe-A/seed_$seed" long="$out/walker2d-long/seed_$seed" name="walker-A-s$seed"
repro=("$bin" reproduce --table "$table" --preset medium --seeds $((seed + 1)) --out "$out/walker2d" --threads 1)
# One cell's seed is a Slurm array task's work (`--task`), run here by hand.
"${repro[@]}" --task "sac-moe-A/$seed"
later=()
for k in "$@"; do
    if [ "$k" = 300 ]; then
        SACMOE_BIN="$bin" "$root/experiments/router_snapshots.sh" "$cell" "$name" "$out" 300
    else
        later+=("$k")
    fi
done
if [ ! -d "$long" ]; then
    mkdir -p "$(dirname "$long")"
    cp -r "$cell" "$long.tmp" && rm -f "$long.tmp/finished.json" && mv "$long.tmp" "$long"
fi
if [ ${#later[@]} -gt 0 ]; then
    SACMOE_BIN="$bin" "$root/experiments/router_snapshots.sh" "$long" "$name" "$out" "${later[@]}" &
fi
[ -f "$long/finished.json" ] || "$bin" train --resume "$long" --steps 1000000 --threads 1
wait
