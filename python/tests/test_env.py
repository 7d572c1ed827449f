"""The Python front end on the real world: the Gymnasium contract, determinism, the
GIL, privileged data, bad input, and Python policies in the real benchmark."""

import json
import math
import os
import threading
import time

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mjdrive
from mjdrive import DrivingEnv


def test_the_environment_passes_gymnasiums_checker():
    env = DrivingEnv(town="town2", weather=14, images=("rgb", "active_depth"), render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    frame = env.render()
    assert frame.shape == (300, 400, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.close()


def test_registered_towns_make_and_step():
    for env_id, town in (("mjdrive/Town1-v0", "town1"), ("mjdrive/Town2-v0", "town2")):
        env = gymnasium.make(env_id)
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs), env_id
        assert obs["rgb"].shape == (88, 200, 3) and obs["rgb"].dtype == np.uint8
        assert obs["command"] in (0, 2, 3, 4, 5)
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.5, 0.0], dtype=np.float32))
        for k in ("opposite_lane", "off_road", "collision_vehicles", "collision_pedestrians", "collision_other", "events", "progress_m"):
            assert k in info, k
        assert isinstance(reward, float) and not terminated
        assert env.unwrapped._core.town == town
        env.close()


def rollout(seed, actions, **kw):
    env = DrivingEnv(town="town2", images=("rgb", "seg"), traffic="dynamic", **kw)
    obs, _ = env.reset(seed=seed)
    seen = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        seen.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    env.close()
    return seen, rewards


def test_the_same_seed_and_actions_give_the_same_observations():
    rng = np.random.default_rng(0)
    actions = [np.array([rng.uniform(-0.2, 0.2), rng.uniform(0.3, 0.7), 0.0]) for _ in range(40)]
    a, ra = rollout(5, actions)
    b, rb = rollout(5, actions)
    assert ra == rb
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            assert np.array_equal(x[k], y[k]), k
    c, _ = rollout(6, actions)
    assert not np.array_equal(a[0]["rgb"], c[0]["rgb"]), "another seed, another route"


def test_reward_is_route_progress_minus_infractions():
    env = DrivingEnv(town="town1")
    obs, info = env.reset(seed=2)
    total, progress = 0.0, 0.0
    for _ in range(60):
        obs, r, term, trunc, info = env.step([0.0, 0.6, 0.0])
        total += r
        progress += info["progress_m"]
        ev = info["events"]
        penalty = 10 * (ev["sidewalk"] + ev["opposite_lane"]) + 100 * (ev["collision_other"] + ev["collision_vehicles"] + ev["collision_pedestrians"])
        assert math.isclose(r, info["progress_m"] - penalty, abs_tol=1e-9)
        if term or trunc:
            break
    assert progress > 5.0, "driving ahead makes progress along the route"
    env.close()


def test_the_gil_is_released_while_the_world_steps_and_renders():
    env = DrivingEnv(town="town1", images=("rgb", "active_depth", "seg"))
    env.reset(seed=0)
    ticks = [0]
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks[0] += 1

    t = threading.Thread(target=count)
    t.start()
    time.sleep(0.05)
    before = ticks[0]
    for _ in range(20):
        env.step([0.0, 0.3, 0.0])
    during = ticks[0] - before
    stop.set()
    t.join()
    env.close()
    # With the GIL held for the whole step the counter would barely move.
    assert during > 10_000, during


def test_privileged_data_only_when_asked():
    env = DrivingEnv(town="town1")
    _, info = env.reset(seed=1)
    assert "privileged" not in info
    env.close()
    env = DrivingEnv(town="town1", privileged=True)
    _, info = env.reset(seed=1)
    p = info["privileged"]
    assert len(p["expert_action"]) == 3 and len(p["route_ahead"]) > 5 and p["route_remaining"] > 0
    # Following the expert's action drives the route.
    for _ in range(80):
        _, _, term, trunc, info = env.step(info["privileged"]["expert_action"])
        if term or trunc:
            break
    assert info["remaining"] < p["route_remaining"] - 10
    env.close()


