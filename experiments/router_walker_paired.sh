#!/usr/bin/env bash
# Issue 36 (docs/results/router/, "Left for the next sessions"): one seed of the paper's
# Walker2d cell (sac-moe-A of configs/tables/router-walker2d.toml) trained to the medium budget
# (300k) and evaluated by `reproduce`, then analysed at 300k on the authors' five frictions, to
# pair seed by seed with the told router's seeds (cell mode-loss, trained on an AMD Zen 5: run
# this on the same machine type). CELL=mode-loss remakes a told seed the same way.
#   experiments/router_walker_paired.sh SEED OUT
# Resumable: rerunning continues the training where it stopped and skips a finished analysis.
# Runs at the stop-watch of one core (--threads 1). SACMOE_BIN runs a given binary (a copy
# outside the clone, so that rebuilding the clone changes no run); TABLE another copy of the table.
# Afterwards, the seeds' distances: OUT/walker2d's seeds CSV through experiments/paired.py.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin=${SACMOE_BIN:-$root/sacmoe}
[ $# -eq 2 ] || { echo "usage: $0 SEED OUT" >&2; exit 2; }
seed=$1 out=$2
table=${TABLE:-$root/configs/tables/router-walker2d.toml}
unit=${CELL:-sac-moe-A}
grep -q "^name = \"$unit\"$" "$table" || { echo "$0: no cell $unit in $table" >&2; exit 2; }
name="walker-A-s$seed"
[ "$unit" = sac-moe-A ] || name="walker-$unit-s$seed"
"$bin" reproduce --table "$table" --preset medium --seeds 3 --out "$out/walker2d" --threads 1 --task "$unit/$seed"
SACMOE_BIN="$bin" "$root/experiments/router_snapshots.sh" "$out/walker2d/runs/$unit/seed_$seed" "$name" "$out" 300
