#!/usr/bin/env python3
"""How a learner and the expert approach the corners where the learner fails. For each
failed episode of RUN_DIR whose first hit (over 0.3 m onto a sidewalk, or a static
collision) came under follow-lane at 7.5 m/s or more while turning (first_hits.py's bend
class), the speed at 0, 10, 20, 30 and 40 m of path before the hit point, and the frames
with the brake past the 0.1 deadband (and the largest brake) over the 5 s before it; then
the same for EXPERT_DIR's drive of the same episode (`bench run --agent expert` on the
same suite, condition and task) at its frame nearest to that point. On stderr: the
braking share and how far before the points each first braked (the median).
    python3 bend_approach.py RUN_DIR EXPERT_DIR"""
import csv, json, math, sys

run, expert = sys.argv[1], sys.argv[2]


def frames(d, i):
    return list(csv.DictReader(open(f"{d}/frames/{i['condition']}.{i['task']}.w{i['weather']}.p{i['pair']:02d}.r{i['repeat']}.csv")))


def speeds_before(rs, k):
    # Speed where the path, walked back from frame k, has covered each mark.
    out, s, n = [], 0.0, k
    for m in (0, 10, 20, 30, 40):
        while n > 0 and s < m:
            s += math.hypot(float(rs[n]["x"]) - float(rs[n - 1]["x"]), float(rs[n]["y"]) - float(rs[n - 1]["y"]))
            n -= 1
        out.append(float(rs[n]["speed"]))
    return out


def brake_onset(rs, k, reach=60.0):
    # Path distance before frame k of the earliest frame braking past the deadband within
    # `reach` m of it: where the car began to slow for the corner (0: it never braked).
    s, n, onset = 0.0, k, 0.0
    while n > 0 and s < reach:
        if float(rs[n]["brake"]) > 0.1:
            onset = s
        s += math.hypot(float(rs[n]["x"]) - float(rs[n - 1]["x"]), float(rs[n]["y"]) - float(rs[n - 1]["y"]))
        n -= 1
    return onset


def braking(rs, k):
    w = rs[max(0, k - 50):k + 1]
    return sum(float(q["brake"]) > 0.1 for q in w), len(w), max(float(q["brake"]) for q in w)


print("episode,hit_x,hit_y,who,v0,v10,v20,v30,v40,braking_frames,frames,max_brake,expert_gap_m")
totals = {"learner": [0, 0], "expert": [0, 0]}
onsets = {"learner": [], "expert": []}
for line in open(run + "/episodes.jsonl"):
    e = json.loads(line)
    if e["success"]:
        continue
    i = e["id"]
    rows = frames(run, i)
    k = next((n for n, r in enumerate(rows) if float(r["collision_other"]) > 0 or float(r["sidewalk"]) > 0.3), None)
    car = next((n for n, r in enumerate(rows) if float(r["collision_vehicles"]) + float(r["collision_pedestrians"]) > 0), None)
    if k is None or (car is not None and car < k):
        continue
    r = rows[k]
    if int(r["command"]) != 2 or float(r["speed"]) < 7.5:
        continue
    before = rows[max(0, k - 30):k + 1]
    a, b = float(before[0]["yaw"]), float(before[-1]["yaw"])
    if abs(math.atan2(math.sin(b - a), math.cos(b - a))) < 0.3 or max(abs(float(x["steer"])) for x in before) < 0.15:
        continue
    x, y = float(r["x"]), float(r["y"])
    er = frames(expert, i)
    j = min(range(len(er)), key=lambda n: math.hypot(float(er[n]["x"]) - x, float(er[n]["y"]) - y))
    gap = math.hypot(float(er[j]["x"]) - x, float(er[j]["y"]) - y)
    name = f"w{i['weather']}.p{i['pair']:02d}.r{i['repeat']}"
    for who, rs, n, g in (("learner", rows, k, ""), ("expert", er, j, f"{gap:.1f}")):
        v, (nb, nf, mb) = speeds_before(rs, n), braking(rs, n)
        t = totals[who]
        t[0] += nb
        t[1] += nf
        onsets[who].append(brake_onset(rs, n))
        print(f"{name},{x:.1f},{y:.1f},{who}," + ",".join(f"{s:.2f}" for s in v) + f",{nb},{nf},{mb:.3f},{g}")
for who, (nb, nf) in totals.items():
    if nf:
        print(f"# {who}: braking on {nb} of {nf} frames ({100 * nb / nf:.0f}%) over the 5 s before the points", file=sys.stderr)
for who, o in onsets.items():
    if o:
        o = sorted(o)
        print(f"# {who}: first brake past the deadband a median {o[len(o) // 2]:.0f} m before the points "
              f"(within 60 m; {sum(x == 0 for x in o)} of {len(o)} never braked)", file=sys.stderr)
