"""Real conditions (docs/conditions.md): wind and drag, sensing, faults, in both loops.

The closed forms: the steady tilt in a constant wind with quadratic drag and under a constant
world force, the Dryden spectra's variances and autocorrelations, the sensing statistics and the
exact delay, the lock's zero joint rate.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from amv_codegen import sim
from amv_codegen.sim.conditions import (base_rotation, dryden_gusts, dryden_scales, external_wrench,
                                        prepare, wind_series)
from amv_codegen.spec.conditions import Conditions, Sensing, Wind, conditions_from_dict
from amv_codegen.spec.config import ConfigError, load_config

pytestmark = pytest.mark.tools("cc")

EVERYTHING = {
    "wind": {"kind": "dryden", "velocity": [3.0, 1.0, 0.0], "intensity": [1.0, 0.8, 0.5], "altitude": 10.0, "seed": 3},
    "drag": {"coefficients": [0.1, 0.1, 0.2]},
    "sensing": {"position": 0.001, "attitude": 0.001, "velocity": 0.01, "angular_rate": 0.01, "seed": 5,
                "quantum": {"position": 1e-4}},
    "fault": [{"kind": "impulse", "t": 0.5, "impulse": [0.5, 0.0, 0.0]},
              {"kind": "force", "t": 1.0, "duration": 0.3, "force": [0.0, 1.0, 0.0], "moment": [0.0, 0.0, 0.1]},
              {"kind": "joint_lock", "t": 1.2, "joint": 2},
              {"kind": "joint_torque_limit", "t": 0.2, "joint": 1, "limit": 0.5}],
}


def _mass_gravity(model):
    return model.spec.total_mass, model.spec.gravity


def test_default_conditions_fly_the_ideal_loop_bit_for_bit(model):
    a = sim.run(model=model, duration=0.5)
    b = sim.run(model=model, duration=0.5, conditions=Conditions())
    for name in ("chi", "dchi", "thrust", "body_moment", "joint_torque", "chi_measured"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.chi_measured, a.chi) and np.array_equal(a.dchi_measured, a.dchi)


@pytest.mark.parametrize("backend", ["c", "python"])
def test_conditions_that_are_all_zero_fly_bit_for_bit_as_none(model, backend):
    """Zero drag, zero noise, no delay and no fault change nothing, whatever the wind (it acts only
    through the drag): the run takes the ideal loop's path, not the conditions kernel."""
    a = sim.run(model=model, duration=0.5, backend=backend)
    zero = {"wind": {"kind": "constant", "velocity": [0.0, -5.0, 0.0]}, "drag": {"coefficients": 0.0},
            "sensing": {"position": 0.0, "seed": 3}}
    with pytest.warns(UserWarning, match="no effect without"):
        b = sim.run(model=model, duration=0.5, backend=backend, conditions=zero)
    for name in ("chi", "dchi", "thrust", "body_moment", "joint_torque", "chi_measured"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    # the same conditions with drag are a different flight
    windy = dict(zero, drag={"coefficients": 0.2})
    c = sim.run(model=model, duration=0.5, backend=backend, conditions=windy)
    assert np.abs(c.chi - a.chi).max() > 1e-6


def test_conditions_path_with_nothing_binding_matches_the_ideal_loop(model):
    """Still air through the conditions path (zero wind, a torque limit nothing reaches): the same run to 1e-9."""
    a = sim.run(model=model, duration=1.0)
    cond = {"wind": {"kind": "constant", "velocity": 0.0},
            "fault": [{"kind": "joint_torque_limit", "t": 0.0, "joint": 1, "limit": 1e6}]}
    b = sim.run(model=model, duration=1.0, conditions=cond)
    assert np.abs(a.chi - b.chi).max() < 1e-9
    assert np.abs(a.dchi - b.dchi).max() < 1e-9


def test_c_and_python_loops_agree_under_every_condition(model):
    c = sim.run(model=model, duration=2.0, conditions=EVERYTHING)
    p = sim.run(model=model, duration=2.0, conditions=EVERYTHING, backend="python")
    assert c.status == p.status == "ok"
    for name in ("chi", "dchi", "chi_measured", "dchi_measured", "thrust", "body_moment", "joint_torque"):
        assert np.abs(getattr(c, name) - getattr(p, name)).max() < 1e-9, name
    # a run split into calls (progress) reads the same rows of the arrays and the delay ring
    s = sim.run(model=model, duration=2.0, conditions=EVERYTHING, progress=lambda f: None)
    assert np.array_equal(s.chi, c.chi)
    # and it is a different flight from the ideal one
    ideal = sim.run(model=model, duration=2.0)
    assert np.abs(ideal.chi - c.chi).max() > 1e-3


def test_external_wrench_is_the_generalized_force_of_a_force_at_b(model):
    """Virtual work: a world force F through B's origin (p_b = chi[0:3]) is u = [F; 0; 0]; a world
    moment M is u = [0; T^T M; 0] (omega_b = T dphi_b).  fd_external with the body-frame wrench equals
    forward_dynamics with that u."""
    rng = np.random.default_rng(7)
    n = model.n_joints
    for _ in range(20):
        chi = np.concatenate((rng.normal(size=3), rng.uniform(-0.8, 0.8, size=3), rng.uniform(-1, 1, size=n)))
        dchi = rng.normal(size=6 + n)
        c = np.concatenate(([rng.uniform(5, 30)], rng.normal(size=3 + n)))
        F, M = rng.normal(size=3), rng.normal(size=3)
        psi, th = chi[3], chi[4]
        # omega = T dphi for ZYX [psi, theta, phi] (docs/conventions.md eq. 6)
        T = np.array([[0.0, -math.sin(psi), math.cos(psi) * math.cos(th)],
                      [0.0, math.cos(psi), math.sin(psi) * math.cos(th)],
                      [1.0, 0.0, -math.sin(th)]])
        u = model.input_matrix(chi) @ c
        u[:3] += F
        u[3:6] += T.T @ M
        w = external_wrench(chi, dchi, np.zeros(3), np.zeros(3), np.concatenate((F, M)))
        np.testing.assert_allclose(model.fd_external(chi, dchi, c, w), model.forward_dynamics(chi, dchi, u),
                                   rtol=1e-9, atol=1e-9)


def test_an_end_effector_wrench_does_the_virtual_work_of_a_force_at_e_and_a_moment_on_e(model):
    """ee_wrench_loads: for any velocity, the power of the base wrench and the joint torques equals
    F . v_e + M . omega_e, with v_e and omega_e of E by finite differences of its pose (p_e, R_e)."""
    from amv_codegen.sim.conditions import body_rates, ee_wrench_loads

    rng = np.random.default_rng(11)
    n = model.n_joints
    h = 1e-6
    for _ in range(10):
        chi = np.concatenate((rng.normal(size=3), rng.uniform(-0.8, 0.8, size=3), rng.uniform(-1, 1, size=n)))
        dchi = rng.normal(size=6 + n)
        F, M = rng.normal(size=3), rng.normal(size=3)
        w, tau = ee_wrench_loads(model, chi, np.concatenate((F, M)))
        p1, R1 = model.clik_kinematics(chi + h * dchi)[:2]
        p0, R0 = model.clik_kinematics(chi - h * dchi)[:2]
        v_e = (np.asarray(p1) - np.asarray(p0)) / (2 * h)
        S = (np.asarray(R1) - np.asarray(R0)) / (2 * h) @ model.clik_kinematics(chi)[1].T  # skew(omega_e), world
        om_e = np.array([S[2, 1], S[0, 2], S[1, 0]])
        R = base_rotation(chi)
        power_b = w[:3] @ (R.T @ dchi[:3]) + w[3:] @ body_rates(chi, dchi) + tau @ dchi[6:]
        assert abs(power_b - (F @ v_e + M @ om_e)) < 1e-6 * (1.0 + abs(power_b))
        assert tau.shape == (n,) and (n == 0 or np.abs(tau).max() > 1e-6)


def test_c_and_python_loops_agree_under_end_effector_forces_and_impulses(model):
    cond = {"fault": [{"kind": "force", "at": "end_effector", "t": 0.2, "duration": 0.5, "force": [1.0, -2.0, 3.0],
                       "moment": [0.05, 0.0, -0.1]},
                      {"kind": "impulse", "at": "end_effector", "t": 0.9, "impulse": [0.2, 0.1, 0.0],
                       "angular_impulse": [0.0, 0.01, 0.0]},
                      {"kind": "force", "t": 0.4, "duration": 0.2, "force": [0.0, 0.5, 0.0]}]}
    c = sim.run(model=model, duration=1.5, conditions=cond)
    p = sim.run(model=model, duration=1.5, conditions=cond, backend="python")
    assert c.status == p.status == "ok"
    for name in ("chi", "dchi", "thrust", "body_moment", "joint_torque"):
        assert np.abs(getattr(c, name) - getattr(p, name)).max() < 1e-9, name
    at_base = {"fault": [dict(f, at="base") for f in cond["fault"]]}
    b = sim.run(model=model, duration=1.5, conditions=at_base)
    assert np.abs(b.chi[:, 6:] - c.chi[:, 6:]).max() > 1e-4  # at E the arm feels it, at B it does not the same way


def test_a_steady_downward_end_effector_force_balances_as_the_thrust_says(model):
    """A constant world force -f e_z at E: at rest the thrust carries (m_total g + f) / (cos theta cos phi)."""
    m, g = _mass_gravity(model)
    f = 2.0
    res = sim.run(model=model, duration=60.0,
                  conditions={"fault": [{"kind": "force", "at": "end_effector", "force": [0.0, 0.0, -f]}]})
    assert res.status == "ok"
    chi, rate = _steady(res)
    assert rate < 1e-3
    thrust = float(np.mean(res.thrust[-200:]))
    assert abs(thrust * math.cos(chi[4]) * math.cos(chi[5]) - (m * g + f)) < 1e-3 * (m * g)


def test_a_point_other_than_the_base_is_refused_for_other_kinds_and_unknown_points_are_named():
    with pytest.raises(ConfigError, match=r"fault\[0\]\.at"):
        conditions_from_dict({"fault": [{"kind": "joint_lock", "at": "end_effector", "joint": 1}]})
    with pytest.raises(ConfigError, match=r"fault\[0\]\.at.*base, end_effector"):
        conditions_from_dict({"fault": [{"kind": "force", "at": "tip"}]})


def _steady(res, seconds=1.0):
    k = int(round(seconds / res.scenario.control_period))
    return res.chi[-k:].mean(axis=0), np.abs(res.dchi[-k:]).max()


def test_isotropic_drag_is_along_the_air_relative_velocity_at_any_attitude(model):
    """RotorPy's law D = -|v| C v: with C = c I the world force R_b D(R_b^T v_rel) is -c |v_rel| v_rel for
    any attitude (the per-axis law -c_i |v_i| v_i was not: 2.5 mrad off the wind's plane at 5 m/s)."""
    rng = np.random.default_rng(3)
    c = 0.2
    for _ in range(50):
        chi = np.concatenate((rng.normal(size=3), rng.uniform(-1.0, 1.0, size=3), np.zeros(model.n_joints)))
        dchi = np.concatenate((rng.normal(size=3), np.zeros(3 + model.n_joints)))
        wind = rng.normal(scale=5.0, size=3)
        R = base_rotation(chi)
        w = external_wrench(chi, dchi, wind, np.full(3, c), None)
        v = dchi[:3] - wind
        np.testing.assert_allclose(R @ w[:3], -c * np.linalg.norm(v) * v, rtol=1e-13, atol=1e-13)
        assert np.array_equal(w[3:], np.zeros(3))


@pytest.mark.parametrize("speed", [3.0, 5.0])
def test_steady_tilt_in_constant_wind_is_atan_of_drag_over_weight_in_every_direction(model, speed):
    """At rest in a constant horizontal wind w the air-relative velocity is -w, the drag c |w| w (world,
    isotropic C = c I, at B), so the thrust axis z_B is parallel to m g e_z - c |w| w: it lies in the
    wind's vertical plane and tan(tilt) = c |w|^2 / (m_total g), whatever the attitude's yaw
    (docs/conditions.md).  The wind along the arm (x) gives no yaw moment about the centre of mass and
    settles to the plane within 1e-6 rad in 300 s; across the arm the drag at B turns the vehicle through
    the yaw integral's 1000 s mode (docs/conventions.md), which still leaves up to ~1e-4 rad after 300 s
    (the per-axis law's error in the plane is 2.5e-3 rad and in the tilt 2.6 %)."""
    m, g = _mass_gravity(model)
    c = 0.2
    want = math.atan(c * speed * speed / (m * g))
    for heading, plane_tol in ((0.0, 1e-6), (math.pi, 1e-6), (-math.pi / 2, 5e-5), (math.pi / 4, 5e-4)):
        d = np.array([math.cos(heading), math.sin(heading), 0.0])
        res = sim.run(model=model, duration=300.0,
                      conditions={"wind": {"kind": "constant", "velocity": (speed * d).tolist()}, "drag": {"coefficients": c}})
        assert res.status == "ok"
        z = base_rotation(res.chi[-1])[:, 2]
        assert abs(math.acos(z[2]) / want - 1.0) < 0.005, (heading, math.acos(z[2]), want)
        assert abs(math.asin(float(z @ np.cross([0.0, 0.0, 1.0], d)))) < plane_tol, heading
        assert float(z @ d) < 0.0  # leaning into the wind


def test_c_and_python_fly_the_same_drag_in_a_wind_across_the_arm(model):
    """The new law in both loops: a -y wind of 5 m/s, anisotropic C, 3 s."""
    cond = {"wind": {"kind": "constant", "velocity": [0.0, -5.0, 0.0]}, "drag": {"coefficients": [0.2, 0.15, 0.3]}}
    c = sim.run(model=model, duration=3.0, conditions=cond)
    p = sim.run(model=model, duration=3.0, conditions=cond, backend="python")
    assert c.status == p.status == "ok"
    for name in ("chi", "dchi", "thrust", "body_moment"):
        assert np.abs(getattr(c, name) - getattr(p, name)).max() < 1e-9, name
    assert np.abs(c.chi[-1, 5]) > 0.05  # it does lean


def test_steady_tilt_under_a_constant_world_force_is_atan_f_over_mg(model):
    """A world force F e_y on the base: at rest the thrust axis z_B is parallel to m g e_z - F, so the
    tilt arccos(cos(theta) cos(phi)) is atan(F / (m g)) whatever the yaw (the force at B turns the
    vehicle slowly through the yaw integral's 1000 s mode, docs/conventions.md)."""
    m, g = _mass_gravity(model)
    F = 2.0
    res = sim.run(model=model, duration=150.0,
                  conditions={"fault": [{"kind": "force", "t": 1.0, "force": [0.0, F, 0.0]}]})
    chi, rate = _steady(res)
    assert rate < 5e-3
    R = base_rotation(chi)
    np.testing.assert_allclose(R[:, 2], np.array([0.0, -F, m * g]) / math.hypot(F, m * g), atol=2e-5)
    assert abs(math.acos(math.cos(chi[4]) * math.cos(chi[5])) - math.atan(F / (m * g))) < 2e-5


def _acf(x, lag):
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / (x.size - lag) / x.var())


