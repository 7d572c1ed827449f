#!/usr/bin/env python3
"""Per-branch braking over a dataset's moving frames (`bench cil-eval --json`'s per_branch
label_braking_share and braking_share, and the head's raw brake and throttle before the
post-processing where the expert brakes), one CSV row per model and branch; the follow
rows also carry the bend frames' braking and throttle (bend_per_speed over every band), and
every row ends with the branch's steer and throttle errors. Usage:
branch_braking.py DATA MODEL[:CHECKPOINT]... > out.csv (scored with --rows all)."""
import sys
from cil_eval import scored

data, models = sys.argv[1], sys.argv[2:]
print("model,checkpoint,data,branch,frames,brake_mae,label_braking_share,net_braking_share,"
      "raw_brake_when_expert_brakes,raw_throttle_when_expert_brakes,raw_brake_past_deadband_share,"
      "bend_frames,bend_label_braking,bend_net_braking,bend_label_throttle,bend_net_throttle,steer_mae,throttle_mae")
for m in models:
    e = scored(data, m)
    bands = [x for x in e.get("bend_per_speed", []) if x["frames"] > x["waiting"]]
    kept = sum(x["frames"] - x["waiting"] for x in bands)
    over = lambda k: sum(x[k] * (x["frames"] - x["waiting"]) for x in bands) / max(kept, 1)
    bend = (f"{e['bend_frames']},{over('label_braking_share'):.3f},{over('braking_share'):.3f},"
            f"{over('label_throttle_mean'):.3f},{over('throttle_mean'):.3f}") if e.get("bend_frames") is not None else ",,,,"
    for b in e["per_branch"]:
        print(f"{e['model']},{e['checkpoint']},{data},{b['branch']},{b['frames']},{b['mae']['brake']:.4f},"
              f"{b['label_braking_share']:.3f},{b['braking_share']:.3f},{b['raw_brake_when_expert_brakes']:.4f},"
              f"{b['raw_throttle_when_expert_brakes']:.4f},{b['raw_brake_past_deadband_share']:.3f},"
              f"{bend if b['branch'] == 'follow' else ',,,,'},{b['mae']['steer']:.4f},{b['mae']['throttle']:.4f}", flush=True)
