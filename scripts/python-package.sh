#!/usr/bin/env bash
# Builds the `sacmoe` Python package (crates/sacmoe-py + python/sacmoe) with MuJoCo's Walker2d
# and installs it, editable, into the project's venv (scripts/env.sh), with what its tests
# need: pinned maturin, pytest, stable-baselines3 and tensorboard. Then the agents extension
# (python/agents, sacmoe.SAC / SACMoE), linked against the venv's torch. Idempotent; a rebuild takes seconds when
# nothing changed.
#   scripts/python-package.sh            then   $SACMOE_VENV/bin/python -c 'import sacmoe'
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=scripts/env.sh
source "$root/scripts/env.sh"
py="$SACMOE_VENV/bin/python"
pins=(maturin==1.16.0 pytest==9.2.0 stable-baselines3==2.7.1 tensorboard==2.22.0 "gymnasium==$SACMOE_GYMNASIUM_VERSION")
if ! "$py" -c 'import maturin, pytest, stable_baselines3, tensorboard' 2>/dev/null; then
    echo "sacmoe: installing ${pins[*]} into $SACMOE_VENV (one time)" >&2
    "$py" -m pip install -q --disable-pip-version-check "${pins[@]}"
fi
cd "$root/python"
VIRTUAL_ENV="$SACMOE_VENV" "$SACMOE_VENV/bin/maturin" develop --release --quiet --features mujoco >&2
# sacmoe.SAC / sacmoe.SACMoE: the trainer, linked against this venv's torch (its libtorch).
cd "$root/python/agents"
VIRTUAL_ENV="$SACMOE_VENV" "$SACMOE_VENV/bin/maturin" develop --release --quiet >&2
