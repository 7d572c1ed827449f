"""Python policies in the CoRL 2017 benchmark, and run folders read back."""

import json
import os

from . import _core
from .env import to_arrays


def run_benchmark(policy, condition="new-town-weather", out="runs/python-policy", jobs=1, suite="corl2017", tasks=None, episodes_limit=None, repeats=1, cameras=("center",), images=("rgb",), name=None, shadows=True):
    """Drives the real suite with `policy(obs) -> [steer, throttle, brake]` (obs as in
    `DrivingEnv`) through the Rust runner, and writes the same run folder as `bench run`
    (results.json, summary.md, report.png, episodes.jsonl, frames/). Resumable: call it
    again with the same arguments after an interruption. An exception in the policy stops
    the run (that episode is not recorded) and is raised as RuntimeError. `shadows=False`
    leaves out the sun's shadows (as `bench run --no-shadows`; recorded in run.json).
    Returns the results as a dict."""
    name = name or getattr(policy, "__name__", type(policy).__name__)

    def adapter(raw):
        a = policy(to_arrays(raw))
        return [float(x) for x in a]

    text = _core.run_benchmark(adapter, condition, os.fspath(out), jobs, suite, list(tasks) if tasks else None, episodes_limit, repeats, list(cameras), list(images), name, bool(shadows))
    return json.loads(text)


def read_run(path):
    """A run folder as plain dicts: results.json, run.json and every episode record."""
    path = os.fspath(path)
    with open(os.path.join(path, "results.json")) as f:
        results = json.load(f)
    with open(os.path.join(path, "run.json")) as f:
        run = json.load(f)
    episodes = []
    with open(os.path.join(path, "episodes.jsonl")) as f:
        for line in f:
            if line.strip():
                episodes.append(json.loads(line))
    return {"results": results, "run": run, "episodes": episodes}
