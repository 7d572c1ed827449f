#!/usr/bin/env python3
"""The follow-lane head's steering on a dataset's bend frames with its speed input set to
0, 2, 5 and 9.5 m/s (`bench cil-eval --json`'s bend_steer_response), one CSV row per model
and speed: mean |steer| of the expert and of the network, and the network's steer as a
share of the expert's on the frames steering 0.2 or more. With --turns, the same on the
moving turn-left and turn-right frames with their commanded head (turn_steer_response).
Usage: bend_steer.py [--turns] DATA MODEL[:CHECKPOINT]... > out.csv (scored with --rows all)."""
import sys
from cil_eval import scored

args = sys.argv[1:]
turns = bool(args) and args[0] == "--turns"
if turns:
    args = args[1:]
data, models = args[0], args[1:]
kind = "turn" if turns else "bend"
print(f"model,checkpoint,data,{kind}_frames,speed_input,label_abs_steer,net_abs_steer,steer_ratio")
for m in models:
    e = scored(data, m)
    for b in e[f"{kind}_steer_response"]:
        print(f"{e['model']},{e['checkpoint']},{data},{e[f'{kind}_frames']},{b['speed']},{b['label_abs_steer']:.3f},"
              f"{b['abs_steer']:.3f},{b['steer_ratio']:.3f}", flush=True)
