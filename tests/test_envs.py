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
from amv_codegen.envs.reach import action_names
from amv_codegen.laws.allocation import allocate
from amv_codegen.sim import run
from amv_codegen.sim.plants import plant_for
from amv_codegen.spec.integrators import get_integrator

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
        ReachVectorEnv(1, action_mode="residual_thrust")


def test_the_thrust_mode_needs_the_rotor_plant():
    with pytest.raises(ValueError, match="rotor plant"):
        ReachVectorEnv(1, action_mode="thrust")  # pelican_2dof: the ideal plant


# the modes on their plants: (model, actuation, action_mode, action size)
_MODES = [("pelican_2dof", "ideal", "reference", 6), ("pelican_2dof", "ideal", "wrench", 6),
          ("pelican_2dof_quadx", "rotors", "wrench", 6), ("pelican_2dof_quadx", "rotors", "thrust", 6)]


@pytest.mark.parametrize("model, actuation, mode, size", _MODES)
def test_each_mode_has_its_spaces_and_passes_the_env_checker(model, actuation, mode, size):
    env = gymnasium.make(REACH_ID, model=model, actuation=actuation, action_mode=mode, frame_skip=5)
    check_env(env.unwrapped, skip_render_check=True)
    vec = ReachVectorEnv(3, model=model, actuation=actuation, action_mode=mode)
    assert vec.single_action_space.shape == (size,) and vec.action_space.shape == (3, size)
    assert np.all(vec.single_action_space.low == -1.0) and np.all(vec.single_action_space.high == 1.0)
    assert vec.observation_space.shape == (3, 19 + size)
    assert vec.observation_names[-size:] == [f"a_prev_{a}" for a in action_names(mode, 2, 4)]
    obs, _ = vec.reset(seed=0)
    assert vec.observation_space.contains(obs)
    obs, *_ = vec.step(np.full((3, size), 0.5))
    assert vec.observation_space.contains(obs) and np.array_equal(obs[:, -size:], np.full((3, size), 0.5))


def test_the_wrench_mode_maps_the_unit_box_onto_the_command_ranges():
    env = ReachVectorEnv(3, action_mode="wrench", max_moment=0.5, max_joint_torque=2.0)
    m_g = env.command_high[0] / 2.0  # the default thrust range is [0, 2 m g]
    np.testing.assert_allclose(env.command_low, [0.0, -0.5, -0.5, -0.5, -2.0, -2.0])
    np.testing.assert_allclose(env.command_high, [2 * m_g, 0.5, 0.5, 0.5, 2.0, 2.0])
    env.reset(seed=0)
    env.step(np.array([[-1.0] * 6, [0.0] * 6, [3.0] * 6]))  # the last is clipped to 1
    c = env.commands
    np.testing.assert_allclose(c[0], env.command_low)
    np.testing.assert_allclose(c[1], [m_g, 0, 0, 0, 0, 0])  # a zero action: hover thrust, no moment
    np.testing.assert_allclose(c[2], env.command_high)


def _fly_plant(model, actuation, chi0, commands, periods):
    """The Python reference plant (sim.plants) flying ``commands`` held for ``periods`` control periods."""
    from amv_codegen.sim.runspec import build_run_spec

    spec = build_run_spec(model=model, actuation=actuation)
    plant = plant_for(actuation, spec.model, n_periods=periods + 1)
    step = get_integrator(spec.scenario.integrator).step
    chi, dchi = np.array(chi0, dtype=float), np.zeros_like(chi0, dtype=float)
    for k in range(periods):
        plant.command(k, commands)
        accel, dchi = plant.period(k, chi, dchi, commands)
        for _ in range(spec.scenario.control_every):
            chi, dchi = plant.unpack(*step(accel, plant.pack(chi, dchi), h=spec.scenario.dt))
    return chi, dchi, spec.model