def test_every_camera_and_image_kind_has_its_key_shape_and_dtype():
    env = DrivingEnv(town="town2", cameras=("center", "left", "right"), images=("rgb", "active_depth", "depth", "seg"))
    obs, _ = env.reset(seed=4)
    assert env.observation_space.contains(obs)
    assert obs["left_rgb"].shape == (88, 200, 3) and obs["right_seg"].shape == (88, 200, 1)
    assert obs["depth"].dtype == np.float32 and 0.5 < float(np.median(obs["depth"])) < 1000
    assert obs["seg"].max() <= 4 and obs["active_depth"].dtype == np.uint8
    env.close()


def test_bad_input_raises_a_one_line_python_exception():
    def one_line(e):
        assert "\n" not in str(e.value), str(e.value)

    with pytest.raises(ValueError) as e:
        DrivingEnv(town="town9")
    one_line(e)
    assert "unknown town 'town9'" in str(e.value)
    with pytest.raises(ValueError) as e:
        DrivingEnv(town="town1", images=("rgb", "lidar"))
    assert "'lidar'" in str(e.value)
    with pytest.raises(ValueError):
        DrivingEnv(town="town1", weather=2)
    env = DrivingEnv(town="town1")
    with pytest.raises(RuntimeError):
        env.step([0.0, 0.0, 0.0])
    env.reset(seed=0)
    with pytest.raises(ValueError) as e:
        env.step([0.0, 0.5])
    one_line(e)
    with pytest.raises(ValueError) as e:
        env.step([float("nan"), 0.5, 0.0])
    assert "finite" in str(e.value)
    with pytest.raises(ValueError) as e:
        env.reset(seed=0, options={"start": [0.0, 0.0, 0.0], "goal": [1.0, 1.0, 0.0]})
    one_line(e)
    assert "not on a lane centreline" in str(e.value)
    with pytest.raises(ValueError):
        env.reset(seed=0, options={"teleport": True})
    env.close()
    with pytest.raises(RuntimeError) as e:
        env.reset(seed=0)
    assert "closed" in str(e.value)


def test_bad_reset_options_and_counts_name_the_option():
    env = DrivingEnv(town="town1")
    for opts, word in (({"route": -1}, "'route'"), ({"weather": -4}, "'weather'"), ({"route": 1.5}, "'route'")):
        with pytest.raises(ValueError) as e:
            env.reset(seed=0, options=opts)
        assert word in str(e.value) and "non-negative integer" in str(e.value), str(e.value)
    with pytest.raises(ValueError) as e:
        env.reset(seed=-3)
    assert "seed" in str(e.value)
    # route together with start/goal used to ignore the route without a word.
    pair = {"start": [438.25, 292.94, -90.0], "goal": [438.25, 80.88, -90.0]}
    with pytest.raises(ValueError) as e:
        env.reset(seed=0, options={"route": 3, **pair})
    assert "not both" in str(e.value)
    # A start equal to the goal used to return an already-ended episode.
    with pytest.raises(ValueError) as e:
        env.reset(seed=0, options={"start": pair["start"], "goal": pair["start"]})
    assert "ended at reset" in str(e.value) and "\n" not in str(e.value), str(e.value)
    obs, info = env.reset(seed=0, options=pair)
    assert info["ending"] is None
    env.close()
    with pytest.raises(ValueError) as e:
        DrivingEnv(town="town1", weather=-4)
    assert "weather" in str(e.value)
    # More traffic than the town holds: refused at once, before the model is built
    # (100000 vehicles used to hang reset for minutes).
    env = DrivingEnv(town="town2", traffic="dynamic", vehicles=100000)
    t0 = time.time()
    with pytest.raises(ValueError) as e:
        env.reset(seed=0)
    assert time.time() - t0 < 30
    assert "vehicles: 100000 asked, but town2 holds at most" in str(e.value), str(e.value)
    env.close()


