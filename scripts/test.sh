#!/usr/bin/env bash
# The whole test suite: sets up libtorch and MuJoCo if needed, then formatting, every crate's
# tests (release profile, the features the launcher builds with: MuJoCo's Walker2d), the
# cluster back-end's tests against a real one-node Slurm (scripts/slurm-local.sh: installed
# and started here when missing, as root; counted as skipped, with the reason, where it cannot
# run), and the Python package's tests (built into the project's venv; pytest with Gymnasium
# and SB3).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# shellcheck source=scripts/env.sh
source scripts/env.sh
cargo fmt --all -- --check
# No circle among any crate's modules (lower modules do not reach up).
python3 scripts/module_arrows.py
# sacmoe-py is a Python extension module: its tests are the Python ones below.
cargo test --release --workspace --exclude sacmoe-py --exclude sacmoe-pyagents --features "$SACMOE_FEATURES" "$@"
slurm_tests=$(grep -c '^#\[ignore = "needs a local Slurm' crates/sacmoe-cli/tests/slurm.rs)
rc=0
started=$(scripts/slurm-local.sh start 2>&1) || rc=$?
echo "$started"
if [ "$rc" = 3 ]; then
    echo "test.sh: SKIPPED $slurm_tests Slurm tests (crates/sacmoe-cli/tests/slurm.rs): ${started##*slurm-local: }"
elif [ "$rc" != 0 ]; then
    echo "test.sh: the local Slurm did not start (exit $rc)" >&2
    exit 1
else
    # Stop the daemons afterwards only if this run started them.
    case "$started" in *"already running"*) ;; *) trap 'scripts/slurm-local.sh stop' EXIT ;; esac
    SLURM_CONF="${SACMOE_SLURM_DIR:-/tmp/sacmoe-slurm}/slurm.conf" \
        cargo test --release -p sacmoe-cli --features "$SACMOE_FEATURES" --test slurm -- --ignored --test-threads=1
fi
scripts/python-package.sh
# The wheel `pip install ./python` would build (no MuJoCo), into target/wheels.
(cd python && VIRTUAL_ENV="$SACMOE_VENV" "$SACMOE_VENV/bin/maturin" build --release --quiet -o "$root/target/wheels")
SACMOE_BIN="$root/target/release/sacmoe" "$SACMOE_VENV/bin/python" -m pytest -q -p no:cacheprovider python/tests
