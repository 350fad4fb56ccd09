"""Closed loop on the bundled benchmark: the paper's scenario (its figures), hover, another
target, gravity compensation, the yaw channel's linearised damping, divergence and the Result API.

The two 120 s runs (paper, paper + gravity compensation) are module fixtures shared by the tests.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import amv_codegen  # noqa: F401
except ImportError:  # the package may not be installed (no editable install)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from amv_codegen.spec.config import ConfigError, ControllerOptions, Gains, JointGains, Limits, Scenario, YawGains
from amv_codegen.laws import HierarchicalController, Target, gamma_from_chi
from amv_codegen.spec.integrators import rk4_step
from amv_codegen.laws.rotations import matrix_to_euler_zyx
from amv_codegen.sim import Result, run

# Issue 3: EE position error norm of an independent implementation (m)
EXPECTED_NORM = {5.0: 0.40, 10.0: 0.048, 20.0: 0.205, 30.0: 0.111, 60.0: 0.013, 120.0: 0.0008}
EE0 = (0.27587, 0.0, 1.8816)  # EE position of the paper's initial state (hover at [0, 0, 2], q = 0)


@pytest.fixture(scope="module")
def paper(model) -> Result:
    return run(model=model)


@pytest.fixture(scope="module")
def paper_gc(model) -> Result:
    return run(model=model, options=ControllerOptions(gravity_compensation=True))


# --------------------------------------------------------------------------- the paper's scenario


def test_paper_runs_to_the_end(paper):
    assert paper.status == "ok" and paper.divergence is None
    assert paper.scenario == Scenario()  # the bundled TOML's [scenario] is the paper's task
    assert paper.gains == Gains()  # and its [gains] the published ones
    assert paper.t.shape == (120001,) and paper.t[-1] == pytest.approx(120.0)


@pytest.mark.parametrize("t_s", sorted(EXPECTED_NORM))
def test_paper_error_norm_matches_independent_implementation(paper, t_s):
    got = float(np.linalg.norm(paper.ee_pos_err[paper.at(t_s)]))
    assert got == pytest.approx(EXPECTED_NORM[t_s], rel=0.08, abs=5e-5)


def test_paper_convergence_thresholds(paper):
    s = paper.summary()
    t_1cm, t_1mm = s["time_below_1cm_s"], s["time_below_1mm_s"]
    assert t_1cm is not None and 60.0 < t_1cm < 66.0  # "under 1 cm from about 63 s"
    assert t_1mm is not None and 95.0 < t_1mm < 102.0  # "under 1 mm from about 99 s"
    nrm = paper.ee_pos_err_norm
    assert nrm[paper.t >= 66.0].max() < 0.01
    assert nrm[paper.t >= 102.0].max() < 0.001


def test_paper_attitude_residual_and_quiet_yaw(paper):
    s = paper.summary()
    assert s["peak_tilt_rad"] == pytest.approx(0.010, rel=0.15)
    assert s["peak_abs_psi_rad"] < 1e-4  # |psi| ~ 1e-5 rad
    yaw_err, pitch_err, roll_err = s["final_ee_euler_err_rad"]
    assert pitch_err == pytest.approx(-2.9e-3, abs=0.15e-3)  # joint PD without gravity compensation
    assert abs(yaw_err) < 1e-4 and abs(roll_err) < 1e-6
    assert s["final_ee_pos_err_norm_m"] == pytest.approx(0.8e-3, abs=0.1e-3)
    assert any("gravity compensation" in note for note in s["notes"])
    assert not paper.dls_active.any() and not paper.saturated.any()


def test_paper_log_consistency(paper, model):
    n, N = model.n_joints, paper.t.size
    shapes = {
        "chi": (N, 6 + n), "dchi": (N, 6 + n), "gamma_r": (N, 4 + n), "thrust": (N,), "body_moment": (N, 3),
        "joint_torque": (N, n), "ee_pos": (N, 3), "ee_euler": (N, 3), "ee_pos_err": (N, 3), "ee_euler_err": (N, 3),
        "dls_active": (N,), "saturated": (N,),
    }
    for name, shape in shapes.items():
        assert getattr(paper, name).shape == shape, name
    assert paper.dls_active.dtype == bool and paper.saturated.dtype == bool
    assert np.allclose(np.diff(paper.t), 1e-3)
    chi0 = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert np.array_equal(paper.chi[0], chi0) and np.array_equal(paper.dchi[0], np.zeros(8))
    assert np.array_equal(paper.gamma_r[0], gamma_from_chi(chi0))  # CLIK starts at gamma(0)
    assert np.allclose(paper.target, [0.77587, 0.5, 1.3816, 0.0, 0.0, 0.0])
    assert np.allclose(paper.ee_pos_err, paper.target[:3] - paper.ee_pos)
    rng = np.random.default_rng(11)
    for k in rng.integers(0, N, size=20):
        p, R = model.ee_pose(paper.chi[k])
        assert np.allclose(paper.ee_pos[k], p) and np.allclose(paper.ee_euler[k], matrix_to_euler_zyx(R))
    assert np.all(np.abs(paper.ee_euler_err) <= math.pi)
    assert paper.thrust[0] == pytest.approx(model.total_mass * model.gravity_accel, rel=0.05)
    s = paper.summary()
    for key in ("final_ee_pos_err_m", "final_ee_euler_err_rad", "time_below_1cm_s", "time_below_1mm_s",
                "peak_tilt_rad", "peak_abs_q", "joint_units", "wall_time_s", "real_time_factor", "notes"):
        assert key in s
    assert s["real_time_factor"] > 0 and len(s["peak_abs_q"]) == n and s["joint_units"] == ["rad"] * n


def test_gravity_compensation_removes_residual(paper, paper_gc):
    assert paper_gc.status == "ok"
    s, s_gc = paper.summary(), paper_gc.summary()
    assert s_gc["final_ee_pos_err_norm_m"] < 0.3e-3 < s["final_ee_pos_err_norm_m"]
    assert abs(s_gc["final_ee_euler_err_rad"][1]) < 1e-6  # the -2.9 mrad pitch residual is gone
    # the sag was along z (shoulder pitch): that component vanishes, x-y keep their slow transient
    assert abs(paper_gc.ee_pos_err[-1, 2]) < 2e-5 < 0.7e-3 < abs(paper.ee_pos_err[-1, 2])
    assert not any("gravity compensation" in note for note in s_gc["notes"])
    assert s_gc["time_below_1mm_s"] < s["time_below_1mm_s"]


# --------------------------------------------------------------------------- other scenarios


@pytest.mark.parametrize("gc", [False, True])
def test_hover_with_zero_error_stays_put(model, gc):
    scn = Scenario(duration=10.0, ee_position_desired=EE0, name="hover")
    r = run(scn, model=model, options=ControllerOptions(gravity_compensation=gc))
    assert r.status == "ok"
    # the arm's centre of mass is ahead of the base's: t = 0 is not an exact equilibrium, the base
    # moves by a couple of millimetres and comes back slowly
    assert np.abs(r.chi[:, :3] - r.chi[0, :3]).max() < 3e-3
    assert r.tilt.max() < 1e-3
    assert np.abs(r.chi[:, 3]).max() < 1e-9  # nothing excites yaw
    assert r.ee_pos_err_norm.max() < 3e-3
    pitch_err = r.ee_euler_err[-1, 1]
    if gc:
        assert abs(pitch_err) < 1e-8 and abs(r.ee_pos_err[-1, 2]) < 1e-6
    else:
        assert pitch_err == pytest.approx(-2.87e-3, rel=0.03)
        assert r.ee_pos_err[-1, 2] == pytest.approx(0.79e-3, rel=0.05)


def test_another_target_converges(model):
    target = (EE0[0] - 0.2, 0.3, EE0[2] + 0.25, 0.0, 0.0, 0.1)  # back, left, up, and an EE roll
    r = run(model=model, duration=45.0, target=target)
    assert r.status == "ok"
    assert np.allclose(r.target, target)
    e0 = r.ee_pos_err_norm[0]
    assert e0 == pytest.approx(math.sqrt(0.2**2 + 0.3**2 + 0.25**2), rel=1e-6)
    assert r.settling_time(0.01) is not None and r.settling_time(0.01) < 42.0
    assert r.ee_pos_err_norm[-1] < 0.01
    assert abs(r.ee_euler_err[-1, 2]) < 1e-4  # roll, through the wrist
    assert r.ee_euler_err[-1, 1] == pytest.approx(-2.87e-3, rel=0.05)  # the same sag residual
    assert r.chi[-1, 7] == pytest.approx(0.1, abs=1e-3)


# --------------------------------------------------------------------------- yaw channel


def _closed_loop_map(model, gains, target, dt=1e-3):
    """One control period as a map of x = [chi, dchi, gamma_r, int_xy, int_z, int_yaw]."""
    ctrl = HierarchicalController(model, gains, dt=dt, limits=Limits())
    nq, ng = model.nq, 4 + model.n_joints

    def f(x):
        chi, dchi = x[:nq], x[nq:2 * nq]
        st = ctrl.reset(chi)
        st.gamma_r = x[2 * nq:2 * nq + ng].copy()
        st.int_xy = x[2 * nq + ng:2 * nq + ng + 2].copy()
        st.int_z, st.int_yaw = x[-2], x[-1]
        c = ctrl.step(chi, dchi, target=target).commands
        chi2, dchi2 = rk4_step(lambda a, b: model.forward_dynamics(a, b, model.input_matrix(a) @ c), (chi, dchi), h=dt)
        return np.concatenate((chi2, dchi2, st.gamma_r, st.int_xy, [st.int_z, st.int_yaw]))

    return f


def _linearised_modes(model, gains, dt=1e-3):
    chi0 = np.zeros(model.nq)
    chi0[2] = 2.0
    p, _ = model.ee_pose(chi0)
    f = _closed_loop_map(model, gains, Target(p, (0.0, 0.0, 0.0)), dt)
    x0 = np.concatenate((chi0, np.zeros(model.nq), gamma_from_chi(chi0), np.zeros(4)))
    n, h = x0.size, 1e-6
    J = np.empty((n, n))
    for i in range(n):
        d = np.zeros(n)
        d[i] = h
        J[:, i] = (f(x0 + d) - f(x0 - d)) / (2.0 * h)
    z, V = np.linalg.eig(J)
    s = np.log(z.astype(complex)) / dt  # continuous-time equivalents
    nq = model.nq
    yaw_weight = (np.abs(V[3]) + np.abs(V[nq + 3])) / np.linalg.norm(V, axis=0)
    return s, yaw_weight


def test_yaw_channel_linearised_damping(model):
    # Finite-difference linearisation of the whole sampled closed loop (30 states) at hover.
    s, w = _linearised_modes(model, Gains())
    assert s.real.max() < 0.0  # every mode decays, the yaw mode too
    k = int(np.argmax(w))
    s_yaw = s[k]
    omega = abs(s_yaw)
    zeta = -s_yaw.real / omega
    # I_zz ddpsi = tau_z = -U_yaw = kp (psi - psi*) + kp kd Omega_z (kp = -3): stiffness -kp, damping -kp kd
    I_zz = model.mass_matrix(np.array([0.0, 0.0, 2.0, 0, 0, 0, 0, 0]))[3, 3]
    assert omega == pytest.approx(math.sqrt(3.0 / I_zz), rel=0.01)
    assert abs(s_yaw.imag) > 0.9  # oscillatory
    assert 0.002 < zeta < 0.008  # positive but tiny damping (~0.005): a yaw step rings for minutes
    assert zeta == pytest.approx(0.03 / (2.0 * math.sqrt(3.0 * I_zz)), rel=0.25)


def test_yaw_sign_matters(model):
    # Flipping the sign of the yaw command (equivalently tau_z = +U_yaw with kp = -3) is unstable.
    s, w = _linearised_modes(model, Gains(yaw=YawGains(kp=3.0)))
    assert s.real.max() > 0.5
    assert s[np.argsort(-w)[:2]].real.max() > 0.5  # and it is the yaw mode that grows


# --------------------------------------------------------------------------- run() API


def test_divergence_is_detected_and_log_kept(model):
    # 2 ms destabilises the sampled wrist loop (CONVENTIONS.md)
    r = run(model=model, duration=2.0, dt=0.002)
    assert r.status == "diverged"
    assert r.divergence is not None and r.divergence.startswith("t = ")
    assert "q2" in r.divergence or "tilt" in r.divergence or "non-finite" in r.divergence
    assert 1 < r.t.size < 1001
    assert np.all(np.isfinite(r.chi)) and np.all(np.isfinite(r.dchi))
    assert r.summary()["status"] == "diverged"


def test_control_every_and_integrators(model, paper):
    r2 = run(Scenario(duration=2.0, dt=0.0005, control_every=2), model=model)
    assert r2.status == "ok" and r2.t.size == 2001 and np.allclose(np.diff(r2.t), 1e-3)
    k = paper.at(2.0)
    assert np.allclose(r2.chi[-1], paper.chi[k], atol=1e-6)
    for name in ("euler", "semi_implicit_euler"):
        r = run(model=model, duration=2.0, integrator=name)
        assert r.status == "ok" and r.scenario.integrator == name
        assert np.allclose(r.chi[-1], paper.chi[k], atol=1e-3)


def test_limits_are_logged(model):
    r = run(model=model, duration=1.0, limits=Limits(thrust=(0.0, 20.0)))
    assert r.saturated.any()
    assert np.all(r.thrust <= 20.0 + 1e-12)
    assert r.summary()["saturated_periods"] == int(r.saturated.sum())


def test_bad_arguments_raise_config_error(model):
    with pytest.raises(ConfigError, match="scenario.duration"):
        run(model=model, duration=-1.0)
    with pytest.raises(ConfigError, match="scenario.integrator.*rk4"):
        run(model=model, integrator="rk45")
    with pytest.raises(ConfigError, match="target"):
        run(model=model, target=[1.0, 2.0])
    with pytest.raises(ConfigError, match="scenario.q0"):
        run(Scenario(q0=(0.0,)), model=model)
    with pytest.raises(ConfigError, match="gains.joint"):
        run(model=model, gains=Gains(joint=JointGains(kp=(1.0, 1.0, 1.0))), duration=0.01)


# --------------------------------------------------------------------------- configuration files


def test_bundled_model_sections_are_the_paper_defaults_with_the_vehicle_default_limits(model):
    from amv_codegen.spec.config import SimConfig, config_from_spec
    from amv_codegen.spec.limits import Limits

    cfg = config_from_spec(model.spec)
    weight = model.spec.total_mass * model.spec.gravity
    assert cfg == SimConfig(limits=Limits(thrust=(0.0, 2.0 * weight), tilt=math.pi / 4))
    assert weight == pytest.approx(2.11 * 9.81)


def test_default_limits_do_not_change_the_paper_scenario(model):
    """On by default, the thrust and tilt limits never bind in the paper's task: its flight is bit for bit the unlimited one."""
    limited = run(model=model, duration=30.0)
    free = run(model=model, duration=30.0, limits={"thrust": False, "tilt": False})
    assert limited.limits.thrust == (0.0, 2.0 * model.spec.total_mass * model.spec.gravity) and free.limits.thrust is None
    assert not limited.saturated.any()
    assert np.array_equal(limited.chi, free.chi) and np.array_equal(limited.thrust, free.thrust)


