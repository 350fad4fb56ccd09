"""amv_codegen.envs.randomize: domain randomisation per environment and per reset, reaching the C step."""

from __future__ import annotations

import numpy as np
import pytest

from amv_codegen.contract import layouts
from amv_codegen.envs import ReachVectorEnv
from amv_codegen.envs.randomize import Randomization, randomization_from
from amv_codegen.sim import run
from amv_codegen.spec.config import ConfigError

pytestmark = pytest.mark.tools("cc")

PAYLOAD = {"payload_mass": [0.1, 0.4], "payload_com": [0.0, 0.0, 0.05]}
DRAG = {"drag": {"coefficients": 0.2}}
WIND_NOISE = {"wind_speed": [2.0, 5.0], "wind_turbulence": [0.5, 1.0], "noise": {"position": [0.0, 0.001]}}


def _fly(env, steps, seed):
    env.reset(seed=seed)
    for _ in range(steps):
        _, _, te, tr, _ = env.step(np.zeros((env.num_envs, 6)))
        assert not (te | tr).any()
    return env.states()


def test_same_seed_same_draws_other_envs_and_seeds_differ_goals_unchanged():
    rz = {**PAYLOAD, **WIND_NOISE, "delay": [0, 5]}

    def draws(seed, randomize=rz):
        env = ReachVectorEnv(4, frame_skip=2, conditions=DRAG, randomize=randomize)
        env.reset(seed=seed)
        return env.randomization_draws, env.goals

    a, ga = draws(1)
    b, gb = draws(1)
    c, _ = draws(2)
    _, g_plain = draws(1, None)
    for k in ("payload_mass", "payload_com", "wind", "wind_turbulence", "delay"):
        assert np.array_equal(a[k], b[k]), k
        assert not np.array_equal(a[k], c[k]), k
    assert np.array_equal(a["noise"]["position"], b["noise"]["position"])
    assert len(set(a["payload_mass"])) == 4 and len(set(map(tuple, a["wind"]))) == 4  # each environment its own
    assert np.all((0.1 <= a["payload_mass"]) & (a["payload_mass"] <= 0.4))
    assert np.all(np.abs(a["payload_com"][:, :2]) == 0.0) and np.all(np.abs(a["payload_com"][:, 2]) <= 0.05)
    assert np.allclose(np.linalg.norm(a["wind"], axis=1) >= 2.0, True) and np.all(a["wind"][:, 2] == 0.0)
    assert set(a["delay"]) <= set(range(6))
    assert np.array_equal(ga, gb) and np.array_equal(ga, g_plain)  # the randomisation has its own stream


def test_a_drawn_payload_is_the_one_the_c_step_flies_and_a_heavier_one_flies_differently():
    fs, steps = 4, 15
    env = ReachVectorEnv(3, frame_skip=fs, randomize=PAYLOAD)
    chi, _ = _fly(env, steps, seed=3)
    draws, k = env.randomization_draws, steps * fs
    for i in range(3):
        m = env.episode_model(i)
        assert m.payload[0] == draws["payload_mass"][i] and np.array_equal(m.payload[1:], draws["payload_com"][i])
        res = run(model=m, target=env.goals[i], duration=(k + 3) * env.control_period)
        np.testing.assert_array_equal(chi[i], res.chi[k])
    nominal = ReachVectorEnv(3, frame_skip=fs)
    chi0, _ = _fly(nominal, steps, seed=3)
    assert np.array_equal(env.goals, nominal.goals)
    assert np.all(np.abs(chi - chi0).max(axis=1) > 1e-4)  # same goals, heavier vehicles: other states


def test_drawn_wind_turbulence_and_noise_reach_the_c_step():
    fs, steps = 4, 15
    env = ReachVectorEnv(3, frame_skip=fs, max_episode_steps=50, conditions=DRAG, randomize=WIND_NOISE)
    chi, _ = _fly(env, steps, seed=4)
    k = steps * fs
    calm = ReachVectorEnv(3, frame_skip=fs, max_episode_steps=50, conditions=DRAG)
    chi_calm, _ = _fly(calm, steps, seed=4)
    for i in range(3):
        cond = env.episode_conditions(i)
        assert cond.wind.kind == "dryden" and cond.wind.velocity == tuple(env.randomization_draws["wind"][i])
        res = run(target=env.goals[i], conditions=cond, duration=(k + 3) * env.control_period)
        np.testing.assert_array_equal(chi[i], res.chi[k])
        assert np.abs(chi[i] - chi_calm[i]).max() > 1e-5


def test_a_drawn_delay_reaches_the_c_step():
    fs, steps = 4, 9  # the paper's joint loop diverges about 60 periods after a 1-period delay starts
    env = ReachVectorEnv(2, frame_skip=fs, randomize={"delay": [1, 1]})
    chi, _ = _fly(env, steps, seed=0)
    k = steps * fs
    for i in range(2):
        assert env.episode_conditions(i).sensing.delay == 1
        res = run(target=env.goals[i], conditions={"sensing": {"delay": 1}}, duration=(k + 3) * env.control_period)
        np.testing.assert_array_equal(chi[i], res.chi[k])


