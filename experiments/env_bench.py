"""The Python side of `sacmoe bench-env --peers`: environment steps per second.

  python experiments/env_bench.py --env racetrack --steps 300     # highway-env's racetrack-v0
  python experiments/env_bench.py --env walker2d --steps 20000    # Gymnasium's Walker2d-v5

Uniform random actions from the env's own action space, resets included, after a short
warm-up; one thread. Prints one JSON object.
"""

import argparse
import importlib.metadata
import json
import time

import gymnasium as gym

parser = argparse.ArgumentParser()
parser.add_argument("--env", choices=["racetrack", "walker2d"], default="racetrack")
parser.add_argument("--steps", type=int, default=300)
args = parser.parse_args()

if args.env == "racetrack":
    import highway_env  # registers the environments

    gym.register_envs(highway_env)
    env = gym.make("racetrack-v0")
    versions = {"version": importlib.metadata.version("highway-env")}
else:
    # The paper's torso-angle range and episode length, as sacmoe's walker2d.
    env = gym.make("Walker2d-v5", healthy_angle_range=(-0.8, 0.8), max_episode_steps=1500)
    versions = {"version": importlib.metadata.version("gymnasium"), "mujoco": importlib.metadata.version("mujoco")}
env.action_space.seed(0)
env.reset(seed=0)
for _ in range(10 if args.env == "racetrack" else 200):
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
print(json.dumps({**versions, "steps": args.steps, "episodes": episodes, "steps_per_s": args.steps / secs}))
