"""Real conditions on the rotor plant (docs/conditions.md): rotor faults, the linear rotor drag
(H-force), and sensing noise given as densities.

The physics checks: a rotor fault on Borinot's hexarotor is survived or lost as the wrench
margin of the remaining rotors says (a linear programme over the thrusts within their limits);
the steady tilt in a constant wind under rotor drag alone is atan(k nr w / (m g)); the measured
noise of a density has the standard deviation density / sqrt(T_control).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from amv_codegen import sim
from amv_codegen.sim.conditions import base_rotation, body_rates, rotor_drag_wrench
from amv_codegen.spec.conditions import conditions_from_dict
from amv_codegen.spec.config import ConfigError, load_config

pytestmark = pytest.mark.tools("cc")

#: everything at once on the rotor plant (rotor 1 partly fails, rotor drag on, a force on the end effector, a joint locks)
ROTOR_EVERYTHING = {
    "wind": {"kind": "dryden", "velocity": [2.0, 1.0, 0.0], "intensity": [0.5, 0.4, 0.2], "altitude": 10.0, "seed": 4},
    "drag": {"coefficients": [0.05, 0.05, 0.1], "rotor": 0.2},
    "sensing": {"position": 1e-4, "velocity_density": 1e-4, "seed": 2},
    "fault": [{"kind": "rotor", "rotor": 1, "effectiveness": 0.8, "t": 0.4},
              {"kind": "force", "t": 0.6, "duration": 0.2, "force": [0.0, 0.5, 0.0]},
              {"kind": "force", "at": "end_effector", "t": 0.3, "duration": 0.5, "force": [0.3, 0.0, -0.5],
               "moment": [0.0, 0.02, 0.0]},
              {"kind": "joint_torque_limit", "t": 0.2, "joint": 1, "limit": 5.0},
              {"kind": "joint_lock", "t": 1.0, "joint": 2}],
}


@pytest.mark.parametrize("name", ["quadx", "borinot"])
def test_the_rotor_plant_under_every_condition_agrees_in_c_and_python(name, quadx, borinot):
    m = {"quadx": quadx, "borinot": borinot}[name]
    c = sim.run(model=m, duration=1.5, conditions=ROTOR_EVERYTHING)
    p = sim.run(model=m, duration=1.5, conditions=ROTOR_EVERYTHING, backend="python")
    assert c.status == p.status == "ok"
    assert c.actuation == p.actuation == "rotors"
    for f in ("chi", "dchi", "chi_measured", "dchi_measured", "rotor_thrust", "rotor_thrust_cmd", "achieved_wrench"):
        assert np.abs(getattr(c, f) - getattr(p, f)).max() < 1e-9, f
    assert np.array_equal(c.rotor_saturation, p.rotor_saturation)
    split = sim.run(model=m, duration=1.5, conditions=ROTOR_EVERYTHING, progress=lambda f: None)
    assert np.array_equal(split.chi, c.chi) and np.array_equal(split.rotor_thrust, c.rotor_thrust)
    clean = sim.run(model=m, duration=1.5)
    assert np.abs(clean.chi - c.chi).max() > 1e-3


def test_rotor_conditions_that_bind_nothing_fly_the_rotor_loop(borinot):
    """A whole rotor (effectiveness 1) through the conditions path: the rotor run without conditions to 1e-9."""
    a = sim.run(model=borinot, duration=1.0)
    b = sim.run(model=borinot, duration=1.0, conditions={"fault": [{"kind": "rotor", "rotor": 3, "effectiveness": 1.0}]})
    assert np.abs(a.chi - b.chi).max() < 1e-9 and np.abs(a.rotor_thrust - b.rotor_thrust).max() < 1e-9


def test_a_rotor_fault_shows_in_the_rotor_log_and_the_allocation_is_not_told(borinot):
    t0, eff = 0.5, 0.4
    res = sim.run(model=borinot, duration=1.0,
                  conditions={"fault": [{"kind": "rotor", "rotor": 2, "effectiveness": eff, "t": t0, "duration": 0.3}]})
    clean = sim.run(model=borinot, duration=1.0)
    k0, k1 = int(round(t0 / res.scenario.control_period)), int(round(0.8 / res.scenario.control_period))
    assert np.abs(res.rotor_thrust[:k0] - clean.rotor_thrust[:k0]).max() < 1e-9  # nothing before t
    W = borinot.rotor_wrench_matrix()
    np.testing.assert_allclose(res.achieved_wrench, res.rotor_thrust @ W.T, atol=1e-12)
    # the produced thrust of rotor 2 is eff times the motor's; the motor follows its (unaware) command
    f_motor = res.rotor_thrust[k0 + 1:k1, 1] / eff
    lag = borinot.rotors.time_constant[1]
    Tc = res.scenario.control_period
    pred = f_motor[:-1] + (1.0 - math.exp(-Tc / lag)) * (res.rotor_thrust_cmd[k0 + 1:k1 - 1, 1] - f_motor[:-1])
    assert np.abs(pred - f_motor[1:]).max() < 2e-3 * np.abs(f_motor).max()
    assert np.all(res.rotor_thrust_cmd[k0 + 5:k1, 1] > 1.2 * res.rotor_thrust[k0 + 5:k1, 1])
    # after the fault's duration the rotor is whole again
    assert np.abs(res.rotor_thrust[k1 + 20:, 1] - res.rotor_thrust_cmd[k1 + 20:, 1]).max() < 0.5


def _wrench_margins(rotors, W, hover, lost_rotor: int, eff: float) -> np.ndarray:
    """How far the rotors within [thrust_min, eff-scaled thrust_max] can push [fz, mx, my, mz] from the
    hover wrench along +-mx, +-my, +-mz (N m): max s with W4 f = hover + s d, by linear programming."""
    hi = rotors.thrust_max.copy()
    hi[lost_rotor] *= eff
    A = W[2:]
    out = []
    for j in (1, 2, 3):
        for sgn in (1.0, -1.0):
            d = np.zeros(4)
            d[j] = sgn
            lp = linprog(np.r_[np.zeros(A.shape[1]), -1.0], A_eq=np.c_[A, -d], b_eq=hover,
                         bounds=list(zip(rotors.thrust_min, hi)) + [(0.0, None)], method="highs")
            out.append(lp.x[-1] if lp.status == 0 else -1.0)
    return np.array(out)


def test_borinot_survives_a_partial_rotor_loss_and_is_lost_with_a_stopped_rotor_as_the_wrench_margin_says(borinot):
    """Hover needs [fz, mx, my, mz] = [m g, 0, 0, 0] with room to correct in every moment direction.
    Borinot's hexarotor alternates its spins (PNPNPN): with rotor 2 stopped the hover wrench lies on
    the boundary of what the other five can give (zero margin along +mx and +mz), so no controller
    holds it; at half effectiveness every margin is positive.  The fault-unaware loop agrees."""
    W, rs = borinot.rotor_wrench_matrix(), borinot.rotors
    hover = np.array([borinot.spec.total_mass * borinot.spec.gravity, 0.0, 0.0, 0.0])
    runs = {}
    for eff in (0.0, 0.5):
        margin = _wrench_margins(rs, W, hover, 1, eff)
        runs[eff] = (margin.min(), sim.run(model=borinot, duration=15.0,
                                           conditions={"fault": [{"kind": "rotor", "rotor": 2, "effectiveness": eff,
                                                                  "t": 1.0}]}))
    m0, stopped = runs[0.0]
    m5, half = runs[0.5]
    assert abs(m0) < 1e-9 and m5 > 0.1
    assert stopped.status == "diverged" and "tilt" in stopped.divergence
    assert np.all(stopped.rotor_thrust[1001:, 1] == 0.0)
    assert half.status == "ok"
    k = int(round(1.0 / half.scenario.control_period))
    assert half.tilt[k:].max() < 0.15
    assert np.all(half.rotor_thrust[k:] <= rs.thrust_max + 1e-12) and half.rotor_saturation[-1] == 0


def test_rotor_drag_is_minus_k_times_the_in_plane_hub_velocity():
    pos = np.array([[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [-0.2, 0.0, 0.0], [0.0, -0.2, 0.0]])
    axis = np.tile([0.0, 0.0, 1.0], (4, 1))
    k = 0.3
    # translation: each hub sees v; only its in-plane part drags, with no moment about the centre
    w = rotor_drag_wrench(np.array([1.0, -2.0, 5.0]), np.zeros(3), k, pos, axis)
    np.testing.assert_allclose(w, [-4 * k, 8 * k, 0.0, 0.0, 0.0, 0.0], atol=1e-15)
    # a yaw rate r: hub velocities r z x p are tangential, the moment is -k r sum |p|^2 about z
    w = rotor_drag_wrench(np.zeros(3), np.array([0.0, 0.0, 2.0]), k, pos, axis)
    np.testing.assert_allclose(w, [0, 0, 0, 0, 0, -k * 2.0 * 4 * 0.04], atol=1e-15)
    # a roll rate moves the hubs along the axis only: nothing in the plane
    np.testing.assert_allclose(rotor_drag_wrench(np.zeros(3), np.array([3.0, 0, 0]), k, pos, axis), 0.0, atol=1e-15)
    # body rates from the Euler-angle rates: a pure yaw rate at zero attitude is omega_z
    np.testing.assert_allclose(body_rates(np.zeros(6), [0, 0, 0, 0.7, 0, 0]), [0, 0, 0.7])


def test_steady_tilt_in_constant_wind_under_rotor_drag_is_atan_k_nr_w_over_mg(borinot):
    """Rotor drag only (vertical coplanar rotors, hubs centred on B): the drag lies in the rotor plane,
    perpendicular to the thrust, and the body-x forces balance at rest: k nr w cos(theta) = -m g
    sin(theta), so tan(tilt) = k nr w / (m g) exactly."""
    m, g = borinot.spec.total_mass, borinot.spec.gravity
    w, k, nr = 3.0, 0.2, borinot.rotor_count
    res = sim.run(model=borinot, duration=60.0,
                  conditions={"wind": {"kind": "constant", "velocity": [w, 0.0, 0.0]}, "drag": {"rotor": k}})
    assert res.status == "ok"
    chi = res.chi[-500:].mean(axis=0)
    assert np.abs(res.dchi[-500:]).max() < 1e-3
    z = base_rotation(chi)[:, 2]
    tilt = math.acos(z[2])
    assert abs(tilt - math.atan(k * nr * w / (m * g))) < 1e-4, (tilt, math.atan(k * nr * w / (m * g)))
    assert z[0] < 0.0 and abs(z[1]) < 1e-4  # leaning into the wind
    ideal = sim.run(model=borinot, duration=5.0, actuation="ideal",
                    conditions={"wind": {"kind": "constant", "velocity": [w, 0.0, 0.0]}, "drag": {"rotor": k}})
    ideal_py = sim.run(model=borinot, duration=5.0, actuation="ideal", backend="python",
                       conditions={"wind": {"kind": "constant", "velocity": [w, 0.0, 0.0]}, "drag": {"rotor": k}})
    assert np.abs(ideal.chi - ideal_py.chi).max() < 1e-9  # the rotor drag also acts with ideal actuation


def test_noise_densities_give_density_over_sqrt_control_period(model):
    dens = {"position_density": 2e-4, "angular_rate_density": [1e-4, 2e-4, 3e-4], "seed": 11}
    res = sim.run(model=model, duration=5.0, conditions={"sensing": dens})
    Tc = res.scenario.control_period
    e = np.hstack((res.chi_measured - res.chi, res.dchi_measured - res.dchi))
    nq = res.chi.shape[1]
    std = np.zeros(2 * nq)
    std[:3] = 2e-4 / math.sqrt(Tc)
    std[nq + 3:nq + 6] = np.array([1e-4, 2e-4, 3e-4]) / math.sqrt(Tc)
    on = std > 0
    np.testing.assert_allclose(e[:, on].std(axis=0) / std[on], 1.0, atol=0.05)  # 5001 draws: 1 % standard error
    assert np.all(e[:, ~on] == 0.0)
    # the same numbers as the standard deviations they stand for
    same = sim.run(model=model, duration=5.0, conditions={"sensing": {
        "position": 2e-4 / math.sqrt(Tc), "angular_rate": list(np.array([1e-4, 2e-4, 3e-4]) / math.sqrt(Tc)), "seed": 11}})
    assert np.array_equal(same.chi_measured, res.chi_measured)
    py = sim.run(model=model, duration=0.5, conditions={"sensing": dens}, backend="python")
    assert np.abs(py.dchi_measured - res.dchi_measured[:py.t.size]).max() < 1e-9


def test_a_density_in_the_scenario_replaces_the_model_files_standard_deviation(tmp_path):
    base = conditions_from_dict({"sensing": {"position": 0.01}})
    over = conditions_from_dict({"sensing": {"position_density": 1e-3}}, base=base)
    assert over.sensing.position == 0.0 and over.sensing.density == {"position": 1e-3}
    p = tmp_path / "dens.toml"
    p.write_text('[sensing]\nvelocity_density = [1e-3, 1e-3, 2e-3]\n')
    assert load_config(p).conditions.sensing.density == {"velocity": (1e-3, 1e-3, 2e-3)}


@pytest.mark.parametrize("text, field", [
    ('[sensing]\nposition = 0.1\nposition_density = 0.01\n', "sensing.position_density"),
    ('[sensing]\nspeed_density = 0.01\n', "sensing.speed_density"),
    ('[sensing]\nattitude_density = -1\n', "sensing.attitude_density"),
    ('[drag]\nrotor = -0.1\n', "drag.rotor"),
    ('[[fault]]\nkind = "rotor"\nrotor = 0\n', "fault[0].rotor"),
    ('[[fault]]\nkind = "rotor"\neffectiveness = 1.5\n', "fault[0].effectiveness"),
])
def test_bad_rotor_conditions_and_densities_name_the_file_and_field(tmp_path, text, field):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert exc.value.field == field and str(p) in str(exc.value)


def test_rotor_faults_and_rotor_drag_need_rotors(model, borinot):
    with pytest.raises(ConfigError, match=r"fault\[0\]\.kind.*rotor actuation"):
        sim.run(model=model, duration=0.1, conditions={"fault": [{"kind": "rotor"}]})
    with pytest.raises(ConfigError, match=r"fault\[0\]\.kind.*rotor actuation"):
        sim.run(model=borinot, duration=0.1, actuation="ideal", conditions={"fault": [{"kind": "rotor"}]})
    with pytest.raises(ConfigError, match=r"fault\[0\]\.rotor.*6 rotors"):
        sim.run(model=borinot, duration=0.1, conditions={"fault": [{"kind": "rotor", "rotor": 7}]})
    with pytest.raises(ConfigError, match=r"drag\.rotor"):
        sim.run(model=model, duration=0.1, conditions={"drag": {"rotor": 0.1}})


def _link_com_world(model, chi):
    c, _ = model.link_points(chi)
    return np.asarray(chi[:3])[:, None] + base_rotation(chi) @ c  # (3, n)


def test_link_points_jacobians_are_the_derivatives_of_the_link_centres(borinot):
    rng = np.random.default_rng(1)
    n = borinot.n_joints
    q = rng.uniform(-1.0, 1.0, n)
    chi = np.concatenate(([0.1, -0.2, 1.0, 0.3, -0.1, 0.2], q))
    c, J = borinot.link_points(chi)
    assert c.shape == (3, n) and J.shape == (3 * n, n)
    eps = 1e-6
    for j in range(n):
        d = np.zeros(6 + n)
        d[6 + j] = eps
        fd = (borinot.link_points(chi + d)[0] - borinot.link_points(chi - d)[0]) / (2 * eps)
        for i in range(n):
            np.testing.assert_allclose(J[3 * i:3 * i + 3, j], fd[:, i], atol=1e-8)


def test_link_drag_is_the_generalized_force_of_the_drag_at_each_link_centre(model):
    """Virtual work, independently: with P_i(chi) the world position of link i's CoM and Jw_i = dP_i/dchi
    (finite differences), the drag F_i = -c_i |v_i| v_i, v_i = Jw_i dchi - wind, has the generalized force
    sum Jw_i^T F_i; the loops' body wrench and joint torques must give the same accelerations."""
    from amv_codegen.sim.conditions import link_drag_loads

    rng = np.random.default_rng(7)
    n = model.n_joints
    chi = np.concatenate(([0.2, 0.1, 1.0, 0.4, 0.15, -0.2], rng.uniform(-1, 1, n)))
    dchi = rng.normal(0.0, 1.0, 6 + n)
    cmd = np.concatenate(([model.spec.total_mass * model.spec.gravity, 0.01, -0.02, 0.005], rng.normal(0, 0.1, n)))
    wind = np.array([2.0, -1.0, 0.5])
    coef = np.array([0.3, 0.7] + [0.2] * (n - 2))
    eps = 1e-6
    u = np.zeros(6 + n)
    P = _link_com_world(model, chi)
    Jw = np.zeros((n, 3, 6 + n))
    for k in range(6 + n):
        d = np.zeros(6 + n)
        d[k] = eps
        Jw[:, :, k] = ((_link_com_world(model, chi + d) - _link_com_world(model, chi - d)) / (2 * eps)).T
    for i in range(n):
        v = Jw[i] @ dchi - wind
        u += Jw[i].T @ (-coef[i] * np.linalg.norm(v) * v)
    expected = model.forward_dynamics(chi, dchi, model.input_matrix(chi) @ cmd + u)
    w, tau = link_drag_loads(model, chi, dchi, wind, coef)
    got = model.fd_external(chi, dchi, cmd + np.concatenate((np.zeros(4), tau)), w)
    np.testing.assert_allclose(got, expected, atol=1e-7)
    assert np.abs(u).max() > 0.1 and P.shape == (3, n)


