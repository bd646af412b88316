# shellcheck shell=bash
# Source this file: it makes sure the pinned libtorch is installed (a project virtualenv in a
# cache folder outside the clone, keyed by the pinned versions) and exports what cargo and the
# binary need. Idempotent and quiet once set up.
#
#   source scripts/env.sh
#
# SACMOE_CACHE overrides the cache folder (default: ~/.cache/sacmoe).

SACMOE_TORCH_VERSION=2.11.0
SACMOE_PY=${SACMOE_PY:-python3}
SACMOE_CACHE=${SACMOE_CACHE:-$HOME/.cache/sacmoe}
SACMOE_PYVER=$("$SACMOE_PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")') || {
    echo "sacmoe: python3 is needed to install libtorch (the PyPI torch wheel); install Python 3.9+ and retry" >&2
    return 1 2>/dev/null || exit 1
}
SACMOE_VENV="$SACMOE_CACHE/venv-py$SACMOE_PYVER-torch$SACMOE_TORCH_VERSION"

sacmoe_setup_torch() {
    local venv=$1
    echo "sacmoe: first use: installing torch==$SACMOE_TORCH_VERSION into $venv (one time, 2-3 minutes, about 5 GB)" >&2
    rm -rf "$venv.tmp"
    mkdir -p "$(dirname "$venv")"
    "$SACMOE_PY" -m venv "$venv.tmp" || return 1
    # The PyPI wheel is the CUDA build: libtorch.so links libtorch_cuda.so, which needs the CUDA
    # libraries at load time even on a CPU-only machine, so the full wheel with its nvidia
    # dependencies is installed. The same venv then serves `--device cuda` on a GPU machine.
    "$venv.tmp/bin/python" -m pip install -q --disable-pip-version-check "torch==$SACMOE_TORCH_VERSION" numpy || return 1
    "$venv.tmp/bin/python" -c 'import torch; torch.zeros(1)' || return 1
    mv "$venv.tmp" "$venv"
}

if [ ! -x "$SACMOE_VENV/bin/python" ]; then
    sacmoe_setup_torch "$SACMOE_VENV" || {
        echo "sacmoe: installing torch failed (see above); check that PyPI is reachable and retry" >&2
        return 1 2>/dev/null || exit 1
    }
fi

SACMOE_LIBTORCH="$SACMOE_VENV/lib/python$SACMOE_PYVER/site-packages/torch"
export SACMOE_CACHE SACMOE_VENV SACMOE_LIBTORCH
export SACMOE_LIBTORCH_LIB="$SACMOE_LIBTORCH/lib"
export LIBTORCH_USE_PYTORCH=1
# torch-sys asks this interpreter where libtorch is.
export PATH="$SACMOE_VENV/bin:$PATH"
export LD_LIBRARY_PATH="$SACMOE_LIBTORCH_LIB${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
