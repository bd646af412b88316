"""The stable-baselines3 side of `sacmoe bench --peers`: the same measurements, SB3's SAC.

  python experiments/sb3_bench.py updates --obs 17 --act 6 --threads 1 --n 200 [--moe]
  python experiments/sb3_bench.py train --threads 1 --n 1000

Prints one JSON object. `updates`: gradient steps/s of SAC.train() at [256, 256], batch 256, on a
replay buffer filled with random transitions; with --moe the actor is design §3's MoE actor written
in PyTorch (as the paper's stack would have it). `train`: SAC.learn() on Pendulum-v1 (env step
plus one gradient step per step), timed after learning_starts and a warm-up.
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.sac.policies import Actor, SACPolicy
from torch import nn


class MoeActor(Actor):
    """design §3's actor: encoder -> T tokens of d -> noisy top-k router over E experts -> head.

    SB3's SAC.train has no hook for an auxiliary loss, so the load loss is computed in the
    training forward pass and joined to the graph as lambda * (L - L.detach()): the same
    computation and backward work as adding it to the actor loss, values unchanged."""

    T, D, E, K, H, LAMBDA = 8, 32, 4, 2, 64, 0.01

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        obs = self.features_dim
        act = self.action_space.shape[0]
        T, D, E, H = self.T, self.D, self.E, self.H
        self.latent_pi = nn.Sequential(nn.Linear(obs, 256), nn.ReLU(), nn.Linear(256, T * D))
        self.router = nn.Linear(D, E)
        self.w1 = nn.Parameter(th.empty(E, D, H).uniform_(-D**-0.5, D**-0.5))
        self.b1 = nn.Parameter(th.empty(E, 1, H).uniform_(-D**-0.5, D**-0.5))
        self.w2 = nn.Parameter(th.empty(E, H, D).uniform_(-H**-0.5, H**-0.5))
        self.b2 = nn.Parameter(th.empty(E, 1, D).uniform_(-H**-0.5, H**-0.5))
        self.mu = nn.Linear(T * D, act)
        self.log_std = nn.Linear(T * D, act)

    def get_action_dist_params(self, obs):
        features = self.extract_features(obs, self.features_extractor)
        b = features.shape[0]
        h = self.latent_pi(features).reshape(b * self.T, self.D)
        z = self.router(h)
        noisy = z + th.randn_like(z) / self.E if self.training else z
        probs = noisy.softmax(-1)
        top = noisy.topk(self.K + 1 if self.K < self.E else self.K, dim=-1)
        idx = top.indices[:, : self.K]
        mask = th.zeros_like(probs).scatter(1, idx, 1.0)
        w = probs * mask
        w = w / w.sum(-1, keepdim=True)
        u = th.relu(th.baddbmm(self.b1, h.unsqueeze(0).expand(self.E, -1, -1), self.w1))
        y = (th.baddbmm(self.b2, u, self.w2) * w.t().unsqueeze(-1)).sum(0).reshape(b, -1)
        mean, log_std = self.mu(y), th.clamp(self.log_std(y), -20, 2)
        if self.training:
            vals = top.values.detach()
            thr = th.where(mask > 0, vals[:, self.K : self.K + 1], vals[:, self.K - 1 : self.K])
            p = 0.5 * (1 + th.erf((z - thr) * self.E / 2**0.5))
            load = p.sum(0)
            loss = load.var(unbiased=False) / (load.mean() ** 2 + 1e-10)
            mean = mean + self.LAMBDA * (loss - loss.detach())
        return mean, log_std, {}


class MoePolicy(SACPolicy):
    def make_actor(self, features_extractor=None):
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return MoeActor(**kwargs).to(self.device)


class BoxEnv(gym.Env):
    """A do-nothing env with the given observation and action sizes (the update does not care)."""

    def __init__(self, obs, act):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (obs,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act,), np.float32)

    def reset(self, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def fill_buffer(buf, obs, act, n=5_000):
    """Fills a replay buffer with `n` random transitions (the update does not care which)."""
    rng = np.random.default_rng(0)
    for _ in range(n):
        buf.add(
            rng.standard_normal((1, obs)).astype(np.float32),
            rng.standard_normal((1, obs)).astype(np.float32),
            rng.uniform(-1, 1, (1, act)).astype(np.float32),
            rng.standard_normal(1).astype(np.float32),
            np.zeros(1, bool),
            [{}],
        )


def updates(args):
    policy = MoePolicy if args.moe else "MlpPolicy"
    model = SAC(policy, BoxEnv(args.obs, args.act), batch_size=256, buffer_size=10_000, seed=0, device=args.device)
    fill_buffer(model.replay_buffer, args.obs, args.act)
    model._setup_learn(1)
    model.train(gradient_steps=20, batch_size=256)  # warm-up
    sync(args)
    t = time.perf_counter()
    model.train(gradient_steps=args.n, batch_size=256)
    sync(args)
    return {"updates_per_s": args.n / (time.perf_counter() - t)}


def train(args):
    model = SAC("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=100, seed=0, device=args.device)
    model.learn(300)  # learning_starts + warm-up
    sync(args)
    t = time.perf_counter()
    model.learn(args.n, reset_num_timesteps=False)
    sync(args)
    return {"train_steps_per_s": args.n / (time.perf_counter() - t)}


def sync(args):
    """Waits for the GPU's queued work, so that a timing covers it."""
    if args.device != "cpu":
        th.cuda.synchronize()


def peer_args(moe=True):
    """The command line of the peer benches (this one and experiments/sbx_bench.py)."""
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["updates", "train"])
    p.add_argument("--obs", type=int, default=17)
    p.add_argument("--act", type=int, default=6)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--device", default="cpu", help="cpu or cuda (SB3 only)")
    if moe:
        p.add_argument("--moe", action="store_true", help="design §3's MoE actor instead of SB3's MLP actor")
    return p.parse_args()


def main():
    args = peer_args()
    th.set_num_threads(args.threads)
    out = updates(args) if args.mode == "updates" else train(args)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