def test_dryden_gusts_have_the_spectra_variance_and_correlation():
    """MIL-F-8785C: longitudinal R_u = sigma_u^2 exp(-V tau / L_u) (correlation time L_u / V),
    lateral and vertical R = sigma^2 (1 - r / 2) exp(-r), r = V tau / L.  4e5 samples 0.25 s apart
    (1e5 s, ~8600 correlation times of u): the sample variance's standard error is about 1.5 %
    for u, less for v and w; the tolerances are about 4 standard errors."""
    V, h = 20.0, 20.0
    wind = Wind(kind="dryden", airspeed=V, intensity=(1.5, 1.0, 0.7), altitude=h, seed=1)
    T, N = 0.25, 400_000
    g = dryden_gusts(wind, N, T)
    L = dryden_scales(h)
    assert L[2] == pytest.approx(h) and L[0] == pytest.approx(h / 0.3048 / (0.177 + 0.000823 * h / 0.3048) ** 1.2 * 0.3048)
    for ax, tol_var, tol_acf in ((0, 0.06, 0.04), (1, 0.03, 0.02), (2, 0.03, 0.02)):
        sigma = wind.intensity[ax]
        assert abs(g[:, ax].var() / sigma**2 - 1.0) < tol_var, ax
        assert abs(g[:, ax].mean()) < 4 * sigma * math.sqrt(2 * L[ax] / V / (N * T)), ax
        tau = L[ax] / V
        for r in (0.5, 1.0, 2.0):
            lag = max(1, round(r * tau / T))
            rr = lag * T / tau
            want = math.exp(-rr) if ax == 0 else (1.0 - rr / 2.0) * math.exp(-rr)
            assert abs(_acf(g[:, ax], lag) - want) < tol_acf, (ax, r)
    # seeded: the same seed reproduces bit for bit, another differs
    assert np.array_equal(dryden_gusts(wind, 1000, T), g[:1000])
    other = dryden_gusts(Wind(kind="dryden", airspeed=V, intensity=(1.5, 1.0, 0.7), altitude=h, seed=2), 1000, T)
    assert not np.allclose(other, g[:1000])


