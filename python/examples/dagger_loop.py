"""A short DAgger loop over `mjdrive.DrivingEnv(privileged=True)`.

The learner drives, mixed with the expert (the expert's action is applied with
probability beta), the expert labels every frame the learner's trajectory shows it, the
frames are aggregated and the learner is refit after each round. The learner here is
ridge regression on a downsampled grey image, the speed and the command: a stand-in for
your own network (`bench dagger` does the same with the CIL networks, in Rust).

    .venv/bin/python python/examples/dagger_loop.py [ROUNDS] [STEPS]
"""
import sys

import numpy as np

import mjdrive


def features(obs):
    grey = obs["rgb"][::8, ::8].mean(axis=2).ravel() / 255.0
    command = np.eye(6)[int(obs["command"])]
    return np.concatenate([grey, obs["speed"] / 10.0, command, [1.0]])


def fit(x, y, ridge=1.0):
    x, y = np.asarray(x), np.asarray(y)
    return np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ y)


def act(weights, obs):
    return np.clip(features(obs) @ weights, [-1.0, 0.0, 0.0], [1.0, 1.0, 1.0])


def dagger(rounds=4, steps=300, betas=(0.5, 0.25, 0.0), seed=0, town="town1"):
    """Returns the learner's weights, the aggregated features and labels, and each
    round's (beta, frames the learner drove, metres of route progress)."""
    env = mjdrive.DrivingEnv(town=town, privileged=True)
    rng = np.random.default_rng(seed)
    x, y, weights, log = [], [], None, []
    episode = 0
    for r in range(rounds):
        # Round 0 is the expert alone (behaviour cloning data); then beta decays.
        beta = 1.0 if weights is None else betas[min(r - 1, len(betas) - 1)]
        obs, info = env.reset(seed=seed * 10_000 + episode)
        learner_frames, progress = 0, 0.0
        for _ in range(steps):
            expert = info["privileged"]["expert_action"]
            x.append(features(obs))
            y.append(expert)  # the expert's label for the state the learner is in
            learner = rng.random() >= beta
            action = act(weights, obs) if learner else np.asarray(expert)
            learner_frames += learner
            obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
            progress += info["progress_m"]
            if terminated or truncated:
                episode += 1
                obs, info = env.reset(seed=seed * 10_000 + episode)
        weights = fit(x, y)
        log.append((beta, learner_frames, progress))
        print(f"round {r}: beta {beta}, the learner drove {learner_frames} of {steps} frames, {progress:.0f} m of progress; {len(x)} frames in all")
    env.close()
    return weights, x, y, log


if __name__ == "__main__":
    dagger(*(int(a) for a in sys.argv[1:3]))
