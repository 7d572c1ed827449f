#!/usr/bin/env bash
# The project's main job (README "Quick start"). Installs what is missing, builds
# `bench`, and runs the main pipeline that exists so far: both towns generated, checked
# in MuJoCo, and written to out/ as MJCF, bird-view maps and figures.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
cargo build --release --locked --bin bench
BENCH=target/release/bench
mkdir -p out
for t in town1 town2; do
    "$BENCH" town stats --town "$t" | tee "out/$t.stats.txt"
    "$BENCH" town stats --town "$t" --json > "out/$t.stats.json"
    "$BENCH" town mjcf --town "$t" -o "out/$t.xml"
    "$BENCH" town map --town "$t" -o "out/$t.png"
done