@pytest.mark.parametrize("mean", [0.0, 0.05, 0.3, 0.52, 1.0, 2.0, 5.0, 10.0, 20.0])
def test_dryden_gusts_at_any_mean_wind_keep_the_stationary_covariance(mean):
    """Mean winds 0..20 m/s at a 1 ms period (a slow wind made the innovation covariance P - Ad P Ad^T
    cancel to a non-positive matrix below about 0.52 m/s).  The exact innovation covariance keeps the
    stationary one, P = Ad P Ad^T + Ld Ld^T, and the gusts are finite; a zero mean without an
    airspeed is refused in one line (frozen turbulence needs the air to move past the vehicle)."""
    from amv_codegen.sim.conditions import _second_order_filter

    T = 0.001
    if mean == 0.0:
        with pytest.raises(ConfigError) as exc:
            Wind(kind="dryden", velocity=(0.0, 0.0, 0.0), intensity=(1.0, 1.0, 1.0))
        assert exc.value.field == "wind.airspeed"
        return
    wind = Wind(kind="dryden", velocity=(mean * 0.6, mean * 0.8, 0.0), intensity=(1.0, 0.8, 0.5), altitude=10.0, seed=2)
    g = wind_series(wind, np.arange(20_000) * T)
    assert np.all(np.isfinite(g))
    for L in dryden_scales(wind.altitude)[1:]:
        Ad, Ld, P, C = _second_order_filter(L / mean, T)
        np.testing.assert_allclose(Ad @ P @ Ad.T + Ld @ Ld.T, P, rtol=1e-12, atol=1e-12 * np.abs(P).max())
        assert float(C @ P @ C) == pytest.approx(mean / L, rel=1e-12)  # the output variance 1/tau, then scaled to sigma


