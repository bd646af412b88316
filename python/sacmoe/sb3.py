"""stable-baselines3's VecEnv over sacmoe's Rust vector env:

    from stable_baselines3 import SAC
    from sacmoe.sb3 import Sb3VecEnv
    model = SAC("MlpPolicy", Sb3VecEnv("sacmoe/Racetrack-Track1-v0", num_envs=4, observation="state"))

SB3 resets a finished sub-environment in the same step and reports the last observation as
`terminal_observation` in its info, with `TimeLimit.truncated`; this adapter asks the Rust side
for exactly that (same-step autoreset). Needs stable-baselines3 (not a dependency of sacmoe).
"""

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from . import SacmoeVecEnv


class Sb3VecEnv(VecEnv):
    def __init__(self, env_id, num_envs=1, **kwargs):
        self.venv = SacmoeVecEnv(env_id, num_envs, same_step=True, **kwargs)
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions = None

    def reset(self):
        seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        return obs

    def step_async(self, actions):
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = terminated | truncated
        out = [{} for _ in range(self.num_envs)]
        terms = infos.get("terms", {})
        for i in range(self.num_envs):
            out[i]["terms"] = {k: float(v[i]) for k, v in terms.items() if not k.startswith("_")}
            if "mode" in infos:
                out[i]["mode"] = float(infos["mode"][i])
            if dones[i]:
                out[i]["terminal_observation"] = infos["final_obs"][i]
                out[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                out[i]["metrics"] = {
                    k: float(v[i]) for k, v in infos.get("metrics", {}).items() if not k.startswith("_")
                }
        return obs, rewards.astype(np.float32), dones, out

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        raise AttributeError(f"Sb3VecEnv: cannot set {attr_name!r} on the Rust environments")

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        raise AttributeError(f"Sb3VecEnv: the Rust environments have no method {method_name!r} to call")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]
