"""stable-baselines3's SAC on Gymnasium's Walker2d-v5 with the paper's torso range, as the
reference for sacmoe's `train --config configs/sac-moe-walker2d.toml --algo sac` on the stock
floor (`env.walker2d.floor = "stock"`): the same steps, learning_starts 10000, SB3's defaults
otherwise; then 20 deterministic evaluation episodes. One thread. Prints one JSON object.

  python experiments/sb3_walker2d.py --steps 100000
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=100_000)
parser.add_argument("--seed", type=int, default=0)
args = parser.parse_args()
torch.set_num_threads(1)


def make():
    return gym.make("Walker2d-v5", healthy_angle_range=(-0.8, 0.8), max_episode_steps=1500)


model = SAC("MlpPolicy", make(), learning_starts=10_000, seed=args.seed, verbose=0)
t = time.perf_counter()
model.learn(total_timesteps=args.steps)
secs = time.perf_counter() - t
env = make()
returns, lengths, distances = [], [], []
for ep in range(20):
    obs, _ = env.reset(seed=1000 + ep)
    x0, ret, n, done = env.unwrapped.data.qpos[0], 0.0, 0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, _ = env.step(action)
        ret, n, done = ret + r, n + 1, term or trunc
    returns.append(ret)
    lengths.append(n)
    distances.append(env.unwrapped.data.qpos[0] - x0)
print(json.dumps({
    "steps": args.steps, "train_s": secs, "mean_return": float(np.mean(returns)),
    "mean_length": float(np.mean(lengths)), "mean_distance": float(np.mean(distances)),
}))
