"""sacmoe's environments as Gymnasium environments, stepped in Rust.

    import gymnasium, sacmoe
    env = gymnasium.make("sacmoe/Racetrack-Track1-v0", contexts="track1-eval:LMH",
                         observation="state", config={"env.racetrack.v_ref": 10.0})
    vec = sacmoe.make_vec("sacmoe/Racetrack-Track1-v0", num_envs=16)

`contexts` is a context set as `sacmoe train` takes it (a named set such as track1-train or
walker-eval:0.1,1.0, or a layout file); `config` overrides `[env]` keys of a sacmoe config
(`env.racetrack.*`, `env.walker2d.*`, `env.max_episode_steps`; the `env.` may be left out).
`reset(options={"context": k})` starts in context k of the set. Bad names, keys, layouts and
actions raise ValueError with the CLI's message.
"""

import os
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from . import _sacmoe

__all__ = ["SacmoeEnv", "SacmoeVecEnv", "make_vec", "ENVS", "MUJOCO", "SAC", "SACMoE"]

MUJOCO = _sacmoe.MUJOCO

# Gymnasium id -> sacmoe environment name.
ENVS = {
    "sacmoe/Racetrack-Track1-v0": "racetrack-track1",
    "sacmoe/Racetrack-Track2-v0": "racetrack-track2",
    "sacmoe/Bicycle-v0": "bicycle",
    "sacmoe/Bicycle-Mode1-v0": "bicycle-mode1",
    "sacmoe/Bicycle-Mode2-v0": "bicycle-mode2",
    "sacmoe/Pendulum-v0": "pendulum",
    "sacmoe/Walker2d-v0": "walker2d",
}


def _name(env_id_or_name):
    name = ENVS.get(env_id_or_name, env_id_or_name)
    if name == "walker2d" and not MUJOCO:
        raise ValueError(
            "sacmoe/Walker2d-v0 needs MuJoCo, and this sacmoe package was built without it: "
            "reinstall it with scripts/python-package.sh (it builds with MuJoCo 3.17.0)"
        )
    if name == "walker2d" and "SACMOE_WALKER2D_XML" not in os.environ:
        # The model is Gymnasium's Walker2d-v5 (scripts/env.sh sets the same path).
        xml = Path(gym.__file__).parent / "envs" / "mujoco" / "assets" / "walker2d_v5.xml"
        if xml.exists():
            os.environ["SACMOE_WALKER2D_XML"] = str(xml)
    if name not in _sacmoe.env_names():
        raise ValueError(
            f"unknown environment {env_id_or_name!r}; known: {', '.join(sorted(ENVS))}"
        )
    return name


def _boxes(rust):
    obs_low, obs_high, act_low, act_high = rust.spaces()
    return (
        spaces.Box(obs_low, obs_high, dtype=np.float32),
        spaces.Box(act_low, act_high, dtype=np.float32),
    )


def _context(options):
    options = dict(options or {})
    context = options.pop("context", None)
    if options:
        raise ValueError(f"unknown reset options {sorted(options)}; the one option is 'context'")
    if context is not None and (isinstance(context, bool) or not isinstance(context, (int, np.integer))):
        raise TypeError(f"options['context'] must be a context index (int), not {context!r}")
    return None if context is None else int(context)


class SacmoeEnv(gym.Env):
    """One sacmoe environment (see the module's doc). Observations and actions are float32
    boxes with the Rust bounds; actions are in the action space's units."""

    # The racetracks render (rgb_array: the track view `sacmoe render` draws, the car and its
    # trail since the reset); one step is 0.2 s.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, name, contexts=None, observation=None, config=None, render_mode=None, render_width=700):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: the one mode is 'rgb_array'")
        self.name = _name(name)
        self.render_mode = render_mode
        width = render_width if render_mode == "rgb_array" else None
        self._rust = _sacmoe.RustEnv(self.name, contexts, observation, config, width)
        self.observation_space, self.action_space = _boxes(self._rust)
        self.reward_terms = self._rust.reward_terms
        self.n_contexts = self._rust.n_contexts

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._rust.reset(seed, _context(options))

    def step(self, action):
        a = np.asarray(action, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action has shape {a.shape}, the action space {self.action_space.shape}")
        return self._rust.step(np.ascontiguousarray(a))

    def sacmoe_config(self):
        """The environment's config as a sacmoe config file (TOML), for the run folders that
        :class:`sacmoe.SAC` and :class:`sacmoe.SACMoE` save."""
        return self._rust.config_toml()

    def sacmoe_save_state(self):
        """The environment's complete state as a JSON string (an agent's checkpoint holds
        it, so that a resumed training continues exactly)."""
        return self._rust.save_state()

    def sacmoe_load_state(self, state):
        """Restores a state from :meth:`sacmoe_save_state` (call :meth:`reset` first)."""
        self._rust.load_state(state)

    def render(self):
        """With render_mode="rgb_array": the episode so far, `uint8 [height, width, 3]`."""
        if self.render_mode is None:
            return None
        return self._rust.render()


class SacmoeVecEnv(gym.vector.VectorEnv):
    """`num_envs` sacmoe environments stepped in one call into Rust (the GIL released while
    they step). Autoreset is Gymnasium 1.x's next-step mode: the step after an episode's last
    one resets that sub-environment (its action is ignored) and returns the new episode's
    first observation with reward 0 and terminated = truncated = False. With a seed, reset
    gives sub-environment i the seed `seed + i`. Infos are Gymnasium vector infos: `terms`
    (each reward term), `mode`, `context_id`, and at an episode's end `episode` (r, l) and
    `metrics`, each with its `_key` mask."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, name, num_envs, contexts=None, observation=None, config=None, same_step=False):
        self.name = _name(name)
        self._rust = _sacmoe.RustVecEnv(num_envs, self.name, contexts, observation, config, same_step)
        if same_step:
            self.metadata = {**self.metadata, "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _boxes(self._rust)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.reward_terms = self._rust.reward_terms

    def reset(self, *, seed=None, options=None):
        if options:
            raise ValueError("the vector env takes no reset options")
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise TypeError("the vector env takes one int seed (sub-environment i gets seed + i)")
        return self._rust.reset(seed)

    def step(self, actions):
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions have shape {a.shape}, the vector env takes {self.action_space.shape}")
        return self._rust.step(np.ascontiguousarray(a))


def make_vec(env_id, num_envs=1, **kwargs):
    """A :class:`SacmoeVecEnv` of `num_envs` copies of `env_id` (a registered id or a sacmoe
    environment name), with the keyword arguments of `gymnasium.make`'s."""
    return SacmoeVecEnv(env_id, num_envs, **kwargs)


for _id, _env in ENVS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point="sacmoe:SacmoeEnv", kwargs={"name": _env}, disable_env_checker=False)


def __getattr__(name):
    # The agents need torch (their extension links the installed torch's libtorch), the
    # environments do not: `import sacmoe` stays torch-free until SAC or SACMoE is asked for.
    if name in ("SAC", "SACMoE"):
        from . import agents

        return getattr(agents, name)
    raise AttributeError(f"module 'sacmoe' has no attribute {name!r}")
