"""How the stalled episodes of a benchmark run end: for every episode that timed out
under 10% of its route, the command at its first frame and over its last 100 frames,
the mean speed, throttle and brake over those frames, the top speed it reached and how
many frames touched something. Run from the repository root:
    python3 results/issue36-probes/stalls/stalls.py experiments/paper-cpu-2/bench/ef/new-town-weather/r0
"""
import collections
import csv
import json
import sys

base = sys.argv[1].rstrip("/") + "/"
kinds = collections.Counter()
print("task,pair,weather,first_command,last_commands,speed,throttle,brake,top_speed,contact_frames,kind")
for line in open(base + "episodes.jsonl"):
    r = json.loads(line)
    i = r["id"]
    ending = r["ending"] if isinstance(r["ending"], str) else next(iter(r["ending"]))
    if r["success"] or ending != "timeout" or r["completion"] >= 0.1:
        continue
    name = f"{i['condition']}.{i['task']}.w{i['weather']}.p{i['pair']:02d}.r{i['repeat']}.csv"
    frames = list(csv.DictReader(open(base + "frames/" + name)))
    last = frames[-100:]
    mean = lambda k: sum(float(x[k]) for x in last) / len(last)
    contact = sum(
        float(x["collision_vehicles"]) + float(x["collision_other"]) + float(x["collision_pedestrians"]) > 0 for x in frames
    )
    speed, throttle, brake = mean("speed"), mean("throttle"), mean("brake")
    last_cmds = collections.Counter(x["command"] for x in last)
    if speed > 1.0:
        kind = "moving, no progress"
    elif throttle > 0.1:
        kind = "pushing against something"
    else:
        kind = "braking at rest"
    kinds[kind] += 1
    cmds = "/".join(f"{k}x{v}" for k, v in sorted(last_cmds.items()))
    print(f"{i['task']},{i['pair']},{i['weather']},{frames[0]['command']},{cmds},{speed:.2f},{throttle:.2f},{brake:.2f},"
          f"{max(float(x['speed']) for x in frames):.1f},{contact},{kind}")
print("#", dict(kinds))
