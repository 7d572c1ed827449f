#!/usr/bin/env python3
"""Per task of each run folder given: episodes, success, stalls (timeouts under 10% of the
route), median completion and collisions with static things, from its episodes.jsonl."""
import json, sys, statistics
for d in sys.argv[1:]:
    rows = [json.loads(l) for l in open(f"{d}/episodes.jsonl")]
    for task in ["straight", "one-turn", "navigation", "navigation-dynamic"]:
        r = [x for x in rows if x["id"]["task"] == task]
        if not r:
            continue
        ok = sum(x["success"] for x in r)
        stall = sum(x["ending"] == "timeout" and x["completion"] < 0.1 for x in r)
        coll = sum(x["events"]["collision_other"] > 0 for x in r)
        med = statistics.median(x["completion"] for x in r)
        print(f"{d}\t{task}\t{len(r)} episodes\tsuccess {100*ok/len(r):.0f}%\tstalls {stall}\tmedian completion {med:.2f}\tstatic collisions in {coll}")