@pytest.mark.parametrize("model, actuation", [("pelican_2dof", "ideal"), ("pelican_2dof_quadx", "rotors")])
def test_a_wrench_mode_step_equals_the_python_plant_flying_the_same_commands(model, actuation):
    steps, fs = 5, 4
    env = ReachVectorEnv(2, model=model, actuation=actuation, action_mode="wrench", frame_skip=fs)
    env.reset(seed=0)
    action = np.array([[0.1, 0.2, -0.1, 0.05, 0.3, -0.2], [0.0] * 6])
    for _ in range(steps):
        obs, *_ = env.step(action)
    chi, dchi = env.states()
    for i in range(2):
        chi_p, dchi_p, m = _fly_plant(model, actuation, env.chi_nominal, env.commands[i], steps * fs)
        np.testing.assert_allclose(chi[i], chi_p, rtol=0, atol=1e-11)
        np.testing.assert_allclose(dchi[i], dchi_p, rtol=0, atol=1e-10)
        pe, _ = m.ee_pose(chi[i])
        np.testing.assert_allclose(obs[i, :3], env.goals[i, :3] - pe, rtol=0, atol=1e-12)
    assert not np.allclose(chi[0], chi[1])  # the commands moved the vehicle


def test_the_thrust_mode_flies_the_rotor_plant_as_the_wrench_mode_does_with_the_allocated_thrusts():
    wrench = ReachVectorEnv(1, model="pelican_2dof_quadx", actuation="rotors", action_mode="wrench", frame_skip=3)
    thrust = ReachVectorEnv(1, model="pelican_2dof_quadx", actuation="rotors", action_mode="thrust", frame_skip=3)
    wrench.reset(seed=1)
    thrust.reset(seed=1)
    a_w = np.array([[0.05, 0.1, -0.1, 0.02, 0.2, -0.1]])
    for _ in range(10):
        wrench.step(a_w)
        c = wrench.commands[0]
        f = allocate(wrench.loop.model.rotors, c[:4]).thrust  # the rotor plant's allocation (laws/allocation.py)
        a_t = (np.concatenate([f, c[4:]]) - 0.5 * (thrust.command_low + thrust.command_high)) \
            / (0.5 * (thrust.command_high - thrust.command_low))
        thrust.step(a_t[None])
        np.testing.assert_allclose(thrust.states()[0], wrench.states()[0], rtol=0, atol=1e-12)
    # a thrust above the limit is clipped to it: a full action is every rotor at thrust_max
    thrust.step(np.full((1, 6), 1.0))
    np.testing.assert_allclose(thrust.commands[0, :4], [r.thrust_max for r in thrust.loop._generated_rotors])


def test_a_zero_reference_correction_flies_the_paper_run_bit_for_bit():
    steps, fs = 20, 5
    env = ReachVectorEnv(1, model="pelican_2dof_quadx", actuation="rotors", frame_skip=fs, goal_range=0.0)
    env.reset(seed=0)
    for _ in range(steps):
        obs, *_ = env.step(np.zeros((1, 6)))
    k = steps * fs
    res = run(model="pelican_2dof_quadx", actuation="rotors", duration=(k + 3) * env.control_period)
    chi, dchi = env.states()
    assert np.array_equal(chi[0], res.chi[k]) and np.array_equal(dchi[0], res.dchi[k])
    assert np.array_equal(obs[0, :3], env.goals[0, :3] - res.ee_pos[k])


@pytest.mark.parametrize("mode", ["reference", "wrench"])
def test_frame_skip_k_is_k_steps_of_one_period_with_the_action_held(mode):
    a = np.random.default_rng(5).uniform(-0.3, 0.3, (2, 6))
    one = ReachVectorEnv(2, frame_skip=1, action_mode=mode)
    four = ReachVectorEnv(2, frame_skip=4, action_mode=mode)
    one.reset(seed=3)
    four.reset(seed=3)
    for _ in range(4):
        o1, *_ = one.step(a)
    o4, *_ = four.step(a)
    assert np.array_equal(one.states()[0], four.states()[0]) and np.array_equal(o1, o4)


@pytest.mark.parametrize("model, actuation, mode", [("pelican_2dof", "ideal", "reference"),
                                                    ("pelican_2dof_quadx", "rotors", "thrust")])
