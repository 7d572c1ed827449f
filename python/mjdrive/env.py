"""`DrivingEnv`: a Gymnasium environment over one mjdrive world.

Observation (a `Dict` space): per camera of the rig, its images as HWC arrays at the
200x88 network view, keyed `rgb`, `active_depth`, `depth`, `seg` for the centre camera
and `left_rgb`, `right_seg`, ... for the side cameras (uint8; `depth` is float32 metres);
`speed` (m/s, shape (1,), within +-60) and `command` (2 follow lane, 3 left, 4 right, 5 straight,
0 goal). Action: `Box` [steer, throttle, brake], steer in [-1, 1] (positive right),
throttle and brake in [0, 1]; out-of-range values are clamped (and counted), a NaN
raises ValueError.

Reward per step: route progress in metres (the decrease of the distance left along the
route) minus 10 per sidewalk or opposite-lane event and 100 per collision event, events
counted by the benchmark's rules (protocol section 6) at the frame they happen.
`terminated` on reaching the goal or a failed episode (divergence), `truncated` when
the time budget (the route at 10 km/h plus 10 s) runs out. `info` holds the frame's log
line (footprint fractions `opposite_lane`, `off_road`, `sidewalk`; accumulated impulses
`collision_vehicles`, `collision_pedestrians`, `collision_other`; `remaining`,
`goal_distance`, ...), `events` (new this frame), `progress_m`, `ending`, and with
`privileged=True` a `privileged` dict: the expert's action for this observation and the
route ahead.
"""

import numpy as np
import gymnasium as gym
from gymnasium import spaces

from . import _core

H, W = 88, 200
KINDS = ("rgb", "active_depth", "depth", "seg")


def _key(camera, kind):
    return kind if camera == "center" else f"{camera}_{kind}"


def to_arrays(raw):
    """The core's observation dict (bytes) as numpy arrays."""
    out = {"speed": np.array([raw["speed"]], dtype=np.float32), "command": int(raw["command"])}
    for cam, imgs in raw["cameras"].items():
        for kind, b in imgs.items():
            if kind == "rgb":
                a = np.frombuffer(b, dtype=np.uint8).reshape(H, W, 3)
            elif kind == "depth":
                a = np.frombuffer(b, dtype="<f4").reshape(H, W, 1)
            else:
                a = np.frombuffer(b, dtype=np.uint8).reshape(H, W, 1)
            out[_key(cam, kind)] = a
    return out


def _check_count(what, v):
    """A seed, route or weather id: None or a non-negative integer (ValueError naming
    the option otherwise, instead of the binding's integer-conversion error)."""
    if v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
        raise ValueError(f"{what} must be a non-negative integer, got {v!r}")


class DrivingEnv(gym.Env):
    """One town and weather; options of `reset` choose the route, start/goal, weather.

    Args:
        town: "town1", "town2" or a path to a town .toml file.
        weather: preset id (1, 3, 6, 8 train; 4, 14 test).
        cameras: rig cameras ("center", "left", "right").
        images: image kinds ("rgb", "active_depth", "depth", "seg").
        traffic: "none" or "dynamic" (the suite's counts); vehicles/pedestrians override.
        privileged: add the expert's action and the route ahead to `info`.
        render_mode: None or "rgb_array" (the centre camera at 400x300).
        shadows: the sun's shadows in the sun weathers (False: as `--no-shadows`,
            about 2.5 times faster rendering there).

    Threads: an environment is bound to the thread that created it (its world and GL
    context live there). Calling it from another thread raises RuntimeError; create one
    environment per thread. Several environments in several threads run in parallel
    (the GIL is released while the world steps and renders).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, town="town1", weather=1, cameras=("center",), images=("rgb",), traffic="none", vehicles=None, pedestrians=None, privileged=False, render_mode=None, shadows=True):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r} (None, 'rgb_array')")
        self.render_mode = render_mode
        _check_count("weather", weather)
        for name, v in (("vehicles", vehicles), ("pedestrians", pedestrians)):
            _check_count(name, v)
        self._core = _core.Env(town, weather, list(cameras), list(images), traffic, vehicles, pedestrians, privileged, bool(shadows))
        self._closed = False
        obs = {}
        for cam in cameras:
            for kind in images:
                if kind == "rgb":
                    obs[_key(cam, kind)] = spaces.Box(0, 255, (H, W, 3), np.uint8)
                elif kind == "depth":
                    obs[_key(cam, kind)] = spaces.Box(0.0, 1000.0, (H, W, 1), np.float32)
                elif kind == "seg":
                    obs[_key(cam, kind)] = spaces.Box(0, 4, (H, W, 1), np.uint8)
                else:
                    obs[_key(cam, kind)] = spaces.Box(0, 255, (H, W, 1), np.uint8)
        obs["speed"] = spaces.Box(-60.0, 60.0, (1,), np.float32)
        obs["command"] = spaces.Discrete(6)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(np.array([-1.0, 0.0, 0.0], dtype=np.float32), np.array([1.0, 1.0, 1.0], dtype=np.float32), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        """Options: `route` (int, a seeded random route), or `start` and `goal`
        ([x, y, heading degrees]); `weather` (preset id). Without a seed, one is drawn
        from the environment's generator (seeded by the last `reset(seed=...)`)."""
        _check_count("seed", seed)
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"route", "start", "goal", "weather"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)} (route, start, goal, weather)")
        for name in ("route", "weather"):
            _check_count(f"reset option {name!r}", options.get(name))
        if options.get("route") is not None and (options.get("start") is not None or options.get("goal") is not None):
            raise ValueError("reset options: give 'route' or 'start' and 'goal', not both")
        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31))
        raw, info = self._core.reset(ep_seed, options.get("route"), options.get("start"), options.get("goal"), options.get("weather"))
        return to_arrays(raw), info

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"the action must have shape (3,) [steer, throttle, brake], got {a.shape}")
        raw, reward, terminated, truncated, info = self._core.step(float(a[0]), float(a[1]), float(a[2]))
        return to_arrays(raw), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return np.frombuffer(self._core.render(400, 300), dtype=np.uint8).reshape(300, 400, 3)

    def close(self):
        if not self._closed:
            self._core.close()
            self._closed = True
