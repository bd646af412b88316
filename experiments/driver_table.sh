#!/usr/bin/env bash
# The reference driver on every evaluation surface set of both tracks, for three assumed
# frictions: a Markdown table of laps / lap time (s) / crash rate (200 episodes each).
#   experiments/driver_table.sh [EPISODES]
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-200}
bin=${SACMOE_BIN:-./sacmoe}
echo "| track | set | assumed mu 1.0 | assumed mu 0.5 | assumed mu 0.3 |"
echo "|---|---|---|---|---|"
for track in 1 2; do
  for set in L M H LM LH MH LMH; do
    row="| $track | {$set} |"
    for mu in 1.0 0.5 0.3; do
      cell=$("$bin" drive --env "racetrack-track$track" --context "track$track-eval:$set" --assumed-mu "$mu" \
        --episodes "$n" --json | python3 -c '
import json, sys
s = json.load(sys.stdin)["summary"]
t = s["lap_time"]["mean"]
print("%.2f / %s / %.2f" % (s["laps"]["mean"], "-" if t is None else "%.1f" % t, s["crash_rate"]["mean"]))')
      row="$row $cell |"
    done
    echo "$row"
  done
done
