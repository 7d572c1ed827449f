# The DAgger round chosen by its validation drive (validation suite, new-town-weather,
# one-turn, 50 episodes; never the benchmark's pairs): the highest success, the later
# round on a tie. Prints the iteration.
import json
best = None
for it in [2400, 2800, 3200, 3600, 4000, 4400, 4800]:
    r = json.load(open(f"experiments/probes/dagger-4-{it}-val/results.json"))
    assert r["complete"], it
    s = r["results"][0]["successes"]
    print(it, s, r["results"][0]["episodes"], flush=True, file=__import__("sys").stderr)
    if best is None or s >= best[1]:
        best = (it, s)
print(best[0])
