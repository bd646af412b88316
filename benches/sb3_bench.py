"""The stable-baselines3 side of `sacmoe bench --peers`: the same measurements, SB3's SAC.

  python benches/sb3_bench.py updates --obs 17 --act 6 --threads 1 --n 200
  python benches/sb3_bench.py train --threads 1 --n 1000

Prints one JSON object. `updates`: gradient steps/s of SAC.train() at [256, 256], batch 256, on a
replay buffer filled with random transitions. `train`: SAC.learn() on Pendulum-v1 (env step plus
one gradient step per step), timed after learning_starts and a warm-up.
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC


class BoxEnv(gym.Env):
    """A do-nothing env with the given observation and action sizes (the update does not care)."""

    def __init__(self, obs, act):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (obs,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act,), np.float32)

    def reset(self, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def updates(args):
    model = SAC("MlpPolicy", BoxEnv(args.obs, args.act), batch_size=256, buffer_size=10_000, seed=0, device="cpu")
    rng = np.random.default_rng(0)
    buf = model.replay_buffer
    for _ in range(5_000):
        buf.add(
            rng.standard_normal((1, args.obs)).astype(np.float32),
            rng.standard_normal((1, args.obs)).astype(np.float32),
            rng.uniform(-1, 1, (1, args.act)).astype(np.float32),
            rng.standard_normal(1).astype(np.float32),
            np.zeros(1, bool),
            [{}],
        )
    model._setup_learn(1)
    model.train(gradient_steps=20, batch_size=256)  # warm-up
    t = time.perf_counter()
    model.train(gradient_steps=args.n, batch_size=256)
    return {"updates_per_s": args.n / (time.perf_counter() - t)}


def train(args):
    model = SAC("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=100, seed=0, device="cpu")
    model.learn(300)  # learning_starts + warm-up
    t = time.perf_counter()
    model.learn(args.n, reset_num_timesteps=False)
    return {"train_steps_per_s": args.n / (time.perf_counter() - t)}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["updates", "train"])
    p.add_argument("--obs", type=int, default=17)
    p.add_argument("--act", type=int, default=6)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--n", type=int, default=200)
    args = p.parse_args()
    th.set_num_threads(args.threads)
    out = updates(args) if args.mode == "updates" else train(args)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
