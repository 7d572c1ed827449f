#!/bin/bash
# Run L at the full budget (README.md here): EF on the third experiment's 0.4 h collection
# with l-fanin-pullaway.toml, driven on new-town-weather and scored offline. Resumable:
# every command continues where it stopped.
#   setsid nohup results/issue36-probes/full-budget/probe.sh > runs/full-budget.log 2>&1 &
set -eu
cd "$(dirname "$0")/../../.."
B=${B:-target/release/bench}
HERE=results/issue36-probes/full-budget
DATA=experiments/paper-cpu-3/data
D=experiments/probes/full-budget
"$B" experiment configs/experiments/paper-cpu-3.toml --out experiments/paper-cpu-3 --only collect
"$B" train --model ef --data $DATA --config $HERE/l-fanin-pullaway.toml --out $D/l --threads 2
"$B" run --condition new-town-weather --tasks straight,one-turn --agent cil:$D/l --jobs 2 --out $D/l-nw
"$B" run --condition new-town-weather --tasks navigation,navigation-dynamic --agent cil:$D/l --jobs 2 --out $D/l-nw-nav
"$B" cil-eval --model $D/l --data $DATA --rows held-out --threads 1 > $HERE/cil-eval-l-best-2000.txt
python3 results/issue36-probes/init/drives.py $D/l-nw $D/l-nw-nav > $HERE/drive-l.txt