def test_default_limits_bind_where_the_task_asks_too_much(model):
    """A target 30 m away asks for more tilt than 45 deg: the default limit clips the demand and flags it."""
    far = run(model=model, duration=2.0, target=[30.0, 0.5, 1.3816])
    assert far.saturated.any() and far.status == "ok"
    assert np.all(far.thrust >= 0.0) and np.all(far.thrust <= 2.0 * model.spec.total_mass * model.spec.gravity + 1e-9)


def test_scenario_and_gains_files(tmp_path, model):
    scn = tmp_path / "short_hop.toml"
    scn.write_text(
        "[scenario]\nduration = 0.05\nee_position_desired = [0.3, 0.0, 1.9]\n"
        "[controller]\ngravity_compensation = true\n"
    )
    gains_top = tmp_path / "g1.toml"
    gains_top.write_text("[z]\nkp = 12.0\n[joint]\nkp1 = [40.0, 60.0]\n")
    gains_tab = tmp_path / "g2.toml"
    gains_tab.write_text("[gains.yaw]\nkd = 0.02\n")
    r = run(scn, model=model, gains=gains_top)
    assert r.status == "ok" and r.t.size == 51
    assert r.scenario.name == "short_hop" and r.scenario.duration == 0.05
    assert r.options.gravity_compensation
    assert np.allclose(r.target, [0.3, 0.0, 1.9, 0.0, 0.0, 0.0])
    assert r.gains.z.kp == 12.0 and r.gains.z.kd == 5.0 and r.gains.joint.kp1 == (40.0, 60.0)
    assert r.gains.xy == Gains().xy
    r2 = run(model=model, duration=0.01, gains=gains_tab)
    assert r2.gains.yaw.kd == 0.02 and r2.gains.yaw.kp == -3.0


