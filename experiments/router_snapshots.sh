#!/usr/bin/env bash
# Issue 36 (docs/results/router/): while a Walker2d SAC-MoE run trains, copy its checkpoint at
# each of the given budgets (thousands of steps) and analyse it on the authors' five frictions
# as single surfaces, 20 episodes each. The run must checkpoint at least every 10k steps
# (train.checkpoint_every = 10_000, as the router tables' medium preset sets), or have
# finished or stopped at the budget (its final checkpoint).
#   experiments/router_snapshots.sh RUN NAME OUT 300 400 500 ...
# Snapshots go to OUT/snaps/NAME-<k>k, analyses to OUT/analysis/NAME-<k>k; rerunning skips
# the snapshots taken. SACMOE_BIN runs a given binary instead of the launcher.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin=${SACMOE_BIN:-$root/sacmoe}
[ $# -ge 4 ] || { echo "usage: $0 RUN NAME OUT K [K ...] (budgets in thousands of steps)" >&2; exit 2; }
run=$1 name=$2 out=$3
shift 3
for k in "$@"; do
    n=$((k * 1000)) snap="$out/snaps/$name-${k}k"
    [ -f "$snap/checkpoint.ckpt" ] && continue
    while true; do
        # `|| true`: before the run has written progress.csv, pipefail would end the script.
        last=$(tail -n 1 "$run/progress.csv" 2>/dev/null | cut -d, -f1 || true)
        [ "${last:-0}" -ge $((n + 1000)) ] 2>/dev/null && break
        # A run that finished at step n (or stopped there: no training holds its lock, as when
        # `train --resume` reached its --steps): its last checkpoint is that step's.
        [ -f "$run/finished.json" ] && [ "${last:-0}" -ge "$n" ] 2>/dev/null && break
        [ "${last:-0}" -ge "$n" ] 2>/dev/null && flock -n "$run/.sacmoe.lock" true 2>/dev/null && break
        sleep 30
    done
    if [ "$last" -ge $((n + 10000)) ]; then echo "$name: missed the checkpoint of step $n" >&2; continue; fi
    mkdir -p "$snap" "$out/analysis"
    cp "$run"/{checkpoint.ckpt,config.toml,meta.json,progress.csv,eval.csv,monitor.csv} "$snap/"
    "$bin" analyze --run "$snap" --contexts walker-eval:0.01 --contexts walker-eval:0.05 --contexts walker-eval:0.3 \
        --contexts walker-eval:0.5 --contexts walker-eval:1.0 --episodes 20 --out "$out/analysis/$name-${k}k" \
        > "$out/analysis/$name-${k}k.log" 2>&1
done
