"""mjdrive from Python: the same world, episodes and benchmark as the `bench` command.

    import gymnasium, mjdrive
    env = gymnasium.make("mjdrive/Town1-v0")            # or mjdrive.DrivingEnv(town="town2", ...)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    mjdrive.run_benchmark(policy, condition="new-town-weather", out="runs/mine")
    results = mjdrive.read_run("runs/mine")
"""

from gymnasium.envs.registration import register

from . import _core
from .benchmark import read_run, run_benchmark
from .env import DrivingEnv

__all__ = ["DrivingEnv", "run_benchmark", "read_run", "versions"]


def versions():
    """(MuJoCo, libtorch) versions of this build."""
    return _core.versions()


for _town, _id in (("town1", "mjdrive/Town1-v0"), ("town2", "mjdrive/Town2-v0")):
    register(id=_id, entry_point="mjdrive.env:DrivingEnv", kwargs={"town": _town})
