"""The peer a user would pick: Stable-Baselines3's DQN on CPU, timed for `mbbench --only peer`.

MiniGrid-Empty-8x8 with the agent's 7x7x3 image flattened (147 inputs), SB3's MlpPolicy with our
DQN's network (2x256 ReLU), batch, gamma and replay ratio (`train_freq` env steps per gradient
step = batch / samples_per_insert, one gradient step each), learning from `--learning-starts` env
steps on, as our learner does from `min_replay`. One vectorised environment, SB3's defaults
otherwise. Prints one JSON line: env steps/s and updates/s of `model.learn` (start-up included,
as our phase-2 row includes its start-up), and the counts they come from.
"""

import argparse
import json
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=20_000, help="env steps to learn for")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--gamma", type=float, default=0.9)
    ap.add_argument("--train-freq", type=int, default=8, help="env steps per gradient step")
    ap.add_argument("--learning-starts", type=int, default=2_000)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--target-period", type=int, default=500, help="gradient steps between target copies")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import gymnasium as gym
    import minigrid  # noqa: F401  (registers the MiniGrid environments)
    import stable_baselines3
    import torch
    from gymnasium.wrappers import FlattenObservation
    from minigrid.wrappers import ImgObsWrapper
    from stable_baselines3 import DQN

    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    env = FlattenObservation(ImgObsWrapper(gym.make("MiniGrid-Empty-8x8-v0")))
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=args.lr,
        batch_size=args.batch,
        gamma=args.gamma,
        train_freq=args.train_freq,
        gradient_steps=1,
        learning_starts=args.learning_starts,
        # SB3 counts target_update_interval in env steps: ours is in gradient steps
        target_update_interval=args.target_period * args.train_freq,
        buffer_size=200_000,
        policy_kwargs={"net_arch": [256, 256]},
        device="cpu",
        seed=args.seed,
        verbose=0,
    )
    model.learn(total_timesteps=args.steps)
    seconds = time.perf_counter() - start
    updates = int(model._n_updates)
    print(
        json.dumps(
            {
                "part": "peer",
                "system": "sb3-dqn",
                "version": stable_baselines3.__version__,
                "torch_threads": args.threads,
                "env_steps": int(model.num_timesteps),
                "updates": updates,
                "seconds": seconds,
                "env_steps_per_s": model.num_timesteps / seconds,
                "updates_per_s": updates / seconds,
                "train_freq": args.train_freq,
                "batch": args.batch,
                "gamma": args.gamma,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
