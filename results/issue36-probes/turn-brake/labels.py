#!/usr/bin/env python3
"""The expert's turn labels in benchmark runs' frame logs: for the one-turn episodes of
each run folder given, the rows under a turn command (3, 4) per speed band (the share on
the throttle, the share with no brake, the brake's 10th/50th/90th percentiles), and the
median speed at the first turn-command frame with |steer| > 0.15 (entering the turn).
    python3 labels.py RUN_DIR [RUN_DIR ...]"""
import csv, glob, statistics, sys

BANDS = ((4.17 + 1.0, 7.0), (7.0, 8.5), (8.5, 12.0))
for d in sys.argv[1:]:
    files = sorted(glob.glob(d + '/frames/*one-turn*.csv'))
    rows = [r for f in files for r in csv.DictReader(open(f))]
    print(f'{d}: {len(files)} one-turn episodes')
    for lo, hi in BANDS:
        sel = [r for r in rows if int(r['command']) in (3, 4) and lo <= float(r['speed']) < hi]
        n = len(sel)
        if n == 0:
            continue
        b = sorted(float(r['brake']) for r in sel)
        th = sum(float(r['throttle']) > 0 for r in sel) / n
        nb = sum(x == 0 for x in b) / n
        print(f'  {lo:.1f}-{hi:.1f} m/s: {n} turn rows, on the throttle {100*th:.0f}%, no brake {100*nb:.0f}%, '
              f'brake p10/p50/p90 {b[n//10]:.2f}/{b[n//2]:.2f}/{b[9*n//10]:.2f}')
    entry = []
    for f in files:
        for r in csv.DictReader(open(f)):
            if int(r['command']) in (3, 4) and abs(float(r['steer'])) > 0.15:
                entry.append(float(r['speed']))
                break
    print(f'  entering the turn: median {statistics.median(entry):.2f} m/s over {len(entry)} episodes')
