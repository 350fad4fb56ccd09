"""amv_codegen.envs.sb3: the Stable-Baselines3 VecEnv adapter (the rl-train extra; run with -m rl_train)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = [pytest.mark.rl_train, pytest.mark.tools("cc")]


def test_importing_the_environments_does_not_import_stable_baselines3():
    code = "import sys, amv_codegen.envs; print('stable_baselines3' in sys.modules, 'torch' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert res.stdout.split() == ["False", "False"]


def test_the_adapter_passes_sb3s_vecenv_checks_and_a_ppo_update():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_checker import check_env
    from stable_baselines3.common.vec_env import VecEnv

    from amv_codegen.envs import ReachEnv
    from amv_codegen.envs.sb3 import ReachVecEnv

    check_env(ReachEnv(frame_skip=5), warn=False)  # SB3's own checker on the single environment
    venv = ReachVecEnv(num_envs=4, frame_skip=5, max_episode_steps=3)
    assert isinstance(venv, VecEnv) and venv.num_envs == 4
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (4, 25) and venv.observation_space.contains(obs[0])
    # SB3's autoreset: the step that ends an episode returns the next one's first observation
    for _ in range(2):
        obs, r, done, infos = venv.step(np.zeros((4, 6)))
        assert not done.any()
    obs, r, done, infos = venv.step(np.zeros((4, 6)))
    assert done.all() and all(i["TimeLimit.truncated"] for i in infos)
    last = np.array([i["terminal_observation"] for i in infos])
    assert not np.allclose(last, obs)
    assert np.array_equal(obs[:, -6:], np.zeros((4, 6)))  # a first observation: no previous action
    # the next step flies every environment (no step lost to the next-step autoreset)
    obs2, r2, done2, _ = venv.step(np.zeros((4, 6)))
    assert np.all(r2 < 0.0) and not done2.any()
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    assert model.num_timesteps >= 64


def test_seeding_the_adapter_gives_identical_rollouts():
    from amv_codegen.envs.sb3 import ReachVecEnv

    acts = np.random.default_rng(5).uniform(-1, 1, (8, 3, 6))

    def roll(seed):
        venv = ReachVecEnv(num_envs=3, frame_skip=4, max_episode_steps=3)
        venv.seed(seed)
        seq = [venv.reset()]
        seq += [venv.step(a)[0] for a in acts]
        return np.array(seq)

    assert np.array_equal(roll(1), roll(1)) and not np.allclose(roll(1), roll(2))


def test_the_adapter_renders_every_environment():
    from amv_codegen.envs.sb3 import ReachVecEnv

    venv = ReachVecEnv(num_envs=2, render_mode="rgb_array", render_size=(160, 120))
    assert venv.render_mode == "rgb_array"
    venv.reset()
    images = venv.get_images()
    assert len(images) == 2 and all(im.shape == (120, 160, 3) and im.dtype == np.uint8 for im in images)
    assert venv.render(mode="rgb_array").dtype == np.uint8  # SB3 tiles them
