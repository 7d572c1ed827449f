#!/usr/bin/env bash
# One-time (idempotent) setup of everything mjdrive needs that cargo does not fetch:
#   - Debian packages: OSMesa (headless GL for MuJoCo's offscreen renderer), pkg-config,
#     libhdf5-dev (the HDF5 C library behind the datasets).
#   - MuJoCo 3.17.0's C library, taken from the PyPI wheel `mujoco==3.17.0`.
# Everything downloaded lands in .deps/ (git-ignored). A re-run with everything in
# place touches no network.
#
# Layout produced:
#   .deps/cache/                     downloaded wheels (kept, so a re-extract needs no network)
#   .deps/mujoco/lib/libmujoco.so.3.17.0 and the libmujoco.so symlink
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
APT_PACKAGES=(libosmesa6-dev pkg-config unzip libhdf5-dev)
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

# --- libtorch (for the CIL drivers) ----------------------------------------
# Reserved: the CIL issue adds libtorch 2.15.0 from the PyPI torch wheel here, into
# .deps/libtorch, with the same download-once-into-.deps/cache pattern.

log "ok: MuJoCo $MUJOCO_VERSION in $MJ_LIB_DIR"
