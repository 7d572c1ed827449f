#!/usr/bin/env bash
# One-time (idempotent) setup of everything mjdrive needs that cargo does not fetch:
#   - Debian packages: OSMesa (headless GL for MuJoCo's offscreen renderer), pkg-config,
#     libhdf5-dev (the HDF5 C library behind the datasets), fonts-dejavu-core (the font
#     embedded in the charts at build time).
#   - MuJoCo 3.17.0's C library, taken from the PyPI wheel `mujoco==3.17.0`.
#   - libtorch 2.15.0 (for the learned drivers), taken from the PyPI wheel `torch==2.15.0`.
# Everything downloaded lands in .deps/ (git-ignored). A re-run with everything in
# place touches no network.
#
# Layout produced:
#   .deps/cache/                     downloaded wheels (kept, so a re-extract needs no network)
#   .deps/mujoco/lib/libmujoco.so.3.17.0 and the libmujoco.so symlink
#   .deps/libtorch/{include,lib,build-version}   libtorch 2.15.0 for tch (CPU set)
# .cargo/config.toml points MUJOCO_DYNAMIC_LINK_DIR at .deps/mujoco/lib and build.rs
# bakes that folder into the binaries' rpath, so `bench` runs with no environment.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEPS="$ROOT/.deps"
CACHE="$DEPS/cache"
MUJOCO_VERSION="3.17.0"
mkdir -p "$CACHE"

log() { echo "[setup] $*" >&2; }

# --- Debian packages -------------------------------------------------------
APT_PACKAGES=(libosmesa6-dev pkg-config unzip libhdf5-dev fonts-dejavu-core)
missing=()
for p in "${APT_PACKAGES[@]}"; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
    log "installing Debian packages: ${missing[*]}"
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# --- rustfmt and clippy (the test command checks formatting and lints) -------
for c in rustfmt clippy; do
    sub=$([ "$c" = rustfmt ] && echo fmt || echo clippy)
    if ! cargo "$sub" --version >/dev/null 2>&1; then
        log "adding the $c component"
        rustup component add "$c" >&2 || { log "error: cargo $sub is missing and rustup could not add $c"; exit 1; }
    fi
done

# --- MuJoCo C library from the PyPI wheel ----------------------------------
MJ_LIB_DIR="$DEPS/mujoco/lib"
MJ_SO="$MJ_LIB_DIR/libmujoco.so.$MUJOCO_VERSION"
if [ ! -f "$MJ_SO" ]; then
    wheel=$(ls "$CACHE"/mujoco-"$MUJOCO_VERSION"-*.whl 2>/dev/null | head -n 1 || true)
    if [ -z "$wheel" ]; then
        log "downloading mujoco==$MUJOCO_VERSION wheel from PyPI"
        # The C library inside is the same for every CPython tag; pin the platform so the
        # download does not depend on the local interpreter.
        python3 -m pip download --no-deps --only-binary=:all: \
            --platform manylinux_2_28_x86_64 --python-version 3.11 \
            "mujoco==$MUJOCO_VERSION" -d "$CACHE" >&2
        wheel=$(ls "$CACHE"/mujoco-"$MUJOCO_VERSION"-*.whl | head -n 1)
    fi
    log "extracting libmujoco.so.$MUJOCO_VERSION from $(basename "$wheel")"
    tmp=$(mktemp -d)
    unzip -q -o "$wheel" "mujoco/libmujoco.so.$MUJOCO_VERSION" -d "$tmp"
    mkdir -p "$MJ_LIB_DIR"
    mv "$tmp/mujoco/libmujoco.so.$MUJOCO_VERSION" "$MJ_SO.partial"
    mv "$MJ_SO.partial" "$MJ_SO"
    rm -rf "$tmp"
fi
ln -sfn "libmujoco.so.$MUJOCO_VERSION" "$MJ_LIB_DIR/libmujoco.so"

# --- libtorch 2.15.0 (tch 0.27) from the PyPI wheels -------------------------
# Only registries are reachable, so libtorch comes out of the `torch==2.15.0` wheel:
# headers and the slim CPU set of libraries (libtorch_cpu, libtorch, libc10, libgomp),
# plus libcudart/libcupti from the CUDA 13.2.86 wheels, which libtorch_cpu loads (not
# uses) on CPU. `build-version` tells torch-sys which version it links. To use a CUDA
# libtorch instead, point LIBTORCH at it (README, "GPU").
TORCH_VERSION="2.15.0"
CUDA_WHEELS_VERSION="13.2.86"
LT="$DEPS/libtorch"
if [ ! -f "$LT/build-version" ] || [ "$(cat "$LT/build-version")" != "$TORCH_VERSION" ]; then
    TC="$CACHE/torch"
    mkdir -p "$TC"
    # Platform tags pinned so the download does not depend on the local interpreter.
    PLAT=(--platform manylinux_2_28_x86_64 --platform manylinux_2_25_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64)
    fetch() {  # fetch NAME VERSION GLOB
        if ! ls "$TC"/$3 >/dev/null 2>&1; then
            log "downloading $1==$2 wheel from PyPI"
            python3 -m pip download -q --no-deps --only-binary=:all: "${PLAT[@]}" --python-version 3.11 "$1==$2" -d "$TC" >&2
        fi
    }
    fetch torch "$TORCH_VERSION" "torch-$TORCH_VERSION-*.whl"
    fetch nvidia-cuda-runtime "$CUDA_WHEELS_VERSION" "nvidia_cuda_runtime-$CUDA_WHEELS_VERSION-*.whl"
    fetch nvidia-cuda-cupti "$CUDA_WHEELS_VERSION" "nvidia_cuda_cupti-$CUDA_WHEELS_VERSION-*.whl"
    log "extracting libtorch $TORCH_VERSION (headers and CPU libraries)"
    tmp=$(mktemp -d)
    unzip -q -o "$TC"/torch-"$TORCH_VERSION"-*.whl 'torch/include/*' torch/lib/libtorch_cpu.so torch/lib/libtorch.so \
        torch/lib/libc10.so torch/lib/libgomp.so.1 -d "$tmp"
    unzip -q -o "$TC"/nvidia_cuda_runtime-"$CUDA_WHEELS_VERSION"-*.whl 'nvidia/cu13/lib/libcudart.so.13' -d "$tmp"
    unzip -q -o "$TC"/nvidia_cuda_cupti-"$CUDA_WHEELS_VERSION"-*.whl 'nvidia/cu13/lib/libcupti.so.13' -d "$tmp"
    mv "$tmp"/nvidia/cu13/lib/*.so.13 "$tmp/torch/lib/"
    echo "$TORCH_VERSION" > "$tmp/torch/build-version"
    rm -rf "$LT.partial" "$LT"
    mv "$tmp/torch" "$LT.partial"
    mv "$LT.partial" "$LT"
    rm -rf "$tmp"
fi

log "ok: MuJoCo $MUJOCO_VERSION in $MJ_LIB_DIR, libtorch $(cat "$LT/build-version") in $LT"
