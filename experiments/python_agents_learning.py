"""Learning check of sacmoe.SAC and sacmoe.SACMoE from Python (issue 34): each on Gymnasium's
own Pendulum-v1 with stable-baselines3's defaults, 15k steps, seeds 0 1 2, then 10
deterministic episodes from the reset seeds `sacmoe eval --seed 0` uses. With --sb3, SB3's SAC
the same way, in the same run. One JSON line per run, then the mean with its 95% t-interval
per algorithm; exit 1 when a sacmoe algorithm's mean is below --floor (-300).

    python experiments/python_agents_learning.py [--out DIR] [--seeds 0 1 2] [--steps 15000] [--sb3] [--threads 1]

The saved models (run folders) go to DIR/<algo>/seed_<s>; a rerun reuses those that exist.
"""

import argparse
import json
import pathlib
import sys
import time

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchlib import fail, mean_ci  # noqa: E402


def evaluate(predict, seeds):
    env = gym.make("Pendulum-v1")
    returns = []
    for s in seeds:
        obs, _ = env.reset(seed=int(s))
        total, done = 0.0, False
        while not done:
            action = predict(obs)
            obs, r, term, trunc, _ = env.step(action)
            total += float(r)
            done = term or trunc
        returns.append(total)
    return float(np.mean(returns))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/python-agents-learning")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=15_000)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--floor", type=float, default=-300.0)
    p.add_argument("--sb3", action="store_true", help="also stable-baselines3's SAC, the same way")
    p.add_argument("--threads", type=int, default=1, help="torch's threads (ours and SB3's)")
    a = p.parse_args()
    import torch

    torch.set_num_threads(a.threads)
    try:
        import sacmoe
        from sacmoe import SAC, SACMoE
    except ImportError as e:
        fail(f"sacmoe's agents are not installed: run scripts/python-package.sh ({e})")
    seeds = sacmoe.agents.eval_seeds(0, a.episodes)
    algos = {"sac": SAC, "sac-moe": SACMoE}
    if a.sb3:
        from stable_baselines3 import SAC as Sb3Sac

        algos["sb3-sac"] = Sb3Sac
    results = {}
    for name, cls in algos.items():
        for seed in a.seeds:
            folder = pathlib.Path(a.out) / name / f"seed_{seed}"
            t = time.time()
            if name == "sb3-sac":
                model = cls("MlpPolicy", gym.make("Pendulum-v1"), seed=seed)
                model.learn(a.steps)
            elif (folder / "checkpoint.ckpt").exists():
                model = cls.load(folder)
            else:
                model = cls("MlpPolicy", gym.make("Pendulum-v1"), seed=seed)
                model.learn(a.steps)
                model.save(folder)
            ret = evaluate(lambda o: model.predict(o, deterministic=True)[0], seeds)
            results.setdefault(name, []).append(ret)
            print(json.dumps({"algo": name, "seed": seed, "steps": a.steps, "mean_return": ret,
                              "wall_s": round(time.time() - t, 1)}), flush=True)
    ok = True
    for name, rets in results.items():
        m, ci = mean_ci(rets)
        print(f"{name}: mean return {m:.1f} ± {ci:.1f} over seeds {a.seeds} ({a.episodes} episodes each)")
        ok &= name == "sb3-sac" or m >= a.floor
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