def test_dryden_wind_is_the_mean_plus_the_gust_in_the_mean_wind_axes():
    wind = Wind(kind="dryden", velocity=(0.0, 5.0, 0.0), intensity=(1.0, 0.0, 0.0), altitude=10.0, seed=4)
    t = np.arange(5000) * 0.01
    w = wind_series(wind, t)
    np.testing.assert_allclose(w[:, 0], 0.0, atol=1e-12)  # the u gust runs along +y, the mean wind's heading
    np.testing.assert_allclose(w[:, 1] - 5.0, dryden_gusts(wind, t.size, 0.01)[:, 0], atol=1e-12)


def test_sinusoid_and_file_winds(tmp_path):
    t = np.arange(11) * 0.1
    sw = Wind(kind="sinusoid", velocity=(1.0, 0.0, 0.0), amplitude=(0.5, 2.0, 0.0), period=(1.0, 2.0, 1.0),
              phase=(0.0, 0.5, 0.0))
    w = wind_series(sw, t)
    np.testing.assert_allclose(w[:, 1], 2.0 * np.sin(2 * np.pi * t / 2.0 + 0.5), atol=1e-15)
    np.testing.assert_allclose(w[:, 0], 1.0 + 0.5 * np.sin(2 * np.pi * t), atol=1e-15)
    csv = tmp_path / "gust.csv"
    csv.write_text("t, wx, wy, wz\n0, 0, 0, 0\n0.5, 1, -2, 0\n# a comment\n1.0, 1, -2, 0.5\n")
    scen = tmp_path / "windy.toml"
    scen.write_text('[wind]\nkind = "file"\nfile = "gust.csv"\n')
    cfg = load_config(scen)
    w = wind_series(cfg.conditions.wind, t, base_dir=cfg.conditions.base_dir)
    np.testing.assert_allclose(w[:, 0], np.interp(t, [0, 0.5, 1.0], [0, 1, 1]))
    np.testing.assert_allclose(w[:, 2], np.interp(t, [0, 0.5, 1.0], [0, 0, 0.5]))


