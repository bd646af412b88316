"""Gymnasium's side of `sacmoe bench-env --env walker2d --peers`: Walker2d-v5 steps per second.

  python benches/walker2d_bench.py --steps 20000

Uniform random actions from the env's own action space, resets included, after a short
warm-up; one thread. Prints one JSON object.
"""

import argparse
import importlib.metadata
import json
import time

import gymnasium as gym

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=20000)
args = parser.parse_args()

env = gym.make("Walker2d-v5", healthy_angle_range=(-0.8, 0.8), max_episode_steps=1500)
env.action_space.seed(0)
env.reset(seed=0)
for _ in range(200):
    _, _, term, trunc, _ = env.step(env.action_space.sample())
    if term or trunc:
        env.reset()
episodes = 0
t = time.perf_counter()
for _ in range(args.steps):
    _, _, term, trunc, _ = env.step(env.action_space.sample())
    if term or trunc:
        episodes += 1
        env.reset()
secs = time.perf_counter() - t
print(json.dumps({
    "version": importlib.metadata.version("gymnasium"),
    "mujoco": importlib.metadata.version("mujoco"),
    "steps": args.steps,
    "episodes": episodes,
    "steps_per_s": args.steps / secs,
}))
