#!/usr/bin/env python3
"""One table row per `bench cil-eval --json` file given: per-branch brake MAE, the
network's braking share per speed band (and on the waiting frames), the live units of
the perception tower's fc1 and the joint layer, and the brake at rest per branch."""
import json, sys

def row(path):
    j = json.load(open(path))
    br = {b["branch"]: b["mae"]["brake"] for b in j["per_branch"]}
    units = {u["layer"]: u["live"] for u in j["unit_activity"]}
    bands = {b["band"]: (b["braking_share"], b["label_braking_share"], b.get("waiting_braking_share")) for b in j["per_speed"]}
    sr = j["speed_response"]
    rest = {name: acts[0][2] for name, acts in sr["per_branch"]}
    rest_t = {name: acts[0][1] for name, acts in sr["per_branch"]}
    return br, units, bands, rest, rest_t, j["mae"]

for p in sys.argv[1:]:
    br, units, bands, rest, rest_t, mae = row(p)
    print(f"## {p}")
    print("brake MAE per branch:", {k: round(v, 6) for k, v in br.items()}, "| overall MAE:", {k: round(v, 4) for k, v in mae.items()})
    print("live: perception0.fc1", units.get("perception0.fc1"), "perception0.fc2", units.get("perception0.fc2"), "joint", units.get("joint"), "measurements.fc1", units.get("measurements.fc1"))
    print("braking share net/label (waiting) per band:", {k: tuple(None if x is None else round(x, 3) for x in v) for k, v in bands.items()})
    print("at 0 m/s on one frame, brake:", {k: round(v, 3) for k, v in rest.items()}, "throttle:", {k: round(v, 3) for k, v in rest_t.items()})
