#!/bin/bash
# Why do the CPU-2 EF's follow-lane and straight brakes never brake, and the turn
# branches brake at rest? Three 400-iteration EF runs from scratch on one small
# collection (the experiment's recipe at 0.4 h): the experiment's recipe (lr 1e-3,
# every waiting row left out), the protocol's lr 2e-4, and 2e-4 with a quarter of the
# waiting rows kept. Each is scored by `bench cil-eval` on the held-out episodes.
# Resumable: every step is skipped when its output exists.
#   B=runs/bench-probe nohup results/issue36-probes/brakes/probe.sh > runs/brakes.log 2>&1 &
set -eu
cd "$(dirname "$0")/../../.."
B=${B:-target/release/bench}
D=experiments/probes/brakes
HERE=results/issue36-probes/brakes
mkdir -p $D
[ -f $D/data/stats.json ] || "$B" collect --town town1 --weathers 1,3,6,8 --hours 0.4 --seed 0 --out $D/data
"$B" dataset stats $D/data > $HERE/data-stats.txt 2>&1 || true
# a ran with libtorch's default threads, b and c beside it with --threads 1 (thread
# counts change the bits, not the question). Without [driving] no checkpoint folder is
# kept, so each run is scored at its last.ot (iteration 400).
for run in "a-lr1e-3 1e-3 0 0" "b-lr2e-4 2e-4 0 1" "c-lr2e-4-w025 2e-4 0.25 1"; do
  set -- $run
  name=$1; lr=$2; share=$3; threads=$4
  cfg=$D/$name.toml
  sed "s/^lr = .*/lr = $lr/" $HERE/base.toml > $cfg
  [ "$share" = 0 ] || echo "waiting_share = $share" >> $cfg
  cp $cfg $HERE/$name.toml
  if [ "$threads" = 0 ]; then "$B" train --model ef --data $D/data --config $cfg --out $D/$name
  else "$B" train --model ef --data $D/data --config $cfg --out $D/$name --threads $threads; fi
  out=$HERE/$name-400.json
  if [ ! -f $out ]; then
    "$B" cil-eval --model $D/$name --data $D/data --threads 1 --json > $out.partial
    mv $out.partial $out
  fi
done
echo done
