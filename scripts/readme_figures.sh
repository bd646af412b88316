#!/usr/bin/env bash
# Regenerates the README's figures (seconds). Usage: scripts/readme_figures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p docs/img
./sacmoe render --env racetrack-track1 --context track1-eval:LMH --assumed-mu 1.0 --assumed-mu 0.5 --assumed-mu 0.3 \
  --episode 1 --out docs/img/track1-eval-LMH-driver.png
./sacmoe render --env racetrack-track2 --context track2-eval:LMH --assumed-mu 1.0 --assumed-mu 0.3 \
  --episode 0 --out docs/img/track2-eval-LMH-driver.png