@pytest.mark.parametrize("name", ["model", "borinot"])
def test_link_drag_flies_alike_in_c_and_python_and_changes_the_flight(name, model, borinot):
    m = {"model": model, "borinot": borinot}[name]
    cond = {"drag": {"links": 0.4}, "wind": {"kind": "sinusoid", "velocity": [2.0, 0.0, 0.0],
                                             "amplitude": [1.0, 1.0, 0.0], "period": [0.7, 1.1, 1.0]}}
    c = sim.run(model=m, duration=1.5, conditions=cond)
    p = sim.run(model=m, duration=1.5, conditions=cond, backend="python")
    assert c.status == p.status == "ok"
    assert np.abs(c.chi - p.chi).max() < 1e-9 and np.abs(c.dchi - p.dchi).max() < 1e-9
    base_only = sim.run(model=m, duration=1.5, conditions={**cond, "drag": {"links": 0.0}})
    assert np.abs(base_only.chi[:, 6:] - c.chi[:, 6:]).max() > 1e-4  # the wind pushes the arm


def test_link_drag_needs_one_coefficient_per_link(model):
    with pytest.raises(ConfigError, match=r"drag\.links.*one per arm link"):
        sim.run(model=model, duration=0.1, conditions={"drag": {"links": [0.1, 0.2, 0.3]}})
