#!/usr/bin/env python3
"""Per-branch braking over a dataset's moving frames (`bench cil-eval --json`'s per_branch
label_braking_share and braking_share, and the head's raw brake and throttle before the
post-processing where the expert brakes), one CSV row per model and branch. Usage:
branch_braking.py DATA MODEL[:CHECKPOINT]... > out.csv (scored with --rows all)."""
import json, subprocess, sys

data, models = sys.argv[1], sys.argv[2:]
print("model,checkpoint,data,branch,frames,brake_mae,label_braking_share,net_braking_share,"
      "raw_brake_when_expert_brakes,raw_throttle_when_expert_brakes,raw_brake_past_deadband_share")
for m in models:
    model, _, ck = m.partition(":")
    cmd = ["target/release/bench", "cil-eval", "--model", model, "--data", data, "--rows", "all", "--threads", "1", "--json"]
    if ck:
        cmd += ["--checkpoint", ck]
    e = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
    for b in e["per_branch"]:
        print(f"{e['model']},{e['checkpoint']},{data},{b['branch']},{b['frames']},{b['mae']['brake']:.4f},"
              f"{b['label_braking_share']:.3f},{b['braking_share']:.3f},{b['raw_brake_when_expert_brakes']:.4f},"
              f"{b['raw_throttle_when_expert_brakes']:.4f},{b['raw_brake_past_deadband_share']:.3f}", flush=True)
