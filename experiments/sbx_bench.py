"""The SBX side of `sacmoe bench --peers`: SBX's SAC (stable-baselines3 on JAX, sbx-rl 0.23 /
jax 0.6.2) on the same workloads as experiments/sb3_bench.py.

  python experiments/sbx_bench.py updates --obs 17 --act 6 --threads 1 --n 200
  python experiments/sbx_bench.py train --threads 1 --n 1000

Prints one JSON object. With --threads 1, XLA runs on one thread
(`--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`) and the process is
pinned to one core (otherwise JAX takes about 1.7 cores); with N threads it is pinned to N
cores. Jit compilation is excluded: `updates` times a second `train(gradient_steps=n)` call
(SBX compiles one loop per distinct n), `train` times `learn` after learning_starts and a
warm-up.
"""

import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
# The same environment, transitions and command line as SB3's bench (it imports torch, not JAX).
from sb3_bench import BoxEnv, fill_buffer, peer_args  # noqa: E402

args = peer_args(moe=False)

# Before JAX is imported: the thread count is fixed when XLA starts.
cores = sorted(os.sched_getaffinity(0))[: args.threads]
os.sched_setaffinity(0, set(cores))
if args.threads == 1:
    os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import gymnasium as gym  # noqa: E402
import jax  # noqa: E402
from sbx import SAC  # noqa: E402


def updates():
    model = SAC("MlpPolicy", BoxEnv(args.obs, args.act), batch_size=256, buffer_size=10_000, seed=0)
    fill_buffer(model.replay_buffer, args.obs, args.act)
    model._setup_learn(1)
    model.train(gradient_steps=args.n, batch_size=256)  # compiles the loop of n updates
    t = time.perf_counter()
    model.train(gradient_steps=args.n, batch_size=256)
    # JAX dispatches asynchronously: wait until the updated parameters exist.
    jax.block_until_ready(model.policy.actor_state.params)
    return {"updates_per_s": args.n / (time.perf_counter() - t), "cores": cores}


def train():
    model = SAC("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=100, seed=0)
    model.learn(300)  # learning_starts, compilation and a warm-up
    t = time.perf_counter()
    model.learn(args.n, reset_num_timesteps=False)
    return {"train_steps_per_s": args.n / (time.perf_counter() - t), "cores": cores}


print(json.dumps(updates() if args.mode == "updates" else train()))
