#!/bin/bash
# How early does perception fc1 die? EF from scratch for 1, 5 and 25 iterations at
# lr 1e-3 and 2e-4 (base.toml otherwise), live units by `bench cil-eval` on the held-out
# file. Run after ../probe.sh (it reads that probe's data).
set -eu
cd "$(dirname "$0")/../../../.."
B=${B:-target/release/bench}
P=experiments/probes/brakes
H=results/issue36-probes/brakes/early
mkdir -p $P/early
for lr in 1e-3 2e-4; do
  for it in 1 5 25; do
    name=lr$lr-it$it
    sed "s/^lr = .*/lr = $lr/; s/^iters = .*/iters = $it/; s/^validate_every = .*/validate_every = $it/; s/^checkpoint_every = .*/checkpoint_every = 1/" results/issue36-probes/brakes/base.toml > $P/early/$name.toml
    "$B" train --model ef --data $P/data --config $P/early/$name.toml --out $P/early/$name --threads 2 > /dev/null
    "$B" cil-eval --model $P/early/$name --data $P/data --threads 2 --json > $H/$name.json
    python3 -c "import json,sys; j=json.load(open('$H/$name.json')); print('$name', {u['layer']: u['live'] for u in j['unit_activity'] if u['layer'] in ('perception0.fc1','perception0.fc2','joint')})"
  done
done
