#!/usr/bin/env python3
"""Scores DAgger checkpoints on the follow-lane bend frames of a dataset (`bench cil-eval
--json`, its bend_* fields), one CSV row per checkpoint, beside the follow-lane frames as a
whole. Usage: measure.py RUN DATA ITER... > out.csv (RUN: a dagger folder with
checkpoints/iter_NNNNNNN.ot; DATA: a `bench collect` folder, scored with --rows all)."""
import json, subprocess, sys

run, data, iters = sys.argv[1], sys.argv[2], sys.argv[3:]
print("run,iteration,data,bend_frames,bend_steer_mae,bend_throttle_mae,bend_brake_mae,"
      "bend_label_braking,bend_net_braking,bend_label_throttle,bend_net_throttle,follow_frames,follow_brake_mae")
for it in iters:
    ck = f"{run}/checkpoints/iter_{int(it):07d}.ot"
    out = subprocess.run(["target/release/bench", "cil-eval", "--model", run, "--checkpoint", ck, "--data", data,
                          "--rows", "all", "--threads", "1", "--json"], check=True, capture_output=True, text=True).stdout
    e = json.loads(out.strip().splitlines()[-1])
    m = e["bend_mae"]
    # Every bend frame is above 2 m/s: pool the bands, weighted by frames.
    bands = [b for b in e["bend_per_speed"] if b["frames"] > 0]
    n = sum(b["frames"] for b in bands) or 1
    w = lambda k: sum(b[k] * b["frames"] for b in bands) / n
    follow = next(b for b in e["per_branch"] if b["branch"] == "follow")
    print(f"{run},{it},{data},{e['bend_frames']},{m['steer']:.4f},{m['throttle']:.4f},{m['brake']:.4f},"
          f"{w('label_braking_share'):.3f},{w('braking_share'):.3f},{w('label_throttle_mean'):.3f},{w('throttle_mean'):.3f},"
          f"{follow['frames']},{follow['mae']['brake']:.4f}", flush=True)
