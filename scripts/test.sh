#!/usr/bin/env bash
# The whole test suite: sets up libtorch and MuJoCo if needed, then formatting and every
# crate's tests (release profile, the features the launcher builds with: MuJoCo's Walker2d).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# shellcheck source=scripts/env.sh
source scripts/env.sh
cargo fmt --all -- --check
cargo test --release --workspace --features "$SACMOE_FEATURES" "$@"
