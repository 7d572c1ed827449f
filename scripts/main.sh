#!/usr/bin/env bash
# The project's main job (README "Quick start"). Installs what is missing, builds
# `bench`, and runs the pipeline that exists so far: both towns generated, checked in
# MuJoCo and written to out/ (MJCF, bird-view maps, figures); every camera rendered in
# each town under a training and a test weather; the throughput benchmark (learned
# driver in the loop included); the expert's benchmark, bar and a small dataset; and a
# TorchScript driver on a benchmark slice.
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
"$BENCH" render --town town1 --weather 1 --pose 3 -o out/render-town1-w1
"$BENCH" render --town town2 --weather 14 --pose 3 -o out/render-town2-w14
"$BENCH" perf | tee out/perf.txt
# The benchmark with the built-in expert: the new-town-weather condition, 200 episodes.
"$BENCH" run --condition new-town-weather --out out/run-new-town-weather-expert | tee out/run-new-town-weather-expert.txt
"$BENCH" drive --town town2 --weather 1 --route 3 --agent expert --traffic dynamic --record out/drive-town2-route3 --frames-every 50 | tee out/drive-town2-route3.txt
for t in town1 town2; do
    "$BENCH" expert-bar --town "$t" --routes 50 --jobs 2 2>/dev/null | tee "out/expert-bar-$t.txt"
done
# A small imitation-learning dataset (3 minutes of driving) and its statistics.
"$BENCH" collect --town town1 --weathers 1,3,6,8 --hours 0.05 --out out/dataset-town1 | tee out/dataset-town1.txt
"$BENCH" dataset stats out/dataset-town1 | tee -a out/dataset-town1.txt
# A learned driver in the loop: a CIL-sized TorchScript network (untrained, traced from
# Rust) on RGB + active depth, on a slice of the new-town-weather condition.
"$BENCH" torchscript-example --net cil-sized --images rgb,active_depth -o out/cil_sized_ef.pt
"$BENCH" run --condition new-town-weather --agent torchscript:out/cil_sized_ef.pt --episodes-limit 5 --out out/run-new-town-weather-cil-sized | tee out/run-new-town-weather-cil-sized.txt
