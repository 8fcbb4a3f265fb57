"""Steps/s of a MiniGrid environment in Python, one core, random actions, observation every step.

Usage: bench_minigrid.py ENV_ID SECONDS  ->  prints one JSON object.
"""

import json
import sys
import time

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid environments)
import numpy as np


def main():
    env_id, seconds = sys.argv[1], float(sys.argv[2])
    env = gym.make(env_id)
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, env.action_space.n, size=1 << 16).tolist()
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(1000):
            _, _, terminated, truncated, _ = env.step(actions[n & 0xFFFF])
            n += 1
            if terminated or truncated:
                env.reset()
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            break
    print(json.dumps({"env": env_id, "steps": n, "seconds": elapsed, "steps_per_s": n / elapsed,
                      "minigrid": minigrid.__version__}))


if __name__ == "__main__":
    main()
