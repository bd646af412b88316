"""highway-env's side of `sacmoe bench-env --peers`: racetrack-v0 steps per second.

  python benches/highway_bench.py --steps 300

Uniform random actions from the env's own action space, resets included, after a short
warm-up; one thread. Prints one JSON object.
"""

import argparse
import importlib.metadata
import json
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers the environments)

gym.register_envs(highway_env)

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=300)
args = parser.parse_args()

env = gym.make("racetrack-v0")
env.action_space.seed(0)
env.reset(seed=0)
for _ in range(10):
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
    "version": importlib.metadata.version("highway-env"),
    "steps": args.steps,
    "episodes": episodes,
    "steps_per_s": args.steps / secs,
}))
