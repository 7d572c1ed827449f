#!/usr/bin/env bash
# Rebuilds this probe's inputs from nothing and runs the heavy-brake twin round by round,
# measuring each round's checkpoint on the Town 2 diagnostic collection. Every step is
# resumable: run the same command again after a kill, or on a fresh disk (experiments/
# is not committed; a machine that lost it rebuilds it, bit for bit on the same CPU kind).
#   bash results/issue37-probes/bends/run.sh [CONFIG_STEM [ROUNDS]]
# CONFIG_STEM: dagger-cpu-4-brakes-heavy (default) or any configs/train/dagger-cpu-4-*.toml;
# its run goes to experiments/probes/dagger-4-${CONFIG_STEM#dagger-cpu-4-}.
# Two-core times (AMD EPYC, AVX2): the collection 18 min, the warm start about 75-120 min,
# the diagnostic collection about 5 min, a round about 20 min, a measurement about 3 min.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../../.."
stem="${1:-dagger-cpu-4-brakes-heavy}"
rounds="${2:-8}"
here=results/issue37-probes/bends
bench="${BENCH:-target/release/bench}"
[ -x "$bench" ] || cargo build --release --locked
log() { echo "[$(date -u +%FT%TZ)] $*"; }

# The fourth experiment's data and EF (round 0 of every twin); each stage skips itself
# when its output exists with the same config hash. Its report folder is moved out of
# results/: from the committed report `bench experiment` would restore train/ef with the
# kept half-precision weights only, and the warm start needs the float32 checkpoint of
# iteration 2,000 with its optimiser state. The stage hashes do not depend on that folder.
exp=experiments/paper-cpu-4.toml
mkdir -p experiments
sed 's|^dir = "results/paper-cpu-4"$|dir = "experiments/paper-cpu-4-report"|' configs/experiments/paper-cpu-4.toml > "$exp"
grep -q '^dir = "experiments/paper-cpu-4-report"$' "$exp"
log "paper-cpu-4: collect and train/ef"
$bench experiment "$exp" --out experiments/paper-cpu-4 --only collect
$bench experiment "$exp" --out experiments/paper-cpu-4 --only train/ef

# The Town 2 diagnostic collection: never trained on, never selects a model.
diag=experiments/probes/town2-diag
if [ ! -f "$diag/collect.json" ]; then
    log "town2-diag: collect"
    rm -rf "$diag.part"
    $bench collect --town town2 --weathers 4,14 --hours 0.12 --seed 77 --out "$diag.part"
    mv "$diag.part" "$diag"
fi

name="${stem#dagger-cpu-4-}"
run="experiments/probes/dagger-4-$name"
warm=()
[ -d "$run" ] || warm=(--warm-start experiments/paper-cpu-4/train/ef/run0)
mkdir -p experiments/probes/measure
for r in $(seq 1 "$rounds"); do
    log "$run: round $r"
    $bench dagger --model ef --data experiments/paper-cpu-4/data --config "configs/train/$stem.toml" \
        --out "$run" --rounds "$r" --threads 2 "${warm[@]}"
    warm=()
    # Round r ends at iteration warm_iters + r * round_iters: 2,000 and 400 in every
    # dagger-cpu-4 config.
    it=$((2000 + 400 * r))
    iter=$(printf '%07d' "$it")
    got="experiments/probes/measure/$name-round$r-branch-braking-town2.csv"
    if [ ! -f "$got" ]; then
        python3 "$here/branch_braking.py" "$diag" "$run:$run/checkpoints/iter_$iter.ot" > "$got.part"
        mv "$got.part" "$got"
    fi
    # The round's checkpoint drives the validation suite's 50 new-town-weather one-turn
    # episodes (never the benchmark's), the measure that chose dagger-4's round.
    m="$run-$it"
    if [ ! -f "$m-val/results.json" ] || ! grep -q '"complete": true' "$m-val/results.json"; then
        mkdir -p "$m"
        cp "$run/model.json" "$m/model.json"
        cp "$run/checkpoints/iter_$iter.ot" "$m/best.ot"
        $bench run --suite validation --condition new-town-weather --tasks one-turn --agent "cil:$m" --jobs 2 --out "$m-val"
    fi
    python3 - "$m-val/results.json" "$r" "$it" "$here/$name-validation.csv" <<'PY'
import json, os, sys
path, rnd, it, csv = sys.argv[1:]
res = json.load(open(path))["results"][0]
rows = open(csv).read().splitlines()[1:] if os.path.exists(csv) else []
rows = [x for x in rows if x.split(",")[0] != rnd] + [f"{rnd},{it},{res['successes']},{res['episodes']}"]
rows.sort(key=lambda x: int(x.split(",")[0]))
open(csv + ".part", "w").write("round,iteration,validation_nw_one_turn_successes,episodes\n" + "\n".join(rows) + "\n")
os.replace(csv + ".part", csv)
PY
    # The follow head's steer on the Town 2 bend frames at four speed inputs (1 min).
    steer="$here/$name-round$r-bend-steer-town2.csv"
    if [ ! -f "$steer" ]; then
        python3 "$here/bend_steer.py" "$diag" "$run:$run/checkpoints/iter_$iter.ot" > "$steer.part"
        mv "$steer.part" "$steer"
    fi
    kept="$here/$name-round$r-branch-braking-town2.csv"
    if [ -f "$kept" ]; then
        # Round 1's committed table predates the bend columns: compare the columns both have.
        if cmp -s <(cut -d, -f1-11 "$got") <(cut -d, -f1-11 "$kept"); then
            log "round $r: the same measurement as the committed $kept"
        else log "round $r: DIFFERS from the committed $kept"; fi
    else
        cp "$got" "$kept"
        log "round $r: measured into $kept"
    fi
done
