"""stable-baselines3's SAC on our racetrack (through experiments/sacmoe_bridge.py), the trusted
learner of the learning-quality check: the same task and hyper-parameters as

    sacmoe train --env racetrack-track1 --steps N --seed S \
        --set 'env.racetrack.observation="state"' --set 'sac.actor_hidden=[128, 128]' \
        --set 'sac.critic_hidden=[128, 128]'

(SB3's defaults are ours: lr 3e-4, batch 256, buffer 1M, tau 0.005, gamma 0.99, learning from
step 100, automatic entropy with target -dim(A); the nine track1-train contexts drawn uniformly
at every reset, as curriculum A), then deterministic evaluation episodes on each set, the
same episodes (contexts and starts) that `sacmoe eval --seed 0 --contexts SET` gives. One
thread. Prints one JSON object.

  python experiments/sb3_racetrack.py --steps 150000 --seed 0 --sets track1-eval:H,track1-eval:LMH
"""

import argparse
import json
import time

import numpy as np
import torch
from stable_baselines3 import SAC

from sacmoe_bridge import SacmoeEnv

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=150_000)
parser.add_argument("--seed", type=int, default=0)
parser.add_argument("--episodes", type=int, default=50)
parser.add_argument("--sets", default="track1-eval:H,track1-eval:LMH")
parser.add_argument("--save", default=None, help="save the model here (zip)")
args = parser.parse_args()
torch.set_num_threads(1)
SETS = ['env.racetrack.observation="state"']

env = SacmoeEnv("racetrack-track1", sets=SETS)
model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [128, 128]}, seed=args.seed, verbose=0)
t = time.perf_counter()
model.learn(total_timesteps=args.steps)
secs = time.perf_counter() - t
env.close()
if args.save:
    model.save(args.save)
result = {"steps": args.steps, "seed": args.seed, "train_s": secs, "sets": {}}
for spec in args.sets.split(","):
    ev = SacmoeEnv("racetrack-track1", sets=SETS, eval_contexts=spec)
    eps = []
    for i in range(args.episodes):
        obs, _ = ev.eval_reset(0, i)
        ret, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = ev.step(action)
            ret, done = ret + r, term or trunc
        m = info["episode"]["metrics"]
        eps.append({"return": ret, **m})
    ev.close()
    laps = [e["laps"] for e in eps]
    times = [e["lap_time"] for e in eps if e.get("lap_time") is not None and np.isfinite(e["lap_time"])]
    result["sets"][spec] = {
        "laps": float(np.mean(laps)),
        "lap_time": float(np.mean(times)) if times else None,
        "crash_rate": float(np.mean([e["crashed"] for e in eps])),
        "return": float(np.mean([e["return"] for e in eps])),
    }
print(json.dumps(result))