def test_inertial_parameters_of_a_parametric_model_are_spread_per_body_and_flown(parametric_model):
    fs, steps, s = 4, 10, 0.2
    env = ReachVectorEnv(2, model=parametric_model, frame_skip=fs, randomize={"inertial_spread": s})
    chi, _ = _fly(env, steps, seed=6)
    p0 = np.asarray(parametric_model.inertial)
    drawn = env.randomization_draws["inertial"]
    ratio = drawn / np.where(p0 == 0.0, 1.0, p0)
    assert np.all(np.abs(ratio[:, p0 != 0.0] - 1.0) <= s) and np.all(drawn[:, p0 == 0.0] == 0.0)
    tensor = np.flatnonzero(p0[1:7]) + 1
    assert tensor.size >= 3 and np.allclose(ratio[:, tensor], ratio[:, tensor[:1]])  # the base's tensor as a whole
    assert not np.allclose(drawn[0], drawn[1])
    k = steps * fs
    for i in range(2):
        res = run(model=env.episode_model(i), target=env.goals[i], duration=(k + 3) * env.control_period)
        np.testing.assert_array_equal(chi[i], res.chi[k])


def test_every_reset_draws_a_new_episode():
    env = ReachVectorEnv(2, frame_skip=2, max_episode_steps=2, randomize=PAYLOAD)
    env.reset(seed=8)
    first = env.randomization_draws["payload_mass"]
    for _ in range(3):  # two steps to truncation, then the autoreset step
        env.step(np.zeros((2, 6)))
    second = env.randomization_draws["payload_mass"]
    assert not np.any(first == second)
    assert env.episode_model(0).payload[0] == second[0]


def test_a_partial_reset_restarts_only_the_masked_environments():
    env = ReachVectorEnv(3, frame_skip=2, randomize=PAYLOAD)
    env.reset(seed=2)
    for _ in range(3):
        env.step(np.zeros((3, 6)))
    chi_before, _ = env.states()
    mass = env.randomization_draws["payload_mass"]
    obs, _ = env.reset(options={"reset_mask": np.array([False, True, False])})
    chi_after, dchi_after = env.states()
    assert np.array_equal(chi_after[[0, 2]], chi_before[[0, 2]])
    assert np.array_equal(chi_after[1], env.chi_nominal) and not dchi_after[1].any()
    after = env.randomization_draws["payload_mass"]
    assert after[0] == mass[0] and after[2] == mass[2] and after[1] != mass[1]
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": [True, False, True]})


def test_a_partial_reset_observes_the_other_environments_as_their_last_step_left_them():
    env = ReachVectorEnv(3, frame_skip=2)
    env.reset(seed=2)
    for _ in range(3):
        last, *_ = env.step(np.full((3, 6), 0.5))
    obs, _ = env.reset(options={"reset_mask": np.array([False, True, False])})
    assert np.array_equal(obs[[0, 2]], last[[0, 2]])  # a_prev included: the action they were last given
    assert np.all(obs[[0, 2], -6:] == 0.5) and not obs[1, -6:].any()


def test_undrawn_conditions_are_prepared_once_and_shared_by_every_environment():
    # 1024 environments of 5,000 periods of Dryden wind: drawn per environment this would pass 2 GiB
    dryden = {"kind": "dryden", "velocity": [3.0, 1.0, 0.0], "intensity": [1.0, 0.8, 0.5], "seed": 3}
    env = ReachVectorEnv(1024, max_episode_steps=1000, frame_skip=5,
                         conditions={**DRAG, "wind": dryden, "sensing": {"delay": 2}})
    dr, wind = env.randomizer, layouts.CONDITIONS_ARRAYS.index("wind")
    ring = layouts.CONDITIONS_ARRAYS.index("history")
    ptrs = np.array([p or 0 for p in dr.array_ptrs], dtype=np.uint64).reshape(1024, dr._n_arr)
    assert ptrs[0, wind] and (ptrs[:, wind] == ptrs[0, wind]).all()  # the wind's arrays: one set for all
    assert len(set(ptrs[:, ring])) == 1024 and len({dr.scalar_ptrs[i] for i in range(1024)}) == 1024  # own ring