def test_the_thread_count_changes_no_bit_of_the_rollouts(model, actuation, mode):
    # 70 environments: chunks of 16 over the threads, the last one partial; short episodes, so that
    # autoresets happen inside chunks
    acts = np.random.default_rng(4).uniform(-1, 1, (12, 70, 6))
    out = []
    for threads in (1, 2, 3):
        env = ReachVectorEnv(70, model=model, actuation=actuation, action_mode=mode, frame_skip=5, threads=threads,
                             init_range=0.02, max_episode_steps=4)
        seq = [env.reset(seed=9)[0]]
        for a in acts:
            obs, r, te, tr, _ = env.step(a)
            seq += [obs, r[:, None], te[:, None], tr[:, None]]
        out.append(np.hstack(seq))
        env.close()
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])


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


def _env_driver(env, actions, restart) -> str:
    """A C driver of ``amv_env_step`` (runtime/csrc/env.c, included) on ``env``'s buffers after its reset:
    ``actions`` (steps, N, size) on a pool of 2 threads, the environments of ``restart`` autoreset at the
    first step; it prints the observations, rewards and sim rows after the last step."""
    from amv_codegen.contract import layouts, names
    from amv_codegen.runtime.compiled import CSRC

    def arr(name, a, ctype="double"):
        a = np.ascontiguousarray(a).ravel()
        body = ", ".join(repr(float(v)) if np.isfinite(v) else ("HUGE_VAL" if v > 0 else "-HUGE_VAL") for v in a)
        return f"static {ctype} {name}[{max(1, a.size)}] = {{{body or '0'}}};\n"

    N, ad = env.num_envs, env._prev_action.shape[1]
    stops = {name: code for name, code, _ in layouts.STOP_REASONS}
    return "".join([
        f'#include "{(CSRC / "env.c").as_posix()}"\n#include <stdio.h>\n',
        f'#include "{names.c_prefix(env.model.name)}rollout.h"\n',
        arr("params", env._params[0]), arr("config", env._config), arr("target", env._target), arr("sim", env._sim),
        arr("goal", env._goal), arr("sc", env._sc), arr("offset", env._offset), arr("scale", env._scale),
        arr("actions", actions), arr("restart0", restart.astype(float)),
        f"""
int main(void)
{{
    enum {{ N = {N}, AD = {ad}, OD = {env._obs.shape[1]}, STEPS = {len(actions)}, NSIM = {env._sim.shape[1]} }};
    static double action[N * AD], command[N * AD], ee[N * 6], obs[N * OD], reward[N];
    static unsigned char restart[N], terminated[N], truncated[N];
    static long steps[N];
    static int status[N];
    static amv_env_pool pool;
    amv_env_job j;
    int s, i, k;
    j.step = (void*){names.c_prefix(env.model.name)}env_step_packed;
    j.n = N; j.params = params; j.n_params = (long)(sizeof params / sizeof *params); j.params_stride = 0;
    j.config = config; j.target = target; j.target_stride = {env._target.shape[1]}; j.x_ed_offset = {layouts.target_layout().offsets["x_ed"]};
    j.sim = sim; j.sim_stride = NSIM; j.scalars = 0; j.arrays = 0; j.arrays_stride = 0;
    j.nq = {env.nq}; j.n_joints = {env.n_joints}; j.frame_skip = {env.frame_skip}; j.open_kind = {env._job.open_kind};
    j.action_dim = AD; j.action = action; j.command = command; j.ee = ee; j.sc = sc; j.nsc = {env._sc.shape[1]};
    j.offset = offset; j.scale = scale; j.goal = goal; j.restart = restart; j.obs = obs; j.obs_dim = OD;
    j.reward = reward; j.terminated = terminated; j.truncated = truncated; j.steps = steps;
    j.max_episode_steps = {env.max_episode_steps}; j.status = status;
    j.stop_paused = {stops["paused"]}; j.stop_done = {stops["done"]}; j.stop_bad_argument = {stops["bad_argument"]};
    j.w_pos = {env.w_pos!r}; j.w_att = {env.w_att!r}; j.w_rate = {env.w_rate!r}; j.crash_penalty = {env.crash_penalty!r};
    j.cos_max_tilt = {env.cos_max_tilt!r}; j.max_distance = {env.max_distance!r}; j.threads = 2;
    if (amv_env_pool_start(&pool, 2) != 2) return 10;
    j.pool = &pool;
    for (s = 0; s < STEPS; ++s) {{
        for (i = 0; i < N; ++i) restart[i] = (unsigned char)(s == 0 && restart0[i] != 0.0);
        j.action_in = actions + (long)s * N * AD;
        if (amv_env_step(&j)) return 20;
    }}
    amv_env_pool_stop(&pool);
    for (i = 0; i < N; ++i) {{
        for (k = 0; k < OD; ++k) printf("%.17g ", obs[i * OD + k]);
        printf("%.17g", reward[i]);
        for (k = 0; k < NSIM; ++k) printf(" %.17g", sim[i * NSIM + k]);
        printf("\\n");
    }}
    return 0;
}}
"""])


