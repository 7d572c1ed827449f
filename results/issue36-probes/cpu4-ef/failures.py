#!/usr/bin/env python3
"""Each failed episode of TASK in a benchmark run folder: how it ended, its completion, top speed,
its events, the first frame on a sidewalk (over 0.3 m) or in a static collision (command,
speed, steer there) and its frames under a turn command.
    python3 failures.py RUN_DIR TASK"""
import json, csv, sys
d=sys.argv[1]
eps=[json.loads(l) for l in open(d+'/episodes.jsonl')]
for e in eps:
    i=e['id']
    if i['task']!=sys.argv[2] or e['success']: continue
    w=i['weather']; p=i['pair']
    f=f"{d}/frames/{i['condition']}.{i['task']}.w{w}.p{p:02d}.r{i['repeat']}.csv"
    rows=list(csv.DictReader(open(f)))
    first=None
    for r in rows:
        if float(r['collision_other'])>0 or float(r['sidewalk'])>0.3:
            first=r;break
    turn=[r for r in rows if int(r['command']) in (3,4)]
    maxv=max(float(r['speed']) for r in rows)
    ev=e['events']
    s = f"w{w} p{p:02d} {e['ending']:10s} compl {e['completion']:.2f} dur {e['duration']:.0f}s maxv {maxv:.1f} ev sw{ev['sidewalk']} co{ev['collision_other']} ol{ev['opposite_lane']} replans {e['replans']}"
    if first:
        s+=f" | first hit f{first['frame']} cmd {first['command']} v {float(first['speed']):.1f} steer {float(first['steer']):.2f}"
    if turn:
        s+=f" | turn cmd f{turn[0]['frame']}-f{turn[-1]['frame']}"
    print(s)