@pytest.mark.parametrize(
    "text, field, hint",
    [
        ('[scenario]\nintegrator = "rk5"\n', "scenario.integrator", "rk4, euler, semi_implicit_euler"),
        ("[scenario]\ndt = 0.0\n", "scenario.dt", "> 0"),
        ("[scenario]\nduratoin = 1.0\n", "scenario.duratoin", "allowed: duration, dt"),
        ("[gains.xy]\nkpp = 1.0\n", "gains.xy.kpp", "allowed: kp, ki, kd, kdd"),
        ("[gains.xy]\nkp = [1.0]\n", "gains.xy.kp", "list of 2"),
        ("[gains.clik]\nk = [1, 1, 1, 1, 1, -1]\n", "gains.clik.k[5]", "> 0"),
        ("[limits]\nthrust = [30.0, 10.0]\n", "limits.thrust", "min < max"),
        ("[controller]\ngravity_compensation = 1\n", "controller.gravity_compensation", "true or false"),
        ("[simulation]\nx = 1\n", "simulation", "allowed: scenario, gains, limits, controller"),
        ("[scenario\n", "<toml>", "not valid TOML"),
    ],
)
def test_bad_files_name_file_field_and_value(tmp_path, model, text, field, hint):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        run(path, model=model)
    err = info.value
    assert err.path == str(path) and err.field == field
    assert str(path) in str(err) and field in str(err) and hint in str(err)


