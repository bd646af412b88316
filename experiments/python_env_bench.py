"""Environment steps per second from Python (issue 17's benchmark): one sacmoe racetrack
through `gymnasium.make` (and unwrapped), the vector env with N environments (N env steps per
call), the same racetrack stepped natively in Rust (`sacmoe bench-env`), and highway-env's
racetrack-v0 (`experiments/env_bench.py`), all in this run, one thread each. Uniform random actions
drawn beforehand; resets included. Prints a table, or one JSON object with --json.

  scripts/python-package.sh && $SACMOE_VENV/bin/python experiments/python_env_bench.py
  taskset -c 0 $SACMOE_VENV/bin/python experiments/python_env_bench.py --observation state
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import sacmoe

ROOT = Path(__file__).resolve().parents[1]
parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=100_000, help="env steps per measurement")
parser.add_argument("--num-envs", type=int, default=16)
parser.add_argument("--observation", default="grid-state", choices=["grid-state", "grid", "state"])
parser.add_argument("--json", action="store_true")
args = parser.parse_args()
ID = "sacmoe/Racetrack-Track1-v0"
rng = np.random.default_rng(0)


def single(env):
    actions = rng.uniform(-1, 1, size=(4096, 2)).astype(np.float32)
    env.reset(seed=0)
    t = time.perf_counter()
    for k in range(args.steps):
        _, _, term, trunc, _ = env.step(actions[k & 4095])
        if term or trunc:
            env.reset()
    return args.steps / (time.perf_counter() - t)


def vector():
    vec = sacmoe.make_vec(ID, num_envs=args.num_envs, observation=args.observation)
    actions = rng.uniform(-1, 1, size=(64, args.num_envs, 2)).astype(np.float32)
    vec.reset(seed=0)
    calls = max(1, args.steps // args.num_envs)
    t = time.perf_counter()
    for k in range(calls):
        vec.step(actions[k & 63])
    return calls * args.num_envs / (time.perf_counter() - t)


def native():
    sacmoe_bin = os.environ.get("SACMOE_BIN", str(ROOT / "target" / "release" / "sacmoe"))
    cmd = [sacmoe_bin, "bench-env", "--observation", args.observation, "--steps", str(args.steps), "--json"]
    return json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)["ours"][0]["steps_per_s"]


def highway():
    cmd = [sys.executable, str(ROOT / "experiments" / "env_bench.py"), "--env", "racetrack", "--steps", "300"]
    return json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)["steps_per_s"]


made = gym.make(ID, observation=args.observation)
report = {
    "observation": args.observation,
    "python_gym_make_steps_per_s": single(made),
    "python_unwrapped_steps_per_s": single(made.unwrapped),
    "python_vec_steps_per_s": vector(),
    "num_envs": args.num_envs,
    "rust_native_steps_per_s": native(),
    "highway_env_steps_per_s": highway(),
}
report["vec_over_native"] = report["python_vec_steps_per_s"] / report["rust_native_steps_per_s"]
report["gym_make_over_highway_env"] = report["python_gym_make_steps_per_s"] / report["highway_env_steps_per_s"]
if args.json:
    print(json.dumps(report))
else:
    r = report
    print(f"racetrack-track1, observation {r['observation']}, one thread:")
    print(f"  from Python, gymnasium.make:   {r['python_gym_make_steps_per_s']:10.0f} steps/s ({r['gym_make_over_highway_env']:.0f}x highway-env)")
    print(f"  from Python, unwrapped:        {r['python_unwrapped_steps_per_s']:10.0f} steps/s")
    print(f"  from Python, vector env of {r['num_envs']:<3} {r['python_vec_steps_per_s']:10.0f} steps/s ({100 * r['vec_over_native']:.0f}% of native)")
    print(f"  Rust, native (sacmoe bench-env): {r['rust_native_steps_per_s']:8.0f} steps/s")
    print(f"  highway-env racetrack-v0:      {r['highway_env_steps_per_s']:10.1f} steps/s")
