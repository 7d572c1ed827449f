#!/usr/bin/env bash
# The project's test command (README "Quick start"; .ci/run calls exactly this).
# Installs what is missing (scripts/setup.sh), checks the formatting (rustfmt.toml), the
# lints (clippy, every warning an error; clippy.toml) and that src/ imports no module
# that imports it back (scripts/module-graph.py), then runs every test in
# release mode (the tests drive real MuJoCo models, which debug builds make needlessly
# slow), then builds the Python package into .venv and runs its tests
# (scripts/python.sh).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo fmt --all -- --check
cargo clippy --release --locked --all-targets --workspace -- -D warnings
python3 scripts/module-graph.py   # no import cycle between files or modules
cargo test --release --locked "$@"
bash scripts/python.sh