def test_bad_gains_file(tmp_path, model):
    path = tmp_path / "g.toml"
    path.write_text("[z]\nkp = 'ten'\n")
    with pytest.raises(ConfigError, match=r"g\.toml: field 'gains\.z\.kp' = 'ten': expected a number"):
        run(model=model, gains=path)


def test_controller_factory_flies_a_given_controller_and_needs_the_python_loop():
    from amv_codegen import sim

    made = []

    def factory(model, gains, *, dt, limits, options):
        c = HierarchicalController(model, gains, dt=dt, limits=limits, options=options)
        made.append(c)
        return c

    a = sim.run(duration=0.2, backend="python", controller_factory=factory)
    b = sim.run(duration=0.2, backend="python")
    assert len(made) == 1
    assert np.array_equal(a.chi, b.chi)
    with pytest.raises(ConfigError, match="backend"):
        sim.run(duration=0.2, controller_factory=factory)


def test_paper_run_is_ok_and_converged(paper):
    s = paper.summary()
    assert s["status"] == "ok" and s["converged"] is True and paper.converged()
    assert s["convergence_tolerance"] == {"position_m": 0.01, "attitude_rad": pytest.approx(math.radians(1.0)),
                                          "window": 0.1}


def test_wrong_yaw_gain_sign_is_numerically_ok_but_not_converged(model):
    """yaw kp = +3 (the paper's is -3): the run stays finite, the yaw error does not decay; the outcome says so."""
    res = run(model=model, gains=Gains(yaw=YawGains(kp=3.0)))
    s = res.summary()
    assert s["status"] == "ok"
    assert s["converged"] is False
    assert abs(s["final_ee_euler_err_rad"][0]) > math.radians(1.0)
    assert any("did not converge" in note for note in s["notes"])