def test_measurement_noise_has_the_given_statistics_and_quantisation(model):
    sens = {"position": 0.002, "attitude": 0.001, "velocity": 0.005, "angular_rate": 0.003, "seed": 9}
    res = sim.run(model=model, duration=5.0, conditions={"sensing": sens})
    assert res.status == "ok"
    e = np.hstack((res.chi_measured - res.chi, res.dchi_measured - res.dchi))
    nq = res.chi.shape[1]
    std = np.concatenate(([0.002] * 3, [0.001] * 3, [0.0] * (nq - 6), [0.005] * 3, [0.003] * 3, [0.0] * (nq - 6)))
    on = std > 0
    # 5001 independent draws per entry: the sample std's relative standard error is 1 %
    np.testing.assert_allclose(e[:, on].std(axis=0) / std[on], 1.0, atol=0.05)
    assert np.all(np.abs(e[:, on].mean(axis=0)) < 4 * std[on] / math.sqrt(e.shape[0]))
    assert np.all(e[:, ~on] == 0.0)
    # the same seed, the same flight; another seed, another
    again = sim.run(model=model, duration=5.0, conditions={"sensing": sens})
    assert np.array_equal(again.chi, res.chi)
    other = sim.run(model=model, duration=5.0, conditions={"sensing": {**sens, "seed": 10}})
    assert not np.array_equal(other.chi_measured, res.chi_measured)
    q = sim.run(model=model, duration=1.0, conditions={"sensing": {"quantum": {"position": 1e-3, "joint_rate": 0.01}}})
    steps = q.chi_measured[:, :3] / 1e-3
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert np.abs(q.chi_measured[:, :3] - q.chi[:, :3]).max() <= 0.5e-3 + 1e-12