@pytest.mark.tools("gcc")
@pytest.mark.parametrize("model, actuation, mode", [("pelican_2dof", "ideal", "reference"),
                                                    ("pelican_2dof_quadx", "rotors", "thrust")])
def test_the_env_step_is_clean_under_asan_and_ubsan_and_steps_as_the_runtime(model, actuation, mode, tmp_path):
    from amv_codegen.runtime.compiled import CSRC
    from amv_codegen.runtime.loop import loop_sources

    env = ReachVectorEnv(20, model=model, actuation=actuation, action_mode=mode, frame_skip=3, threads=2,
                         init_range=0.02, max_episode_steps=10**6)
    env.reset(seed=1)
    actions = np.random.default_rng(2).uniform(-1.2, 1.2, (6, 20, env.single_action_space.shape[0]))
    restart = np.zeros(20, dtype=bool)
    restart[[3, 17]] = True
    driver = tmp_path / "driver.c"
    driver.write_text(_env_driver(env, actions, restart))
    exe = tmp_path / "driver"
    subprocess.run(["gcc", "-std=c99", "-D_DEFAULT_SOURCE", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
                    "-fno-omit-frame-pointer", "-g", "-O1", "-ffp-contract=off", f"-I{env.loop.model.directory}",
                    str(driver), *map(str, loop_sources(env.loop.model)), "-lm", "-lpthread", "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300,
                          env={"ASAN_OPTIONS": "detect_leaks=1", "UBSAN_OPTIONS": "print_stacktrace=1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "runtime error" not in proc.stderr and "ERROR: AddressSanitizer" not in proc.stderr
    out = np.array([[float(x) for x in line.split()] for line in proc.stdout.splitlines()])
    # the runtime (the usual -O3 build) from the same buffers: the same observations, rewards and states
    env._autoreset[:] = restart
    for a in actions:
        obs, r, *_ = env.step(a)
    od = obs.shape[1]
    np.testing.assert_allclose(out[:, :od], obs, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out[:, od], r, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out[:, od + 1:], env._sim, rtol=0, atol=1e-10)
    assert np.array_equal(obs[[3, 17], -actions.shape[2]:], np.clip(actions[-1][[3, 17]], -1, 1))


def test_the_integrator_argument_flies_the_plant_with_it():
    def fly(integrator):
        env = ReachVectorEnv(1, model="pelican_2dof_quadx", actuation="rotors", action_mode="thrust",
                             frame_skip=20, integrator=integrator)
        env.reset(seed=0)
        for _ in range(5):
            env.step(np.full((1, 6), 0.2))
        return env.states()[0][0], env.spec_run.scenario.integrator

    (rk4, name_rk4), (euler, name_euler) = fly(None), fly("semi_implicit_euler")
    assert (name_rk4, name_euler) == ("rk4", "semi_implicit_euler")
    assert 0.0 < np.max(np.abs(rk4[:6] - euler[:6])) < 1e-3  # the base: a different integration of the same flight
