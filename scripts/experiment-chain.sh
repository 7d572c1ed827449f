#!/bin/bash
# Runs the paper-cpu experiment stage by stage in the background and commits its report
# as it goes: every SNAP seconds while a stage runs (the report archives a running
# benchmark's finished episodes, so a machine cut off loses at most SNAP of work) and
# after each stage. Stops at the first failed stage or when none is left.
#
#   nohup scripts/experiment-chain.sh > runs/experiment.log 2>&1 &
#
# B: the bench binary to run, a copy of target/release/bench, so that rebuilding the
# crate while the chain runs does not replace the binary under it; its git revision
# (B.rev) names the commits. Only results/paper-cpu is committed. To run a new build
# from the next stage on: copy it to "$B.new", `mv` it over "$B" (the running stage
# keeps the old file) and write its revision to "$B.rev".
set -u
cd "$(dirname "$0")/.."
B=${B:-runs/bench-chain}
CFG=${CFG:-configs/experiments/paper-cpu.toml}
OUT=${OUT:-experiments/paper-cpu}
REPORT=${REPORT:-results/paper-cpu}
SNAP=${SNAP:-900}
if [ ! -x "$B" ]; then
  mkdir -p "$(dirname "$B")"
  cp target/release/bench "$B.new" && mv "$B.new" "$B" && git log -1 --format=%h > "$B.rev" || exit 1
fi
rev() { cat "$B.rev" 2>/dev/null || echo unknown; }
commit() { git add "$REPORT" && git commit -q -m "$1" -- "$REPORT"; }
snapshot() {
  "$B" experiment "$CFG" --out "$OUT" --report >/dev/null 2>&1 && commit "$REPORT: $1 in progress (snapshot by $(rev))" && echo "snapshot $1 $(date -u +%FT%TZ)"
}
# Runs while the process $1 (running stage $2) lives, with a snapshot every SNAP s.
watch() {
  local t=0
  while kill -0 "$1" 2>/dev/null; do
    sleep 10; t=$((t+10))
    if [ $t -ge "$SNAP" ]; then t=0; snapshot "$2"; fi
  done
}
# Another command already running a stage of this experiment (any binary, e.g. a
# chain restarted around it): wait for it, still snapshotting.
other=$(pgrep -f "experiment $CFG --out $OUT --only" | head -1)
if [ -n "$other" ]; then
  stage=$(tr '\0' ' ' < /proc/$other/cmdline | sed 's/.*--only \([^ ]*\).*/\1/')
  echo "waiting for $stage (pid $other) $(date -u +%FT%TZ)"
  watch "$other" "$stage"
  while pgrep -f "experiment $CFG --out $OUT --only" >/dev/null; do sleep 30; done
  "$B" experiment "$CFG" --out "$OUT" --report && commit "$REPORT: $stage (report by $(rev))"
fi
while true; do
  next=$("$B" experiment "$CFG" --out "$OUT" --status | grep -v "restored from" | grep -v " done " | head -1 | awk '{print $1}')
  [ -z "$next" ] && break
  echo "start $next $(date -u +%FT%TZ)"
  # --only is a prefix: one stage, or bench/.../navigation would take -dynamic with it.
  "$B" experiment "$CFG" --out "$OUT" --only "$next" --stages 1 &
  pid=$!
  watch $pid "$next"
  wait $pid; rc=$?
  "$B" experiment "$CFG" --out "$OUT" --report
  commit "$REPORT: $next (report by $(rev))"
  echo "done $next rc=$rc $(date -u +%FT%TZ)"
  [ $rc -ne 0 ] && break
done
echo "chain ended $(date -u +%FT%TZ)"
