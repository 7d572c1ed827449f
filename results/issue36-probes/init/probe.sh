#!/bin/bash
# Does perception fc1 stay alive through 400 iterations? The brakes probe's EF from
# scratch (../brakes/base.toml: lr 1e-3, batch 120, skip_waiting, seed 0) with a
# learning-rate warm-up, Glorot init and/or batch norm on fc1; each scored by
# `bench cil-eval` at its last.ot on the training rows and on the held-out file, as
# ../brakes/ scored runs a-c. Resumable: a step whose output exists is skipped.
#   B=runs/bench-init setsid nohup results/issue36-probes/init/probe.sh RUN... > runs/init.log 2>&1 &
# RUN is NAME:INIT:LR:WARMUP:FC1_NORM[:FEATURE_NORM[:LR_FAN_IN]], e.g. d-w200:torch:1e-3:200:false.
set -eu
cd "$(dirname "$0")/../../.."
B=${B:-target/release/bench}
D=experiments/probes/init
HERE=results/issue36-probes/init
DATA=experiments/probes/brakes/data
mkdir -p $D
for run in "$@"; do
  IFS=: read -r name init lr warm norm feat fan <<< "$run"
  cfg=$HERE/$name.toml
  sed "s/^lr = .*/lr = $lr/; s/^# Probe base.*/# $name: ..\/brakes\/base.toml with init, warm-up and fc1 norm as below (probe.sh)./; /^# without/d" $HERE/../brakes/base.toml > $cfg
  printf 'init = "%s"\nlr_warmup = %s\nfc1_norm = %s\n' "$init" "$warm" "$norm" >> $cfg
  [ -z "${feat:-}" ] || echo "feature_norm = $feat" >> $cfg
  [ -z "${fan:-}" ] || echo "lr_fan_in = $fan" >> $cfg
  "$B" train --model ef --data $DATA --config $cfg --out $D/$name --threads 2 > /dev/null
  for rows in training held-out; do
    out=$HERE/$name-400-$rows.json
    if [ ! -f $out ]; then
      "$B" cil-eval --model $D/$name --data $DATA --rows $rows --threads 2 --json > $out.partial
      mv $out.partial $out
    fi
  done
  python3 $HERE/../brakes/summary.py $HERE/$name-400-training.json
done
echo done