def test_delay_is_exact_in_both_loops(model):
    """With the paper's gains one period of delay destabilises the fast wrist loop (it diverges in
    ~0.06 s, docs/conditions.md); the rows it logs show the exact delay."""
    for backend in ("c", "python"):
        res = sim.run(model=model, duration=1.0, conditions={"sensing": {"delay": 3}}, backend=backend)
        rows = res.chi.shape[0]
        assert rows > 10
        assert np.array_equal(res.chi_measured[3:], res.chi[:rows - 3])
        assert np.array_equal(res.dchi_measured[3:], res.dchi[:rows - 3])
        assert np.array_equal(res.chi_measured[:3], np.tile(res.chi[0], (3, 1)))


def test_a_locked_joint_stops_and_stays(model):
    t_lock = 1.0
    res = sim.run(model=model, duration=3.0, conditions={"fault": [{"kind": "joint_lock", "t": t_lock, "joint": 1}]})
    assert res.status == "ok"
    k = int(round(t_lock / res.scenario.control_period))
    assert abs(res.dchi[k - 1, 6]) > 1e-4  # it was moving
    assert np.abs(res.dchi[k + 1:, 6]).max() < 1e-9
    assert np.ptp(res.chi[k + 1:, 6]) < 1e-9
    assert np.abs(res.dchi[k + 1:, 7]).max() > 1e-6  # the other joint is free


def test_an_impulse_is_delivered_in_one_period(model):
    """J = 0.5 N s along x: the same flight as a force J / Tc over the period starting at t."""
    Tc = 0.001
    a = sim.run(model=model, duration=1.0, conditions={"fault": [{"kind": "impulse", "t": 0.3, "impulse": [0.5, 0, 0]}]})
    b = sim.run(model=model, duration=1.0,
                conditions={"fault": [{"kind": "force", "t": 0.3, "duration": Tc, "force": [0.5 / Tc, 0, 0]}]})
    assert np.array_equal(a.chi, b.chi)
    k = 300
    assert abs(a.dchi[k + 1, 0] - a.dchi[k, 0]) > 0.1  # a visible kick (0.5 N s on 2.11 kg, partly the arm's)


def test_torque_limit_changes_the_flight(model):
    free = sim.run(model=model, duration=2.0)
    weak = sim.run(model=model, duration=2.0,
                   conditions={"fault": [{"kind": "joint_torque_limit", "t": 0.0, "joint": 1, "limit": 0.01}]})
    assert np.abs(free.chi[:, 6] - weak.chi[:, 6]).max() > 1e-3


def test_conditions_sections_in_a_scenario_file(tmp_path):
    p = tmp_path / "windy.toml"
    p.write_text('[scenario]\nduration = 1.0\n[wind]\nkind = "constant"\nvelocity = [2.0, 0.0, 0.0]\n'
                 '[drag]\ncoefficients = 0.1\n[sensing]\nposition = 0.001\nseed = 3\n'
                 '[[fault]]\nkind = "force"\nt = 0.5\nforce = [0, 0, -1]\n')
    cfg = load_config(p)
    c = cfg.conditions
    assert c.wind.velocity == (2.0, 0.0, 0.0) and c.drag.coefficients == (0.1, 0.1, 0.1)
    assert c.sensing.position == 0.001 and c.faults[0].force == (0.0, 0.0, -1.0) and c.active
    assert not load_config(tmp_path.joinpath("plain.toml").write_text("duration = 1.0\n") and tmp_path / "plain.toml").conditions.active


