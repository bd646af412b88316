"""sacmoe.SAC / SACMoE: their run folders are the CLI's, and one process holds one libtorch."""

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

from sacmoe import SAC, SACMoE

ROOT = Path(__file__).resolve().parents[2]
SMALL_MOE = dict(tokens=4, token_dim=16, experts=4, k=2, expert_hidden=32, encoder_hidden=[64])


def sacmoe_bin():
    return os.environ.get("SACMOE_BIN", str(ROOT / "target" / "release" / "sacmoe"))


def test_sacmoe_train_resume_continues_a_saved_model_as_python_does(tmp_path):
    make = lambda: gym.make("sacmoe/Pendulum-v0")  # noqa: E731
    model = SACMoE("MlpPolicy", make(), seed=8, learning_starts=100, moe_kwargs=SMALL_MOE)
    model.learn(300)
    model.save(tmp_path / "cli")
    model.learn(300, reset_num_timesteps=False)
    subprocess.run(
        [sacmoe_bin(), "train", "--resume", str(tmp_path / "cli"), "--steps", "600", "--threads", "1"],
        check=True, capture_output=True,
    )
    cli = SACMoE.load(tmp_path / "cli")
    assert cli.num_timesteps == 600
    obs = np.random.default_rng(0).uniform(-1, 1, (32, 3)).astype(np.float32)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], cli.predict(obs, deterministic=True)[0])
    out = subprocess.run(
        [sacmoe_bin(), "plot", str(tmp_path / "cli"), "--out", str(tmp_path / "curves.png")],
        capture_output=True, text=True,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "curves.png").exists()


def test_sacmoe_analyze_reads_a_racetrack_model_saved_from_python(tmp_path):
    env = gym.make("sacmoe/Racetrack-Track1-v0", observation="state")
    model = SACMoE("MlpPolicy", env, seed=1, learning_starts=100, batch_size=64, moe_kwargs=SMALL_MOE)
    model.learn(200)
    model.save(tmp_path / "m")
    out = subprocess.run(
        [sacmoe_bin(), "analyze", "--run", str(tmp_path / "m"), "--contexts", "track1-eval:LMH", "--episodes", "2",
         "--out", str(tmp_path / "an")],
        capture_output=True, text=True,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "an" / "specialisation.csv").exists()


def test_one_process_holds_one_libtorch():
    code = (
        "import gymnasium as gym, torch\n"
        "from sacmoe import SAC\n"
        "SAC('MlpPolicy', gym.make('Pendulum-v1'), seed=0, learning_starts=10).learn(20)\n"
        "maps = open('/proc/self/maps').read().splitlines()\n"
        "libs = sorted({l.split()[-1] for l in maps if 'libtorch_cpu.so' in l})\n"
        "print(libs)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    libs = eval(out.stdout.strip().splitlines()[-1])
    import torch

    assert libs == [str(Path(torch.__file__).parent / "lib" / "libtorch_cpu.so")], libs


def test_the_cli_says_a_run_on_a_gymnasium_only_environment_belongs_to_python(tmp_path):
    model = SAC("MlpPolicy", gym.make("MountainCarContinuous-v0"), seed=0, learning_starts=10)
    model.learn(30)
    model.save(tmp_path / "m")
    for cmd in (["eval", "--run", str(tmp_path / "m"), "--episodes", "1"],
                ["train", "--resume", str(tmp_path / "m"), "--steps", "60"]):
        out = subprocess.run([sacmoe_bin(), *cmd], capture_output=True, text=True)
        assert out.returncode == 2, out.stderr
        assert "trained from Python on the Gymnasium environment MountainCarContinuous-v0" in out.stderr, out.stderr
        assert 'env=gym.make("MountainCarContinuous-v0")' in out.stderr and "Traceback" not in out.stderr
