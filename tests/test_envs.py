"""amv_codegen.envs: the Gymnasium reach environment stepped in C (docs/rl.md)."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from amv_codegen.envs import REACH_ID, ReachVectorEnv, observation_names
from amv_codegen.sim import run

pytestmark = pytest.mark.tools("cc")


def _rollout(env, actions_of_step, steps):
    obs, _ = env.reset(seed=7)
    out = [obs]
    for t in range(steps):
        obs, r, te, tr, _ = env.step(actions_of_step(t))
        out += [obs, r, te, tr]
    return out


def test_single_env_passes_the_gymnasium_env_checker():
    env = gymnasium.make(REACH_ID, frame_skip=5)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (21 + 2 * 2,) and env.observation_space.contains(obs)


def test_make_vec_builds_the_c_vector_env_with_batched_spaces():
    env = gymnasium.make_vec(REACH_ID, num_envs=3, frame_skip=2)
    assert isinstance(env, ReachVectorEnv)
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert env.action_space.shape == (3, 6) and env.observation_space.shape == (3, 25)
    assert len(env.observation_names) == 25 == len(observation_names(2))
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    obs, r, te, tr, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert r.shape == te.shape == tr.shape == (3,) and te.dtype == tr.dtype == bool


def test_same_seed_gives_identical_rollouts_and_other_seeds_differ():
    rng = np.random.default_rng(3)
    acts = rng.uniform(-1, 1, (20, 4, 6))

    def roll(seed):
        env = ReachVectorEnv(4, frame_skip=3, init_range=0.05)
        obs, _ = env.reset(seed=seed)
        seq = [obs]
        for a in acts:
            seq.append(env.step(a)[0])
        return np.array(seq), env.goals

    a, ga = roll(11)
    b, gb = roll(11)
    c, gc = roll(12)
    assert np.array_equal(a, b) and np.array_equal(ga, gb)
    assert not np.allclose(ga, gc) and not np.allclose(a, c)
    assert not np.allclose(ga[0], ga[1])  # each environment draws its own goal


def test_autoreset_follows_the_next_step_semantics():
    env = ReachVectorEnv(2, frame_skip=2, max_episode_steps=3)
    env.reset(seed=5)
    goals0 = env.goals
    for _ in range(2):
        _, _, te, tr, _ = env.step(np.zeros((2, 6)))
        assert not te.any() and not tr.any()
    _, _, te, tr, _ = env.step(np.ones((2, 6)))
    assert tr.all() and not te.any()
    assert np.array_equal(env.goals, goals0)  # the episode's goal until its autoreset step
    obs, r, te, tr, _ = env.step(np.ones((2, 6)))  # the autoreset step: the next episode's first observation
    assert np.array_equal(r, [0.0, 0.0]) and not te.any() and not tr.any()
    assert not np.allclose(env.goals, goals0)
    chi, dchi = env.states()
    assert np.array_equal(chi, np.tile(env.chi_nominal, (2, 1))) and not dchi.any()  # at rest, not flown
    assert np.array_equal(obs[:, -6:], np.zeros((2, 6)))  # no previous action in a new episode
    for _ in range(2):
        assert not env.step(np.zeros((2, 6)))[3].any()
    assert env.step(np.zeros((2, 6)))[3].all()  # the new episode is truncated after its own 3 steps


@pytest.mark.parametrize("model, actuation", [("pelican_2dof", "ideal"), ("pelican_2dof_quadx", "rotors")])
def test_c_stepped_trajectory_equals_sim_run_with_the_same_references(model, actuation):
    steps, fs = 15, 4
    env = ReachVectorEnv(2, model=model, actuation=actuation, frame_skip=fs)
    env.reset(seed=2)
    action = np.array([[0.0] * 6, [0.5, -1.0, 0.25, 0.1, 0.0, 0.0]])
    for _ in range(steps):
        obs, *_ = env.step(action)
    chi, dchi = env.states()
    k = steps * fs
    for i in range(2):
        x_ed = env.goals[i] + action[i] * env.action_scale
        res = run(model=model, actuation=actuation, target=x_ed, duration=(k + 3) * env.control_period)
        np.testing.assert_allclose(chi[i], res.chi[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(dchi[i], res.dchi[k], rtol=0, atol=1e-12)
        # the observation's EE error is against the episode's goal, at the state reached
        np.testing.assert_allclose(obs[i, :3], env.goals[i, :3] - res.ee_pos[k], rtol=0, atol=1e-12)


def test_a_zero_correction_policy_reaches_the_target_as_the_paper_controller_does():
    # the paper's task (no goal randomisation): its controller alone brings the EE error under 1 cm in ~63 s
    env = ReachVectorEnv(1, frame_skip=1000, max_episode_steps=1000, goal_range=0.0)
    obs, _ = env.reset(seed=0)
    e0 = np.linalg.norm(obs[0, :3])
    for _ in range(70):
        obs, r, te, tr, _ = env.step(np.zeros((1, 6)))
        assert not te[0]
    assert e0 > 0.5 and np.linalg.norm(obs[0, :3]) < 0.01
    assert -0.01 < r[0] < 0.0


def test_a_tilt_above_the_bound_terminates_with_the_crash_penalty():
    env = ReachVectorEnv(2, frame_skip=10, max_tilt=1e-4, crash_penalty=10.0)
    env.reset(seed=0)
    for _ in range(100):
        _, r, te, tr, _ = env.step(np.ones((2, 6)))
        if te.any():
            break
    assert te.all() and np.all(r < -10.0) and not tr.any()


def test_an_unknown_action_mode_is_refused():
    with pytest.raises(ValueError, match="action_mode"):
        ReachVectorEnv(1, action_mode="thrust")


def test_two_threads_step_bit_for_bit_as_one():
    acts = np.random.default_rng(4).uniform(-1, 1, (10, 8, 6))
    out = []
    for threads in (1, 2):
        env = ReachVectorEnv(8, frame_skip=5, threads=threads, init_range=0.02)
        seq = [env.reset(seed=9)[0]]
        seq += [env.step(a)[0] for a in acts]
        out.append(np.array(seq))
    assert np.array_equal(out[0], out[1])


def test_without_gymnasium_the_package_imports_and_an_environment_names_the_extra():
    code = (
        "import sys\n"
        "class Block:\n"
        "    @classmethod\n"
        "    def find_spec(cls, name, path=None, target=None):\n"
        "        if name.partition('.')[0] == 'gymnasium': raise ModuleNotFoundError(name)\n"
        "sys.meta_path.insert(0, Block)\n"
        "import amv_codegen.envs as E\n"
        "try:\n"
        "    E.ReachVectorEnv(2)\n"
        "except ImportError as exc:\n"
        "    print(exc)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert "pip install 'amv-codegen[rl]'" in res.stdout
