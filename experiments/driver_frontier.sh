#!/usr/bin/env bash
# The reference drivers on the learning-quality episodes (docs/results "Learning quality"): the fixed
# plans, the oracle and the sensing plan at several horizons, on Track 1's {H} and {L, M, H}
# (100 episodes, evaluation seed 0, the discounted return at gamma 0.99); one CSV to stdout.
#
#   experiments/driver_frontier.sh > docs/results/learning-quality/drivers.csv
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SACMOE=${SACMOE:-$root/sacmoe}
echo "plan,set,laps,lap_time,crash_rate,return,discounted_return"
row() {
    local label=$1 set=$2
    shift 2
    "$SACMOE" drive --contexts "$set" --episodes 100 --gamma 0.99 --json "$@" | python3 -c '
import json, sys
v = json.load(sys.stdin); s = v["summary"]
f = lambda x: "" if x is None else f"{x:.4f}"
print(",".join([sys.argv[1], sys.argv[2], f(s["laps"]["mean"]), f(s["lap_time"]["mean"]), f(s["crash_rate"]["mean"]),
    f(s["ret"]["mean"]), f(v["discounted_return"]["mean"])]))' "$label" "$set"
}
for set in track1-eval:H track1-eval:LMH; do
    for mu in 1.0 0.5 0.3; do row "fixed mu $mu" "$set" --assumed-mu "$mu"; done
    row oracle "$set" --plan oracle
    for h in 5 6 8 10 15; do row "sensing h=$h m" "$set" --plan sensing --horizon "$h"; done
done
