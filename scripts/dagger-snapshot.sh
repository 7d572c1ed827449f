#!/bin/bash
# Copies the small records of a `bench dagger` folder (dagger.csv and .png, dagger.json,
# every round's round.json and trained.json, validation.csv, best.json, log.csv and
# loss.png) into a results folder to commit; the weights and the rounds' data stay
# where they are (git-ignored).
#
#   scripts/dagger-snapshot.sh experiments/dagger-cpu/ef results/dagger-cpu/ef
set -euo pipefail
src=${1:?the bench dagger folder}
dst=${2:?the results folder}
mkdir -p "$dst/rounds"
for f in dagger.csv dagger.png dagger.json validation.csv best.json log.csv loss.png; do
  [ -f "$src/$f" ] && cp "$src/$f" "$dst/$f"
done
for r in "$src"/rounds/r*; do
  [ -d "$r" ] || continue
  mkdir -p "$dst/rounds/$(basename "$r")"
  for f in round.json trained.json; do
    [ -f "$r/$f" ] && cp "$r/$f" "$dst/rounds/$(basename "$r")/$f"
  done
  [ -f "$r/data/episodes.jsonl" ] && cp "$r/data/episodes.jsonl" "$dst/rounds/$(basename "$r")/episodes.jsonl"
done
echo "$src -> $dst"
