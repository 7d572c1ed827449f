"""`bench cil-eval --json` of one model on a dataset, every row scored, one torch thread:
the scoring the probe scripts of this folder share. MODEL[:CHECKPOINT] names the model
folder and, optionally, one checkpoint of it. BENCH names the binary (default
target/release/bench)."""
import json, os, subprocess


def scored(data, spec):
    model, _, ck = spec.partition(":")
    cmd = [os.environ.get("BENCH", "target/release/bench"), "cil-eval", "--model", model, "--data", data, "--rows", "all", "--threads", "1", "--json"]
    if ck:
        cmd += ["--checkpoint", ck]
    return json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