def test_an_environment_used_from_another_thread_raises_runtime_error_not_a_panic():
    env = DrivingEnv(town="town2")
    env.reset(seed=1)
    caught = []

    def other():
        try:
            env.step([0.0, 0.3, 0.0])
        except Exception as e:  # a PanicException would not be caught here
            caught.append(e)

    t = threading.Thread(target=other)
    t.start()
    t.join()
    assert len(caught) == 1 and isinstance(caught[0], RuntimeError), caught
    assert "bound to the thread that created it" in str(caught[0])
    # Still usable on its own thread.
    env.step([0.0, 0.3, 0.0])
    env.close()


def slow_forward(obs):
    # Straight on, gently: a Python policy with the documented contract.
    return [0.0, 0.35 if obs["speed"][0] < 4.0 else 0.0, 0.0]


def test_a_python_policy_runs_the_benchmark_and_resumes(tmp_path):
    out = tmp_path / "run"
    kw = dict(condition="new-town", out=out, tasks=["straight"], episodes_limit=2, jobs=2)
    res = mjdrive.run_benchmark(slow_forward, **kw)
    assert res["config"]["agent"] == "python:slow_forward" and res["episodes_done"] == 2
    assert not res["agent"]["privileged"] and res["agent"]["rig"]["cameras"] == ["center"]
    for f in ("results.json", "summary.md", "report.png", "README.md", "episodes.jsonl", "run.json"):
        assert (out / f).exists(), f
    run = mjdrive.read_run(out)
    assert len(run["episodes"]) == 2 and run["results"]["results"][0]["task"] == "straight"
    first = (out / "episodes.jsonl").read_text()
    again = mjdrive.run_benchmark(slow_forward, **kw)
    assert (out / "episodes.jsonl").read_text() == first, "a finished run is not driven again"
    assert again["results"] == res["results"]
    # The frame logs are the benchmark's own: `bench report --verify` accepts them.
    for e in run["episodes"]:
        assert (out / "frames" / (e["id"]["condition"] + "." + e["id"]["task"] + f".w{e['id']['weather']}.p{e['id']['pair']:02d}.r{e['id']['repeat']}.csv")).exists()


def test_an_exception_in_the_policy_stops_the_run_and_records_nothing(tmp_path):
    def broken(obs):
        raise KeyError("no such sensor")

    with pytest.raises(RuntimeError) as e:
        mjdrive.run_benchmark(broken, condition="new-town", out=tmp_path / "run", tasks=["straight"], episodes_limit=1)
    assert "no such sensor" in str(e.value) and "\n" not in str(e.value)
    log = tmp_path / "run" / "episodes.jsonl"
    assert not log.exists() or log.read_text() == "", "the failed episode is not recorded"


def test_shadows_can_be_left_out_and_only_the_picture_changes():
    def first(shadows):
        env = mjdrive.DrivingEnv(town="town1", weather=1, images=("rgb", "seg"), shadows=shadows)
        obs, _ = env.reset(seed=3)
        env.close()
        return obs
    lit, flat = first(True), first(False)
    assert np.array_equal(lit["seg"], flat["seg"])
    # The sun's shadows change the picture (shaded pixels; the Rust tests check where).
    changed = np.abs(lit["rgb"].astype(int) - flat["rgb"].astype(int)).max(axis=2) > 10
    assert changed.mean() > 0.02, changed.mean()


def test_the_documented_dagger_loop_labels_the_learners_own_frames():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).parents[1] / "examples" / "dagger_loop.py"
    spec = importlib.util.spec_from_file_location("dagger_loop", path)
    loop = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loop)
    weights, x, y, log = loop.dagger(rounds=3, steps=40, betas=(0.5, 0.0), seed=1)
    assert len(x) == len(y) == 120 and weights.shape == (len(x[0]), 3)
    # Round 0 is the expert's alone; the last round the learner drives every frame.
    assert [b for b, _, _ in log] == [1.0, 0.5, 0.0]
    assert log[0][1] == 0 and log[2][1] == 40 and 0 < log[1][1] < 40
    assert all(np.isfinite(v).all() for v in y)
