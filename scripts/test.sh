#!/usr/bin/env bash
# The whole test suite: sets up libtorch and MuJoCo if needed, then formatting, every crate's
# tests (release profile, the features the launcher builds with: MuJoCo's Walker2d), and the
# Python package's tests (built into the project's venv; pytest with Gymnasium and SB3).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# shellcheck source=scripts/env.sh
source scripts/env.sh
cargo fmt --all -- --check
# sacmoe-py is a Python extension module: its tests are the Python ones below.
cargo test --release --workspace --exclude sacmoe-py --features "$SACMOE_FEATURES" "$@"
scripts/python-package.sh
# The wheel `pip install ./python` would build (no MuJoCo), into target/wheels.
(cd python && VIRTUAL_ENV="$SACMOE_VENV" "$SACMOE_VENV/bin/maturin" build --release --quiet -o "$root/target/wheels")
SACMOE_BIN="$root/target/release/sacmoe" "$SACMOE_VENV/bin/python" -m pytest -q -p no:cacheprovider python/tests
