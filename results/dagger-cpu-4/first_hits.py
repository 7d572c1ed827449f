#!/usr/bin/env python3
"""The failed episodes of a benchmark run folder, by where they first left the road or hit
something static (over 0.3 m on a sidewalk, or a static collision): under a turn command
(3 left, 4 right) or after a collision with a car or walker, under follow-lane at 7.5 m/s or more while turning (over the 3 s before
the hit the heading turned by 0.3 rad or more with the steering past 0.15: mostly a road
that bends outside a junction, where the command stays follow-lane, though a swerve on a
straight road counts too) or not turning, elsewhere, or never (a stall, or a timeout on
the road).
    python3 first_hits.py RUN_DIR"""
import collections, csv, json, math, sys
d = sys.argv[1]
kinds = collections.Counter()
for line in open(d + "/episodes.jsonl"):
    e = json.loads(line)
    if e["success"]:
        continue
    i = e["id"]
    rows = list(csv.DictReader(open(f"{d}/frames/{i['condition']}.{i['task']}.w{i['weather']}.p{i['pair']:02d}.r{i['repeat']}.csv")))
    k = next((n for n, r in enumerate(rows) if float(r["collision_other"]) > 0 or float(r["sidewalk"]) > 0.3), None)
    car = next((n for n, r in enumerate(rows) if float(r["collision_vehicles"]) + float(r["collision_pedestrians"]) > 0), None)
    if car is not None and (k is None or car < k):
        kind = "a vehicle or pedestrian hit first"
    elif k is None:
        kind = "no hit (stall or slow)"
    else:
        r = rows[k]
        cmd, v = int(r["command"]), float(r["speed"])
        if cmd in (3, 4):
            kind = "turn command"
        elif v >= 7.5:
            before = rows[max(0, k - 30):k + 1]
            a, b = float(before[0]["yaw"]), float(before[-1]["yaw"])
            turned = abs(math.atan2(math.sin(b - a), math.cos(b - a)))
            steered = max(abs(float(x["steer"])) for x in before)
            bend = turned >= 0.3 and steered >= 0.15
            kind = "follow-lane, turning at 7.5 m/s or more" if bend else "follow-lane at 7.5 m/s or more, not turning"
        else:
            kind = "other"
    kinds[(i["task"], kind)] += 1
for (task, kind), n in sorted(kinds.items()):
    print(f"{task:20s} {kind:58s} {n}")