@pytest.mark.parametrize("field, value, match", [
    ("payload_mass", [-0.1, 0.2], "randomize.payload_mass"),
    ("payload_mass", [0.3, 0.2], "randomize.payload_mass"),
    ("payload_com", [0.0, 2.0, 0.0], "randomize.payload_com"),
    ("inertial_spread", 0.9, "randomize.inertial_spread"),
    ("wind_speed", [0.0, 80.0], "randomize.wind_speed"),
    ("delay", [0, 1.5], "randomize.delay"),
    ("noise", {"altitude": [0, 1]}, "randomize.noise.altitude"),
    ("noise", {"position": [0.0, float("nan")]}, "randomize.noise.position"),
    ("mass", [0, 1], "randomize.mass"),
])
def test_a_range_out_of_its_physical_bounds_is_refused_naming_the_field(field, value, match):
    with pytest.raises(ConfigError, match=match) as exc:
        randomization_from({field: value})
    assert str(exc.value).count("\n") == 0


def test_randomisations_the_model_cannot_fly_are_refused_at_construction():
    with pytest.raises(ConfigError, match="wind acts through the drag"):
        ReachVectorEnv(1, randomize={"wind_speed": [1.0, 2.0]})
    with pytest.raises(ConfigError, match="parametric-inertia"):
        ReachVectorEnv(1, randomize=Randomization(inertial_spread=0.1))
    with pytest.raises(ConfigError, match="vehicle's own mass"):
        ReachVectorEnv(1, randomize={"payload_mass": [0.0, 100.0]})
    with pytest.raises(ConfigError, match="wind_speed with low > 0"):
        Randomization(wind_speed=(0.0, 2.0), wind_turbulence=(0.5, 1.0))


ROTORS = {"model": "pelican_2dof_quadx", "actuation": "rotors"}


def test_a_drawn_motor_time_constant_is_the_one_the_c_step_flies_and_a_slower_motor_flies_differently():
    fs, steps = 4, 15
    env = ReachVectorEnv(3, frame_skip=fs, randomize={"motor_time_constant": [0.01, 0.1]}, **ROTORS)
    chi, _ = _fly(env, steps, seed=5)
    tau, k = env.randomization_draws["motor_time_constant"], steps * fs
    assert len(set(tau)) == 3 and np.all((0.01 <= tau) & (tau <= 0.1))
    for i in range(3):
        cond = env.episode_conditions(i)
        assert cond.motor.time_constant == tau[i]
        res = run(target=env.goals[i], conditions=cond, duration=(k + 3) * env.control_period, **ROTORS)
        np.testing.assert_array_equal(chi[i], res.chi[k])
    nominal = ReachVectorEnv(3, frame_skip=fs, **ROTORS)  # the model file's 0.02 s motors
    chi0, _ = _fly(nominal, steps, seed=5)
    assert np.array_equal(env.goals, nominal.goals)
    assert np.all(np.abs(chi - chi0).max(axis=1) > 1e-5)  # same goals, other motors: other states
    model_tau = ReachVectorEnv(3, frame_skip=fs, randomize={"motor_time_constant": [0.02, 0.02]}, **ROTORS)
    chi_m, _ = _fly(model_tau, steps, seed=5)
    np.testing.assert_array_equal(chi_m, chi0)  # the model's own time constant drawn: the nominal flight


def test_a_slower_motor_lags_its_command_more_in_sim_run():
    kw = dict(duration=0.3, **ROTORS)
    fast = run(conditions={"motor": {"time_constant": 0.005}}, **kw)
    slow = run(conditions={"motor": {"time_constant": 0.1}}, **kw)
    nominal, python = run(**kw), run(conditions={"motor": {"time_constant": 0.1}}, backend="python", **kw)
    lag = lambda r: np.abs(r.rotor_thrust - r.rotor_thrust_cmd).max()  # noqa: E731
    assert lag(slow) > 5 * lag(fast) > 0.0
    assert np.abs(slow.chi - nominal.chi).max() > 1e-4
    np.testing.assert_allclose(python.chi, slow.chi, rtol=0, atol=1e-12)  # the Python plant flies it too
    np.testing.assert_array_equal(run(conditions={"motor": {"time_constant": 0.02}}, **kw).chi, nominal.chi)


def test_the_motor_time_constant_is_refused_on_the_ideal_plant():
    with pytest.raises(ConfigError, match="randomize.motor_time_constant.*actuation='rotors'") as exc:
        ReachVectorEnv(1, randomize={"motor_time_constant": [0.01, 0.05]})
    assert str(exc.value).count("\n") == 0
    with pytest.raises(ConfigError, match="motor.time_constant.*rotor actuation"):
        run(duration=0.1, conditions={"motor": {"time_constant": 0.05}})


@pytest.mark.parametrize("value", [[-0.01, 0.05], [0.05, 0.01], [0.0, 2.0], [0.0, float("inf")], "fast"])
def test_a_motor_time_constant_out_of_its_range_is_refused(value):
    with pytest.raises(ConfigError, match="randomize.motor_time_constant") as exc:
        randomization_from({"motor_time_constant": value})
    assert str(exc.value).count("\n") == 0
    with pytest.raises(ConfigError, match="motor.time_constant"):
        run(duration=0.1, conditions={"motor": {"time_constant": -0.01}}, **ROTORS)
