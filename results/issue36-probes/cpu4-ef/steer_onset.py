#!/usr/bin/env python3
"""Where two drivers of the same one-turn episodes start to steer into the turn: metres driven
from the turn command's onset to the first frame steering over 0.15 the way of the turn, and
the speed there, per episode, then the medians per command (3 left, 4 right).
    python3 steer_onset.py EXPERT_RUN_DIR LEARNER_RUN_DIR"""
import json, csv, sys, math, statistics
def steer_onset(d, only_fail=False):
    eps=[json.loads(l) for l in open(d+'/episodes.jsonl')]
    out={}
    for e in eps:
        i=e['id']
        if i['task']!='one-turn': continue
        w=i['weather']; p=i['pair']
        f=f"{d}/frames/{i['condition']}.{i['task']}.w{w}.p{p:02d}.r{i['repeat']}.csv"
        rows=list(csv.DictReader(open(f)))
        on=None; dist=0; prev=None
        for r in rows:
            c=int(r['command'])
            if prev is not None: dist+=math.hypot(float(r['x'])-float(prev['x']), float(r['y'])-float(prev['y']))
            prev=r
            if c in (3,4) and on is None: on=(dist, c, float(r['remaining']))
            if on and c==on[1]:
                s=float(r['steer'])
                if (c==3 and s<-0.15) or (c==4 and s>0.15):
                    out[(w,p)]=(on[1], dist-on[0], float(r['speed']), e['success'], on[2]-float(r['remaining']))
                    break
    return out
a=steer_onset(sys.argv[1]); b=steer_onset(sys.argv[2])
for k in sorted(a):
    if k in b:
        print(k, 'cmd', a[k][0], f"expert: {a[k][1]:5.1f} m after onset at {a[k][2]:.1f} m/s | learner: {b[k][1]:5.1f} m at {b[k][2]:.1f} m/s success {b[k][3]}")
for cmd in (3,4):
    ex=[a[k][1] for k in a if k in b and a[k][0]==cmd]; le=[b[k][1] for k in a if k in b and a[k][0]==cmd]
    lf=[b[k][1] for k in a if k in b and a[k][0]==cmd and not b[k][3]]
    print(cmd, 'median expert', statistics.median(ex), 'learner', statistics.median(le), 'learner failures', statistics.median(lf) if lf else None)
