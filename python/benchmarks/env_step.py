"""`env.step` frames/s from Python against the same loop in Rust (a benchmark, not a
test). The centre camera at 200x88 RGB, no traffic, a constant action.

    .venv/bin/python python/benchmarks/env_step.py [--frames 600] [--town town1]
"""

import argparse
import os
import platform
import time

import numpy as np

import mjdrive
from mjdrive import _core


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--town", default="town1")
    args = ap.parse_args()
    env = mjdrive.DrivingEnv(town=args.town, images=("rgb",))
    env.reset(seed=0, options={"route": 0})
    action = np.array([0.0, 0.3, 0.0], dtype=np.float32)
    t0 = time.perf_counter()
    n = 0
    while n < args.frames:
        _, _, term, trunc, _ = env.step(action)
        n += 1
        if term or trunc:
            env.reset(seed=0, options={"route": 0})
    py_fps = n / (time.perf_counter() - t0)
    env.close()
    rust_fps = _core.rust_step_fps(args.town, args.frames, 1)
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
    print(f"machine: {cpu}, {os.cpu_count()} cores")
    print(f"python env.step        {py_fps:8.1f} frames/s")
    print(f"rust loop (same work)  {rust_fps:8.1f} frames/s")
    print(f"python / rust          {100 * py_fps / rust_fps:8.1f} %  (goal: at least 80%)")


if __name__ == "__main__":
    main()
