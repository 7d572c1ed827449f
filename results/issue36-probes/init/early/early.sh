#!/bin/bash
# How early does perception fc1 die under each initialisation and warm-up? The brakes
# probe's EF from scratch (../../brakes/base.toml, seed 0) for 1, 5 and 25 iterations;
# live units by `bench cil-eval` on the held-out file, as ../../brakes/early/ did for
# PyTorch's init without warm-up. Each combo is INIT:LR:WARMUP:FC1_NORM:FEATURE_NORM[:LR_FAN_IN]. Run after ../../brakes/probe.sh (it reads its data).
set -eu
cd "$(dirname "$0")/../../../.."
B=${B:-target/release/bench}
P=experiments/probes/init/early
H=results/issue36-probes/init/early
mkdir -p $P
for combo in xavier:1e-3:0:false:false xavier:2e-4:0:false:false torch:1e-3:200:false:false xavier:1e-3:200:false:false torch:1e-3:0:true:false \
    torch:1e-3:0:false:true torch:2e-4:0:false:true torch:1e-3:0:false:false:512 torch:1e-3:200:false:false:512; do
  IFS=: read -r init lr warm norm feat fan <<< "$combo"
  for it in 1 5 25; do
    name=$init-lr$lr-w$warm-it$it
    [ "$norm" = true ] && name=$init-lr$lr-w$warm-norm-it$it
    [ "$feat" = true ] && name=$init-lr$lr-w$warm-featnorm-it$it
    [ -n "${fan:-}" ] && name=$init-lr$lr-w$warm-fanin$fan-it$it
    [ -f $H/$name.json ] && continue
    sed "s/^lr = .*/lr = $lr/; s/^iters = .*/iters = $it/; s/^validate_every = .*/validate_every = $it/; s/^checkpoint_every = .*/checkpoint_every = 1/" results/issue36-probes/brakes/base.toml > $P/$name.toml
    printf 'init = "%s"\nlr_warmup = %s\nfc1_norm = %s\nfeature_norm = %s\n' "$init" "$warm" "$norm" "$feat" >> $P/$name.toml
    [ -z "${fan:-}" ] || echo "lr_fan_in = $fan" >> $P/$name.toml
    "$B" train --model ef --data experiments/probes/brakes/data --config $P/$name.toml --out $P/$name --threads 2 > /dev/null
    "$B" cil-eval --model $P/$name --data experiments/probes/brakes/data --threads 2 --json > $H/$name.json.tmp
    mv $H/$name.json.tmp $H/$name.json
    python3 -c "import json; j=json.load(open('$H/$name.json')); print('$name', {u['layer']: u['live'] for u in j['unit_activity'] if u['layer'] in ('perception0.fc1','perception0.fc2','joint','measurements.fc1')})"
  done
done
