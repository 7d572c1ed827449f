#!/usr/bin/env python3
"""Every pass of a car through one of Town 2's four corners (the nodes c_sw, c_se, c_ne,
c_nw of towns/town2.toml; corner_radius 12 m) in a run's frame CSVs: its speed as it
enters the corner (the first frame within ENTRY m of the node), its lowest speed there,
its largest brake in the 30 m before, and whether it hit something static there (within
PASS m of the node; first_hits.py's rule: over 0.3 m onto a sidewalk, or a static collision). Failures alone (bend_approach.py) do not say how
often a corner is taken well; this counts both.
With --town FILE the corners are that town's c_* nodes (towns/town1.toml has four, of
the same 12 m radius), for runs in the training town.
Usage: corners.py [--town FILE] RUN_DIR [RUN_DIR...] > out.csv; a summary per run goes to stderr."""
import csv, glob, math, os, statistics, sys, tomllib

args = sys.argv[1:]
town = "towns/town2.toml"
if args[:1] == ["--town"]:
    town, args = args[1], args[2:]
with open(town, "rb") as f:
    CORNERS = {n["id"]: (n["x"], n["y"]) for n in tomllib.load(f)["nodes"] if n["id"].startswith("c_")}
assert len(CORNERS) == 4, f"{town}: expected four c_* corner nodes, found {sorted(CORNERS)}"
ENTRY, PASS, BEFORE = 14.0, 20.0, 30.0

print("run,episode,corner,entry_speed,min_speed,max_brake_before,hit")
for run in args:
    rows_out = []
    for path in sorted(glob.glob(os.path.join(run, "frames", "*.navigation.*.csv"))):
        ep = os.path.basename(path).split(".navigation.")[1].removesuffix(".csv")
        fr = list(csv.DictReader(open(path)))
        for name, (cx, cy) in CORNERS.items():
            d = [math.hypot(float(f["x"]) - cx, float(f["y"]) - cy) for f in fr]
            i = 0
            while i < len(fr):
                if d[i] >= PASS:
                    i += 1
                    continue
                j = i
                while j < len(fr) and d[j] < PASS:
                    j += 1
                inside = [k for k in range(i, j) if d[k] < ENTRY]
                if inside:
                    e = inside[0]
                    # first_hits.py's hit: over 0.3 m onto a sidewalk, or a static collision.
                    hit = any(float(fr[k]["sidewalk"]) > 0.3 or float(fr[k]["collision_other"]) > 0 for k in range(i, j))
                    # The 30 m of path before the entry frame.
                    k, run_m = e, 0.0
                    while k > 0 and run_m < BEFORE:
                        run_m += math.hypot(float(fr[k]["x"]) - float(fr[k - 1]["x"]), float(fr[k]["y"]) - float(fr[k - 1]["y"]))
                        k -= 1
                    brake = max(float(fr[m]["brake"]) for m in range(k, e + 1))
                    rows_out.append((ep, name, float(fr[e]["speed"]), min(float(fr[m]["speed"]) for m in inside), brake, int(hit)))
                i = j
    for r in rows_out:
        print(f"{run},{r[0]},{r[1]},{r[2]:.2f},{r[3]:.2f},{r[4]:.3f},{r[5]}")
    med = lambda x: f"{statistics.median(x):.2f}" if x else "-"
    for w in sorted({r[0].split(".")[0] for r in rows_out}):
        of = [r for r in rows_out if r[0].split(".")[0] == w]
        print(f"{run} {w}: {len(of)} corner passes, {sum(r[5] for r in of)} with a hit; median entry speed {med([r[2] for r in of])} m/s "
              f"(clean {med([r[2] for r in of if not r[5]])}, hit {med([r[2] for r in of if r[5]])}), lowest {med([r[3] for r in of])}, "
              f"largest brake before {med([r[4] for r in of])}", file=sys.stderr)