@pytest.mark.parametrize("text, field", [
    ('[wind]\nkind = "gale"\n', "wind.kind"),
    ('[drag]\ncoefficients = [0.1, -0.1, 0.1]\n', "drag.coefficients[1]"),
    ('[sensing]\ndelay = -1\n', "sensing.delay"),
    ('[sensing]\nquantum = { speed = 0.1 }\n', "sensing.quantum.speed"),
    ('[wind]\nkind = "dryden"\nintensity = 1.0\n', "wind.airspeed"),
    ('[wind]\nkind = "dryden"\nvelocity = [3, 0, 0]\naltitude = 1.0\n', "wind.altitude"),
    ('[[fault]]\nkind = "meteor"\n', "fault[0].kind"),
    ('[[fault]]\nkind = "force"\nt = -1\n', "fault[0].t"),
])
def test_bad_conditions_name_the_file_and_field(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert exc.value.field == field and str(p) in str(exc.value)


def test_a_fault_on_a_missing_joint_is_refused(model):
    with pytest.raises(ConfigError, match="fault\\[0\\].joint"):
        sim.run(model=model, duration=0.1, conditions={"fault": [{"kind": "joint_lock", "joint": 7}]})


def test_prepare_is_none_for_the_ideal_loop():
    assert prepare(Conditions(), n_periods=10, control_period=0.001, n_joints=2) is None
    assert prepare(conditions_from_dict({"sensing": {"delay": 1}}), n_periods=10, control_period=0.001,
                   n_joints=2).delay == 1
    assert not Sensing().active


def test_cli_flags_set_the_conditions_and_record_them(tmp_path, capsys):
    import json

    from amv_codegen.cli import sim as cli

    out = tmp_path / "run"
    assert cli.main(["--duration", "0.5", "--wind", "3", "0", "0", "--drag", "0.1", "--noise-seed", "4",
                     "--quiet", "--no-plots", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["conditions"]["wind"]["velocity"] == [3.0, 0.0, 0.0] and s["conditions"]["drag"]["coefficients"] == [0.1] * 3
    assert s["conditions"]["sensing"]["seed"] == 4
    cond = tmp_path / "gusty.toml"
    cond.write_text('[sensing]\nposition = 0.001\n[[fault]]\nkind = "impulse"\nt = 0.2\nimpulse = [0.1, 0, 0]\n')
    out2 = tmp_path / "run2"
    assert cli.main(["--duration", "0.5", "--conditions", str(cond), "--quiet", "--no-plots", "--out", str(out2)]) == 0
    s2 = json.loads((out2 / "summary.json").read_text())
    assert s2["conditions"]["sensing"]["position"] == 0.001 and s2["conditions"]["faults"][0]["kind"] == "impulse"
    out3 = tmp_path / "run3"
    assert cli.main(["--duration", "0.5", "--quiet", "--no-plots", "--out", str(out3)]) == 0
    assert json.loads((out3 / "summary.json").read_text())["conditions"] is None
    capsys.readouterr()
    assert cli.main(["--duration", "0.5", "--drag", "0.1", "-1", "--quiet", "--out", str(tmp_path / "bad")]) == 2
    assert "--drag" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('[wind]\nkind = "gale"\n')
    assert cli.main(["--duration", "0.5", "--conditions", str(bad), "--quiet", "--out", str(tmp_path / "bad2")]) == 2
    err = capsys.readouterr().err
    assert "wind.kind" in err and str(bad) in err and err.count("\n") == 1


def test_a_bad_wind_file_is_refused_naming_the_file_and_line(tmp_path, model):
    csv = tmp_path / "gust.csv"
    csv.write_text("t, wx, wy, wz\n0, 0, 0, 0\n0.5, 1, oops, 0\n")
    with pytest.raises(ConfigError) as exc:
        sim.run(model=model, duration=0.1, conditions={"wind": {"kind": "file", "file": str(csv)}})
    assert exc.value.field == "line 3" and str(csv) in str(exc.value)
    csv.write_text("0, 0, 0, 0\n0, 1, 1, 0\n")
    with pytest.raises(ConfigError, match="increase strictly"):
        sim.run(model=model, duration=0.1, conditions={"wind": {"kind": "file", "file": str(csv)}})


def test_the_blocked_filter_recursion_equals_the_step_by_step_loop():
    from amv_codegen.sim.conditions import _linear_recursion, _second_order_filter

    rng = np.random.default_rng(5)
    Ad = _second_order_filter(1.3, 0.01)[0]
    e = rng.standard_normal((1000, 2))  # not a multiple of the block: the last block is partial
    x = e[0].copy()
    want = [x]
    for k in range(1, e.shape[0]):
        x = Ad @ x + e[k]
        want.append(x)
    np.testing.assert_allclose(_linear_recursion(Ad, e, block=64), np.array(want), rtol=0, atol=1e-12)


def test_the_blocked_recursion_of_the_three_dryden_filters_at_once_equals_the_step_by_step_loop():
    """The five-state block-diagonal recursion dryden_gusts runs (u: AR(1); v, w: two states each), for block
    sizes from one step to more than the run (the powers of Ad come by doubling, up to any block length)."""
    from amv_codegen.sim.conditions import _linear_recursion, _second_order_filter

    Ad = np.zeros((5, 5))
    Ad[0, 0] = 0.97
    Ad[1:3, 1:3] = _second_order_filter(1.3, 0.01)[0]
    Ad[3:5, 3:5] = _second_order_filter(0.4, 0.01)[0]
    e = np.random.default_rng(11).standard_normal((777, 5))
    x = e[0].copy()
    want = [x]
    for k in range(1, e.shape[0]):
        x = Ad @ x + e[k]
        want.append(x)
    for block in (1, 2, 3, 100, 256, 1000):
        np.testing.assert_allclose(_linear_recursion(Ad, e, block=block), np.array(want), rtol=0, atol=1e-12,
                                   err_msg=f"block {block}")


def test_the_recursion_from_a_start_state_continues_the_step_by_step_loop():
    """Chunks of the gust recursion carry the last state: x_0 = Ad x_start + e_0."""
    from amv_codegen.sim.conditions import _linear_recursion, _second_order_filter

    Ad = _second_order_filter(0.7, 0.001)[0]
    rng = np.random.default_rng(3)
    e, x = rng.standard_normal((300, 2)), rng.standard_normal(2)
    x0 = x.copy()
    want = []
    for k in range(e.shape[0]):
        x = Ad @ x + e[k]
        want.append(x)
    np.testing.assert_allclose(_linear_recursion(Ad, e, block=64, x0=x0), np.array(want), rtol=0, atol=1e-12)


def test_arrays_drawn_beside_the_c_loop_are_the_arrays_drawn_at_once(model):
    """prepare(background=True) (what sim.run does for long C runs) fills the same chunks in the same order as
    prepare(); so a long windy, noisy sim.run is bit for bit its run_batch entry (which draws first)."""
    from amv_codegen.sim.conditions import DRAW_CHUNK

    cond = conditions_from_dict({"wind": EVERYTHING["wind"], "sensing": EVERYTHING["sensing"], "drag": EVERYTHING["drag"]})
    N = 3 * DRAW_CHUNK + 5
    a = prepare(cond, n_periods=N, control_period=0.001, n_joints=model.n_joints)
    b = prepare(cond, n_periods=N, control_period=0.001, n_joints=model.n_joints, background=True)
    assert b.rows_ready(1) >= 1
    assert b.rows_ready(N) == N
    b.close()
    assert np.array_equal(a.wind, b.wind) and np.array_equal(a.noise, b.noise)
    # the wind series alone is the same chunked recursion
    np.testing.assert_array_equal(wind_series(cond.wind, np.arange(N) * 0.001), a.wind)
    duration = 25.0  # 25,001 periods: drawn in the background
    r = sim.run(model=model, duration=duration, conditions=cond)
    batch = sim.run_batch(model=model, duration=duration, conditions=[cond], log=("chi",))
    assert r.status == "ok" and batch.status[0] == "ok"
    assert np.array_equal(batch.logs["chi"][0, :batch.rows[0]], r.chi)


def test_the_noise_is_drawn_for_the_noisy_entries_only_in_their_order():
    """n_k: default_rng(seed) draws (N, number of noisy entries), scaled by their standard deviations; the
    entries without noise are zero and take no draw (docs/conditions.md)."""
    n, N = 2, 50
    cond = conditions_from_dict({"sensing": {"position": 0.001, "velocity": [0.01, 0.0, 0.02], "seed": 4}})
    noise = prepare(cond, n_periods=N, control_period=0.001, n_joints=n).noise
    nq = 6 + n
    std = np.zeros(2 * nq)
    std[0:3] = 0.001
    std[nq:nq + 3] = [0.01, 0.0, 0.02]
    on = std > 0
    want = np.zeros((N, 2 * nq))
    want[:, on] = np.random.default_rng(4).standard_normal((N, int(on.sum()))) * std[on]
    assert np.array_equal(noise, want)
