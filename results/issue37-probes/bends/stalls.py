#!/usr/bin/env python3
"""Sorts a validation or benchmark run's failed episodes by how they failed:
   hit      something was hit (any collision field) before the end;
   stall    no hit, and the car stood (under 0.2 m/s) for over half the episode with the
            brake past the released agent's 0.1 deadband on most standing frames;
   other    the rest (timeouts on the move, wrong way, lost).
For a stall it prints the command it stood under.
    python3 stalls.py RUN_DIR [RUN_DIR ...]"""
import collections, csv, json, os, sys

for d in sys.argv[1:]:
    c = collections.Counter()
    under = collections.Counter()
    n = 0
    for line in open(os.path.join(d, "episodes.jsonl")):
        e = json.loads(line)
        n += 1
        if e["success"]:
            continue
        i = e["id"]
        name = f"{i['condition']}.{i['task']}.w{i['weather']}.p{i['pair']:02d}.r{i['repeat']}.csv"
        rows = list(csv.DictReader(open(os.path.join(d, "frames", name))))
        hit = any(float(r[k]) > 0 for r in rows for k in ("collision_other", "collision_vehicles", "collision_pedestrians"))
        standing = [r for r in rows if float(r["speed"]) < 0.2]
        braking = sum(1 for r in standing if float(r["brake"]) > 0.1)
        if hit:
            c["hit"] += 1
        elif len(standing) > len(rows) / 2 and braking > len(standing) / 2:
            c["stall"] += 1
            under[standing[len(standing) // 2]["command"]] += 1
        else:
            c["other"] += 1
    print(f"{d}: {n} episodes, failed: hit {c['hit']}, stall {c['stall']} (commands {dict(under)}), other {c['other']}")
