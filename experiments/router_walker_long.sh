#!/usr/bin/env bash
# Issue 36 (docs/results/router/): one seed of a cell of configs/tables/router-walker2d.toml
# (CELL; by default sac-moe-A, the paper's configuration with curriculum A; an ablation such as
# CELL=obs-router otherwise) trained past the medium budget towards the paper's 1M steps, and
# analysed on the authors' five frictions at the given budgets (thousands of steps; 300 is the
# medium cell itself: given alone, the seed stops there, as the paired comparison with the told
# router needs).
#   [CELL=obs-router] experiments/router_walker_long.sh SEED OUT 300 400 500 ...
# Resumable: rerunning the same command continues the training where it stopped and skips the
# snapshots taken (a continued run equals an uninterrupted one). Layout in OUT:
#   walker2d/runs/CELL/seed_SEED        the medium cell (300k), as `reproduce` makes it
#   walker2d-long/seed_SEED             a copy of it continued to 1M (`train --resume`);
#                                       walker2d-long/CELL/seed_SEED for another cell
#   snaps/NAME-<k>k, analysis/NAME-<k>k (experiments/router_snapshots.sh), NAME walker-A-sSEED
#                                       for sac-moe-A, walker-CELL-sSEED for another cell
# Runs at the stop-watch of one core (--threads 1). SACMOE_BIN runs a given binary instead of
# the launcher: give a copy outside the clone, so that rebuilding the clone changes no run.
# TABLE reads another copy of the table (one frozen beside that binary, which may not know the
# settings of cells added to the clone's table since).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin=${SACMOE_BIN:-$root/sacmoe}
[ $# -ge 3 ] || { echo "usage: $0 SEED OUT K [K ...] (budgets in thousands of steps, from 300)" >&2; exit 2; }
seed=$1 out=$2
shift 2
table=${TABLE:-$root/configs/tables/router-walker2d.toml}
unit=${CELL:-sac-moe-A}
grep -q "^name = \"$unit\"$" "$table" || { echo "$0: no cell $unit in $table" >&2; exit 2; }
cell="$out/walker2d/runs/$unit/seed_$seed" long="$out/walker2d-long/seed_$seed" name="walker-A-s$seed"
if [ "$unit" != sac-moe-A ]; then long="$out/walker2d-long/$unit/seed_$seed" name="walker-$unit-s$seed"; fi
repro=("$bin" reproduce --table "$table" --preset medium --seeds $((seed + 1)) --out "$out/walker2d" --threads 1)
# One cell's seed is a Slurm array task's work (`--task`), run here by hand.
"${repro[@]}" --task "$unit/$seed"
later=()
for k in "$@"; do
    if [ "$k" = 300 ]; then
        SACMOE_BIN="$bin" "$root/experiments/router_snapshots.sh" "$cell" "$name" "$out" 300
    else
        later+=("$k")
    fi
done
# Only the medium budget asked for: nothing to continue.
[ ${#later[@]} -gt 0 ] || exit 0
if [ ! -d "$long" ]; then
    mkdir -p "$(dirname "$long")"
    cp -r "$cell" "$long.tmp" && rm -f "$long.tmp/finished.json" && mv "$long.tmp" "$long"
fi
SACMOE_BIN="$bin" "$root/experiments/router_snapshots.sh" "$long" "$name" "$out" "${later[@]}" &
[ -f "$long/finished.json" ] || "$bin" train --resume "$long" --steps 1000000 --threads 1
wait
