#!/usr/bin/env python3
"""The follow-lane bend frames of a dataset by their distance to the corner (`bench
cil-eval --json`'s bend_per_distance: on it, 0-10, 10-20, 20-30 m), one CSV row per model
and band: the frames' mean speed, where the expert brakes and its mean brake, where the
network's brake survives the post-processing and its raw brake before it.
Usage: bend_distance.py DATA MODEL[:CHECKPOINT]... > out.csv (scored with --rows all)."""
import sys
from cil_eval import scored

data, models = sys.argv[1], sys.argv[2:]
print("model,checkpoint,data,band_m,frames,speed_mean,label_braking_share,label_brake_mean,net_braking_share,net_raw_brake_mean,"
      "label_throttle_mean,net_throttle_mean")
for m in models:
    e = scored(data, m)
    for b in e["bend_per_distance"]:
        print(f"{e['model']},{e['checkpoint']},{data},{b['band']},{b['frames']},{b['speed_mean']:.2f},{b['label_braking_share']:.3f},"
              f"{b['label_brake_mean']:.3f},{b['braking_share']:.3f},{b['raw_brake_mean']:.3f},{b['label_throttle_mean']:.3f},"
              f"{b['throttle_mean']:.3f}", flush=True)
