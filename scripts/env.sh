# shellcheck shell=bash
# Source this file: it makes sure the pinned libtorch is installed (a project virtualenv in a
# cache folder outside the clone, keyed by the pinned versions) and exports what cargo and the
# binary need. Idempotent and quiet once set up.
#
#   source scripts/env.sh
#
# SACMOE_CACHE overrides the cache folder (default: ~/.cache/sacmoe).

SACMOE_TORCH_VERSION=2.11.0
# MuJoCo: the version mujoco-rs 7.0.0 binds (its shared library and headers come in the PyPI
# wheel), and the Gymnasium whose walker2d_v5.xml the Walker2d environment loads.
SACMOE_MUJOCO_VERSION=3.17.0
SACMOE_GYMNASIUM_VERSION=1.2.2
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

SACMOE_SITE="$SACMOE_VENV/lib/python$SACMOE_PYVER/site-packages"
if [ ! -f "$SACMOE_SITE/mujoco/libmujoco.so.$SACMOE_MUJOCO_VERSION" ] ||
    [ ! -d "$SACMOE_SITE/gymnasium-$SACMOE_GYMNASIUM_VERSION.dist-info" ] || [ ! -d "$SACMOE_SITE/imageio" ]; then
    echo "sacmoe: installing MuJoCo $SACMOE_MUJOCO_VERSION and Gymnasium $SACMOE_GYMNASIUM_VERSION into $SACMOE_VENV (one time, under a minute)" >&2
    "$SACMOE_VENV/bin/python" -m pip install -q --disable-pip-version-check \
        "mujoco==$SACMOE_MUJOCO_VERSION" "gymnasium[mujoco]==$SACMOE_GYMNASIUM_VERSION" || {
        echo "sacmoe: installing MuJoCo failed (see above); check that PyPI is reachable and retry" >&2
        return 1 2>/dev/null || exit 1
    }
fi
# mujoco-rs links `libmujoco.so` from MUJOCO_DYNAMIC_LINK_DIR; the wheel ships only the
# versioned file, so a folder in the cache holds the two names pointing at it.
SACMOE_MUJOCO_LIB="$SACMOE_CACHE/mujoco-$SACMOE_MUJOCO_VERSION/lib"
if [ ! -e "$SACMOE_MUJOCO_LIB/libmujoco.so" ]; then
    mkdir -p "$SACMOE_MUJOCO_LIB"
    ln -sf "$SACMOE_SITE/mujoco/libmujoco.so.$SACMOE_MUJOCO_VERSION" "$SACMOE_MUJOCO_LIB/libmujoco.so.$SACMOE_MUJOCO_VERSION"
    ln -sf "libmujoco.so.$SACMOE_MUJOCO_VERSION" "$SACMOE_MUJOCO_LIB/libmujoco.so"
fi
export MUJOCO_DYNAMIC_LINK_DIR="$SACMOE_MUJOCO_LIB"
# The Walker2d environment reads Gymnasium's model from here (not a copy in the repository),
# unless the user points it at another model.
export SACMOE_WALKER2D_XML="${SACMOE_WALKER2D_XML:-$SACMOE_SITE/gymnasium/envs/mujoco/assets/walker2d_v5.xml}"
# The cargo features the launcher and the test command build with.
export SACMOE_FEATURES=mujoco

SACMOE_LIBTORCH="$SACMOE_SITE/torch"
export SACMOE_CACHE SACMOE_VENV SACMOE_LIBTORCH
export SACMOE_LIBTORCH_LIB="$SACMOE_LIBTORCH/lib"
export LIBTORCH_USE_PYTORCH=1
# torch-sys asks this interpreter where libtorch is.
export PATH="$SACMOE_VENV/bin:$PATH"
export LD_LIBRARY_PATH="$SACMOE_LIBTORCH_LIB:$SACMOE_MUJOCO_LIB${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
