"""The Python package against Gymnasium's and stable-baselines3's checkers, against the Rust
environments themselves (a trajectory recorded through `sacmoe serve-env`), the vector env
against single environments, SB3 training, and bad input."""

import json
import os
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sacmoe

ROOT = Path(__file__).resolve().parents[2]
IDS = [i for i in sacmoe.ENVS if sacmoe.MUJOCO or i != "sacmoe/Walker2d-v0"]


def sacmoe_bin():
    return os.environ.get("SACMOE_BIN", str(ROOT / "target" / "release" / "sacmoe"))


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    assert env.observation_space.dtype == np.float32 and env.action_space.dtype == np.float32


def test_walker2d_needs_mujoco_or_says_how():
    if sacmoe.MUJOCO:
        env = gym.make("sacmoe/Walker2d-v0", contexts="walker-eval:0.1,1.0")
        obs, info = env.reset(seed=1)
        assert obs.shape == (17,) and info["mode"] in (0.1, 1.0)
    else:
        with pytest.raises(ValueError, match="built without it"):
            gym.make("sacmoe/Walker2d-v0")


def rust_trajectory(name, sets, seed, actions):
    """The observations, rewards and flags of `actions` from `sacmoe serve-env` (the Rust
    environment behind the CLI), after a reset with `seed`."""
    args = [sacmoe_bin(), "serve-env", "--env", name]
    for s in sets:
        args += ["--set", s]
    lines = [json.dumps({"cmd": "reset", "seed": seed})]
    lines += [json.dumps({"cmd": "step", "action": [float(x) for x in a]}) for a in actions]
    out = subprocess.run(args, input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    replies = [json.loads(line) for line in out.stdout.splitlines()]
    # Steps after the episode's end are refused (step after done): keep those up to it.
    for k, r in enumerate(replies):
        assert "error" not in r, r
        if r.get("terminated") or r.get("truncated"):
            return replies[: k + 1]
    return replies


@pytest.mark.parametrize(
    "env_id,name,kwargs,sets",
    [
        ("sacmoe/Racetrack-Track1-v0", "racetrack-track1", {}, []),
        (
            "sacmoe/Racetrack-Track2-v0",
            "racetrack-track2",
            {"contexts": "track2-eval:LMH", "observation": "state", "config": {"racetrack.v_ref": 12.5}},
            ['env.racetrack.contexts="track2-eval:LMH"', 'env.racetrack.observation="state"', "env.racetrack.v_ref=12.5"],
        ),
        ("sacmoe/Bicycle-v0", "bicycle", {}, []),
        ("sacmoe/Pendulum-v0", "pendulum", {}, []),
    ],
)
def test_python_steps_are_bit_identical_to_the_rust_environment(env_id, name, kwargs, sets):
    env = gym.make(env_id, **kwargs).unwrapped
    rng = np.random.default_rng(5)
    actions = [rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32) for _ in range(120)]
    replies = rust_trajectory(name, sets, 11, actions)
    obs, _ = env.reset(seed=11)
    assert np.array_equal(obs, np.asarray(replies[0]["obs"], dtype=np.float32))
    assert len(replies) > 5
    for a, r in zip(actions, replies[1:]):
        obs, reward, terminated, truncated, info = env.step(a)
        assert np.array_equal(obs, np.asarray(r["obs"], dtype=np.float32))
        assert reward == r["reward"] and terminated == r["terminated"] and truncated == r["truncated"]
        assert info["terms"] == r["info"]["terms"] and info["mode"] == r["info"]["mode"]
        if terminated or truncated:
            # JSON has no NaN: serve-env writes a lap time without a lap as null.
            rust = {k: (np.nan if v is None else v) for k, v in r["info"]["episode"]["metrics"].items()}
            assert rust.keys() == info["metrics"].keys()
            assert all(np.array_equal(v, rust[k], equal_nan=True) for k, v in info["metrics"].items())
            break