def test_a_diverged_run_is_not_converged(model):
    res = run(model=model, dt=0.01, integrator="rk4", duration=30.0)
    assert res.status == "diverged" and not res.converged()


def test_gains_as_a_mapping_are_merged_over_the_defaults(model):
    r = run(model=model, gains={"z": {"kp": 12.0}}, duration=0.05)
    assert r.gains.z.kp == 12.0 and r.gains.z.kd == Gains().z.kd and r.gains.xy == Gains().xy
    with pytest.raises(ConfigError, match=r"<arguments>: field 'gains.z.kq'"):
        run(model=model, gains={"z": {"kq": 1.0}}, duration=0.05)


def test_limits_false_turns_a_default_limit_off_and_true_is_refused(tmp_path, model):
    from amv_codegen.spec.config import config_from_spec, load_config

    base = config_from_spec(model.spec)
    f = tmp_path / "no_tilt_limit.toml"
    f.write_text("[limits]\ntilt = false\nbody_moment = 2.0\n")
    cfg = load_config(f, base=base)
    assert cfg.limits.tilt is None and cfg.limits.body_moment == 2.0 and cfg.limits.thrust == base.limits.thrust
    f.write_text("[limits]\nthrust = true\n")
    with pytest.raises(ConfigError, match=r"no_tilt_limit\.toml.*limits\.thrust"):
        load_config(f, base=base)


@pytest.mark.parametrize("name", ["pelican_2dof", "pelican_2dof_quadx", "borinot"])
def test_every_bundled_model_file_is_also_a_scenario_file(name):
    """Its vehicle sections ([[rotor]], [actuator], urdf = ..., ...) are ignored, its simulator sections read."""
    from amv_codegen.spec.config import load_config

    path = Path(__file__).resolve().parents[1] / "src" / "amv_codegen" / "models" / f"{name}.toml"
    cfg = load_config(path)
    assert cfg.scenario.duration > 0 and cfg.source == str(path)
