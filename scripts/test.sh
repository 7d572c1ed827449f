#!/usr/bin/env bash
# The project's test command (README "Quick start"; .ci/run calls exactly this).
# Installs what is missing (scripts/setup.sh), then runs every test in release mode
# (the tests drive real MuJoCo models, which debug builds make needlessly slow), then
# builds the Python package into .venv and runs its tests (scripts/python.sh).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo test --release --locked "$@"
bash scripts/python.sh