@pytest.mark.parametrize("same_step", [False, True])
def test_the_vector_env_equals_single_envs_stepped_in_turn(same_step):
    n, kwargs = 3, {"contexts": "track1-train", "observation": "state"}
    vec = sacmoe.make_vec("sacmoe/Racetrack-Track1-v0", num_envs=n, same_step=same_step, **kwargs)
    singles = [gym.make("sacmoe/Racetrack-Track1-v0", **kwargs).unwrapped for _ in range(n)]
    obs, _ = vec.reset(seed=20)
    expect = np.stack([e.reset(seed=20 + i)[0] for i, e in enumerate(singles)])
    assert np.array_equal(obs, expect)
    rng = np.random.default_rng(0)
    pending = [False] * n  # next-step mode: a single env whose episode ended resets next step
    ends = 0
    for _ in range(400):
        actions = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
        obs, rewards, terminated, truncated, infos = vec.step(actions)
        for i, e in enumerate(singles):
            if pending[i]:
                pending[i] = False
                o, _ = e.reset()
                assert np.array_equal(obs[i], o) and rewards[i] == 0.0
                assert not terminated[i] and not truncated[i]
                continue
            o, r, te, tr, info = e.step(actions[i])
            assert rewards[i] == r and terminated[i] == te and truncated[i] == tr
            assert infos["terms"]["progress"][i] == info["terms"]["progress"]
            if te or tr:
                ends += 1
                assert infos["_episode"][i] and infos["metrics"]["laps"][i] == info["metrics"]["laps"]
                if same_step:
                    assert np.array_equal(infos["final_obs"][i], o) and infos["_final_obs"][i]
                    o, _ = e.reset()
                else:
                    pending[i] = True
            assert np.array_equal(obs[i], o)
    assert ends > 0, "the test must cover autoreset"


def test_sb3_sac_trains_on_the_racetrack_and_on_the_vector_env():
    import torch
    from stable_baselines3 import SAC

    from sacmoe.sb3 import Sb3VecEnv

    env = gym.make("sacmoe/Racetrack-Track1-v0", contexts="track1-train", observation="state")
    torch.set_num_threads(1)
    model = SAC("MlpPolicy", env, learning_starts=200, batch_size=64, policy_kwargs={"net_arch": [64, 64]}, seed=0)
    model.learn(2000)
    assert model.num_timesteps == 2000 and len(model.ep_info_buffer) > 0
    vec = Sb3VecEnv("sacmoe/Racetrack-Track1-v0", num_envs=4, observation="state")
    model = SAC("MlpPolicy", vec, learning_starts=100, batch_size=64, policy_kwargs={"net_arch": [32]}, seed=0)
    model.learn(800)
    assert model.num_timesteps == 800
    obs = vec.reset()
    assert obs.shape == (4, 14)


def test_bad_input_raises_with_a_clear_message(tmp_path):
    with pytest.raises(ValueError, match="unknown environment 'racetrak'"):
        sacmoe.SacmoeEnv("racetrak")
    with pytest.raises(ValueError, match="v_rf"):
        gym.make("sacmoe/Racetrack-Track1-v0", config={"racetrack.v_rf": 10.0})
    bad = tmp_path / "layout.toml"
    bad.write_text('track = "track1"\n[[region]]\nstart = "x"\n')
    with pytest.raises(ValueError, match="layout.toml"):
        gym.make("sacmoe/Racetrack-Track1-v0", contexts=str(bad))
    with pytest.raises(ValueError, match="no friction contexts"):
        gym.make("sacmoe/Pendulum-v0", contexts="track1-train")
    env = gym.make("sacmoe/Racetrack-Track1-v0", contexts="track1-train").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="NaN or infinity in the action"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="out of range"):
        env.reset(seed=0, options={"context": 99})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"contxt": 1})
    with pytest.raises(TypeError, match="bool, int, float, str or list"):
        gym.make("sacmoe/Racetrack-Track1-v0", config={"racetrack.v_ref": object()})
    vec = sacmoe.make_vec("sacmoe/Racetrack-Track1-v0", num_envs=2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions have shape"):
        vec.step(np.zeros((3, 2), dtype=np.float32))


def test_the_python_guide_example_runs_as_printed():
    import torch

    torch.set_num_threads(1)
    text = (ROOT / "docs" / "python.md").read_text()
    start = text.index("```python") + len("```python")
    code = text[start : text.index("```", start)]
    exec(compile(code, "docs/python.md", "exec"), {})


def test_rgb_array_renders_the_track_the_car_and_its_trail(tmp_path):
    env = gym.make("sacmoe/Racetrack-Track1-v0", contexts="track1-eval:LMH", render_mode="rgb_array")
    env.reset(seed=3)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[1] == 700 and first.shape[2] == 3
    for _ in range(10):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        if terminated or truncated:
            break
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(first, later), "the car moved"
    # Red car and trail on the road; friction colours (blue for low) from the context.
    red = (later[..., 0] > 200) & (later[..., 1] < 60) & (later[..., 2] < 60)
    assert red.sum() > 20
    check_env(env.unwrapped)
    with pytest.raises(ValueError, match="cannot be rendered"):
        gym.make("sacmoe/Pendulum-v0", render_mode="rgb_array")
    with pytest.raises(ValueError, match="the one mode is 'rgb_array'"):
        sacmoe.SacmoeEnv("racetrack-track1", render_mode="human")
    plain = gym.make("sacmoe/Racetrack-Track1-v0")
    plain.reset(seed=0)
    assert plain.render() is None
