#!/bin/bash
# Does a pull-away share make the junction branches set off? Run k: the third experiment's
# recipe at 400 iterations (../init/d-w200.toml, whose model could not leave a junction
# start) with pull_away_share = 0.2, on the same 0.4 h collection (../brakes/), scored
# by `bench cil-eval` on the held-out episodes (as d: ../init/d-w200-400-held-out.json)
# and by driving new-town-weather's first 10 straight and 10 one-turn episodes (d drove
# 50 of each, ../init/, "By driving"; fewer here to fit the session). Resumable: each
# step is skipped when its output exists.
#   B=runs/bench-pa nohup results/issue36-probes/pull-away/probe.sh > runs/pull-away.log 2>&1 &
set -eu
cd "$(dirname "$0")/../../.."
B=${B:-target/release/bench}
D=experiments/probes/pull-away
HERE=results/issue36-probes/pull-away
DATA=experiments/probes/brakes/data
mkdir -p $D
"$B" dataset stats $DATA > $HERE/data-stats.txt 2>&1 || true
"$B" train --model ef --data $DATA --config $HERE/k-pull-away.toml --out $D/k --threads 2
out=$HERE/k-400-held-out.json
if [ ! -f $out ]; then
  "$B" cil-eval --model $D/k --data $DATA --threads 2 --json > $out.partial
  mv $out.partial $out
fi
"$B" run --condition new-town-weather --tasks straight,one-turn --episodes-limit 10 --agent cil:$D/k --jobs 2 --out $D/drive-k
python3 results/issue36-probes/init/drives.py $D/drive-k > $HERE/drive-k.txt
echo done
