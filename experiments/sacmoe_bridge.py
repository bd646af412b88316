"""A Gymnasium environment stepped by `sacmoe serve-env` in a subprocess (one JSON line per
request and reply): the thin bridge through which stable-baselines3 trains on exactly our
environments until the PyO3 package exists.

    env = SacmoeEnv("racetrack-track1", sets=['env.racetrack.observation="state"'])
    obs, info = env.reset(seed=0)
    env.eval_reset(seed=0, episode=3)   # episode 3 of `sacmoe eval --seed 0 --contexts ...`

The binary is ./sacmoe's release build (run `./sacmoe --help` once to build it).
"""

import json
import os
import subprocess

import gymnasium as gym
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BINARY = os.environ.get("SACMOE_BIN", os.path.join(ROOT, "target", "release", "sacmoe"))


class SacmoeEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, name, sets=(), eval_contexts=None, binary=BINARY):
        args = [binary, "serve-env", "--env", name]
        for s in sets:
            args += ["--set", s]
        if eval_contexts:
            args += ["--eval-contexts", eval_contexts]
        self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        sp = self._call({"cmd": "spaces"})

        def bound(values, inf):  # JSON has no infinity: serde_json writes null
            return np.array([inf if v is None else v for v in values], dtype=np.float32)

        self.observation_space = gym.spaces.Box(
            bound(sp["obs_low"], -np.inf), bound(sp["obs_high"], np.inf), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(bound(sp["act_low"], -np.inf), bound(sp["act_high"], np.inf), dtype=np.float32)
        self.reward_terms = sp["reward_terms"]

    def _call(self, req):
        self._proc.stdin.write(json.dumps(req) + "\n")
        reply = json.loads(self._proc.stdout.readline())
        if "error" in reply:
            raise RuntimeError(f"sacmoe serve-env: {reply['error']}")
        return reply

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        r = self._call({"cmd": "reset", "seed": seed})
        return np.array(r["obs"], dtype=np.float32), r["info"]

    def eval_reset(self, seed, episode):
        r = self._call({"cmd": "eval_reset", "seed": seed, "episode": episode})
        return np.array(r["obs"], dtype=np.float32), r["info"]

    def step(self, action):
        r = self._call({"cmd": "step", "action": [float(a) for a in np.asarray(action).ravel()]})
        return np.array(r["obs"], dtype=np.float32), r["reward"], r["terminated"], r["truncated"], r["info"]

    def close(self):
        if self._proc.poll() is None:
            try:
                self._proc.stdin.write(json.dumps({"cmd": "close"}) + "\n")
                self._proc.stdin.flush()
            except BrokenPipeError:
                pass
            self._proc.wait(timeout=10)
