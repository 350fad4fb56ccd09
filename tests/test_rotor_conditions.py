"""Real conditions on the rotor plant (docs/conditions.md): rotor faults, the rotor drag
(H-force, RotorPy's), and sensing noise given as densities.

The physics checks: a known rotor stop on Borinot's hexarotor is survived or lost as the hover
margin of the remaining rotors says (analysis.feasibility: a linear programme over the thrusts within
their limits, with the moment of gravity about B);
the rotor drag scales with the rotor speed (sqrt of the thrust) and the steady tilt in a constant wind
under rotor drag alone is the root of eps^2 cos^3 + cos^2 = 1 (atan(eps) at hover speed); the measured
noise of a density has the standard deviation density / sqrt(T_control).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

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


#: Borinot holding its start: the end effector where it starts (model file, [scenario]), level.
BORINOT_HOLD = [0.06470, -0.05933, 1.65925, 0.0, 0.0, 0.0]


def test_each_known_single_rotor_stop_on_borinot_flies_as_the_hover_margin_says(borinot):
    """The hover-margin LP with the true centre of mass (analysis.feasibility) decides before the run:
    rotors 2, 3, 4 hold the heading (margins +0.32, +0.68, +0.36 N), 1, 5, 6 do not.  Told of the stop
    (known = true), the allocation re-solves over the five others: 2, 3, 4 fly (finite, EE within 5 cm
    of its hold point 19 s after the stop, about 3 cm measured); 1, 5, 6 give the yaw up, as the
    analysis says, and spin up (or tip over) instead of holding."""
    from amv_codegen.analysis.feasibility import failure_table

    verdict = {c.lost[0]: c.verdict for c in failure_table(borinot, max_failures=1) if len(c.lost) == 1}
    assert verdict == {1: "spins", 2: "holds", 3: "holds", 4: "holds", 5: "spins", 6: "spins"}
    for r in range(1, 7):
        res = sim.run(model=borinot, duration=20.0, target=BORINOT_HOLD,
                      conditions={"fault": [{"kind": "rotor", "rotor": r, "t": 1.0, "known": True}]})
        k = int(round(1.0 / res.scenario.control_period))
        assert np.all(res.rotor_thrust[k + 1:, r - 1] == 0.0)
        assert np.all(res.rotor_thrust_cmd[k + 1:, r - 1] <= borinot.rotors.thrust_min[r - 1])  # not asked for any
        if verdict[r] == "holds":
            assert res.status == "ok" and np.all(np.isfinite(res.chi)), r
            assert np.linalg.norm(res.ee_pos_err[-1]) < 0.05, (r, res.ee_pos_err[-1])
            assert abs(res.dchi[-1, 3]) < 0.01, r  # the heading is held
        else:
            assert res.status == "diverged" or abs(res.dchi[-1, 3]) > 5.0, (r, res.status, res.dchi[-1, 3])


def test_no_known_single_rotor_stop_of_the_tilted_hexarotor_holds_as_the_level_hover_lp_says(tilted_hexa):
    """Six rotors tilted +-20 deg: after a stop the five others cannot give the level hover wrench with
    no x_B, y_B force (rank: six rows, five thrusts), so the analysis says no single stop holds the
    level hover with its heading.  Told of the stop, none holds the end effector within 5 cm after 20 s:
    the by-product lateral force (about 4 N) tips the vehicle over or drags it off (20 cm at best)."""
    from amv_codegen.analysis.feasibility import failure_table

    cases = [c for c in failure_table(tilted_hexa, max_failures=1) if len(c.lost) == 1]
    assert all(c.with_yaw.s == -math.inf and c.verdict != "holds" for c in cases)
    hold = list(sim.run(model=tilted_hexa, duration=0.01).ee_pos[0]) + [0.0, 0.0, 0.0]
    for r in range(1, 7):
        res = sim.run(model=tilted_hexa, duration=20.0, target=hold,
                      conditions={"fault": [{"kind": "rotor", "rotor": r, "t": 1.0, "known": True}]})
        assert res.status == "diverged" or np.linalg.norm(res.ee_pos_err[-1]) > 0.05, r


def test_a_stopped_rotor_the_allocation_is_not_told_of_is_lost_though_the_margin_is_positive(borinot):
    """Rotor 2 has a hover margin of +0.32 N with the CoM moment, but an allocation that keeps asking it for
    thrust (known = false, the default) loses the vehicle; told after a 50 ms detection delay, it flies.
    A rotor at half effectiveness is survived even untold (the integrators absorb it)."""
    runs = {}
    for name, fault in (("untold", {}), ("told", {"known": True, "detection_delay": 0.05}),
                        ("half", {"effectiveness": 0.5})):
        runs[name] = sim.run(model=borinot, duration=20.0, target=BORINOT_HOLD,
                             conditions={"fault": [{"kind": "rotor", "rotor": 2, "t": 1.0, **fault}]})
    assert runs["untold"].status == "diverged"
    assert runs["told"].status == "ok" and np.linalg.norm(runs["told"].ee_pos_err[-1]) < 0.05
    assert runs["half"].status == "ok"
    k, d = 1000, 50  # the fault's period, the detection delay in periods
    told = runs["told"]
    assert np.all(told.rotor_thrust_cmd[k + 2:k + d - 1, 1] > 1.0)  # still commanded before the detection
    assert np.all(told.rotor_thrust_cmd[k + d + 1:, 1] == 0.0)  # then not


def test_known_rotor_faults_fly_alike_in_c_and_python(borinot):
    cond = {"fault": [{"kind": "rotor", "rotor": 1, "t": 0.3, "known": True, "detection_delay": 0.05},
                      {"kind": "rotor", "rotor": 3, "effectiveness": 0.7, "t": 0.8, "duration": 0.4, "known": True}]}
    c = sim.run(model=borinot, duration=1.5, conditions=cond)
    p = sim.run(model=borinot, duration=1.5, conditions=cond, backend="python")
    assert c.status == p.status == "ok"
    for f in ("chi", "dchi", "rotor_thrust", "rotor_thrust_cmd", "achieved_wrench"):
        assert np.abs(getattr(c, f) - getattr(p, f)).max() < 1e-9, f
    assert np.array_equal(c.rotor_saturation, p.rotor_saturation)
    untold = sim.run(model=borinot, duration=1.5, conditions={"fault": [dict(f, known=False, detection_delay=0.0)
                                                                        for f in cond["fault"]]})
    assert np.abs(untold.rotor_thrust_cmd - c.rotor_thrust_cmd).max() > 1.0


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


def test_rotor_drag_scales_with_the_rotor_speed_sqrt_of_thrust_over_hover_thrust():
    """RotorPy's H_i = -omega_i k_d v_i,perp: with f = c_f omega^2 the force goes as sqrt(f_i / f_h)."""
    pos = np.array([[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [-0.2, 0.0, 0.0], [0.0, -0.2, 0.0]])
    axis = np.tile([0.0, 0.0, 1.0], (4, 1))
    k, fh, vb = 0.3, 2.5, np.array([1.0, -2.0, 5.0])
    hover = rotor_drag_wrench(vb, np.zeros(3), k, pos, axis)
    at_hover = rotor_drag_wrench(vb, np.zeros(3), k, pos, axis, thrust=np.full(4, fh), hover_thrust=fh)
    np.testing.assert_allclose(at_hover, hover, rtol=1e-15)
    # two thrust levels: four times the thrust, twice the speed, twice the force
    quad = rotor_drag_wrench(vb, np.zeros(3), k, pos, axis, thrust=np.full(4, 4.0 * fh), hover_thrust=fh)
    np.testing.assert_allclose(quad, 2.0 * hover, rtol=1e-14)
    # per rotor: the finite-difference derivative of rotor 1's force in its thrust is F / (2 f)
    f = np.array([1.0, 2.0, 3.0, 4.0])
    e = np.array([1e-6, 0.0, 0.0, 0.0])
    one = lambda t: rotor_drag_wrench(vb, np.zeros(3), k, pos[:1], axis[:1], thrust=t[:1], hover_thrust=fh)  # noqa: E731
    dF = (one(f + e) - one(f - e)) / 2e-6
    np.testing.assert_allclose(dF, one(f) / (2.0 * f[0]), rtol=1e-6)
    # a stopped rotor (or a negative thrust) has no H-force
    np.testing.assert_allclose(rotor_drag_wrench(vb, np.zeros(3), k, pos, axis, thrust=np.zeros(4), hover_thrust=fh),
                               0.0, atol=0.0)


@pytest.mark.parametrize("name, actuation", [("quadx", "rotors"), ("quadx", "ideal"), ("borinot", "rotors"),
                                              ("borinot", "ideal"), ("tilted_hexa", "rotors")])
def test_rotor_drag_flies_alike_in_c_and_python_on_both_plants(name, actuation, request):
    """The tilted hexarotor's rotors push along x_B, y_B too: its rotor plant runs the forward_dynamics path
    (in still air: with rotor drag >= 0.1 in a wind it diverges, on the constant law as well)."""
    m = request.getfixturevalue(name)
    wind = {"kind": "dryden", "velocity": [3.0, -2.0, 0.0], "intensity": [0.6, 0.5, 0.3], "altitude": 10.0, "seed": 7}
    cond = {"wind": wind, "drag": {"rotor": 0.3}} if name != "tilted_hexa" else {"drag": {"rotor": 0.3}}
    c = sim.run(model=m, duration=1.5, actuation=actuation, conditions=cond)
    p = sim.run(model=m, duration=1.5, actuation=actuation, conditions=cond, backend="python")
    assert c.status == p.status == "ok"
    assert np.abs(c.chi - p.chi).max() < 1e-9 and np.abs(c.dchi - p.dchi).max() < 1e-9
    clean = sim.run(model=m, duration=1.5, actuation=actuation, conditions={"wind": wind})
    assert np.abs(clean.chi - c.chi).max() > 1e-3


def test_hover_thrust_is_each_rotors_even_share_of_the_bare_weight_in_python_and_c(borinot, tilted_hexa):
    """f_h = m g / sum_i a_i,z; the generated rollout carries the same constant (C = Python rotor drag)."""
    import re

    m, g = borinot.spec.total_mass, borinot.spec.gravity
    assert borinot.rotors.hover_thrust == pytest.approx(m * g / 6, rel=1e-14)  # vertical rotors
    m, g = tilted_hexa.spec.total_mass, tilted_hexa.spec.gravity
    lift = sum(r.axis[2] / math.sqrt(sum(a * a for a in r.axis)) for r in tilted_hexa.spec.rotors)
    assert lift < 6 * math.cos(math.radians(19.0))  # tilted: each rotor carries more than m g / 6
    assert tilted_hexa.rotors.hover_thrust == pytest.approx(m * g / lift, rel=1e-14)
    for model in (borinot, tilted_hexa):
        text = next(model.directory.glob("*_rollout.c")).read_text()
        c_value = float(re.search(r"_rotor_f_hover = ([^;]+);", text).group(1))
        assert c_value == model.rotors.hover_thrust


def _steady_tilt(res):
    """(tilt (rad), thrust axis in the world (3,)) averaged over the last 500 periods of a settled run."""
    assert res.status == "ok"
    assert np.abs(res.dchi[-500:]).max() < 1e-3
    z = base_rotation(res.chi[-500:].mean(axis=0))[:, 2]
    return math.acos(z[2]), z


@pytest.mark.parametrize("wind", [[3.0, 0.0, 0.0], [0.0, -5.0, 0.0]])
def test_steady_tilt_in_constant_wind_under_rotor_drag_alone_matches_its_closed_form(borinot, wind):
    """Rotor drag only (vertical coplanar rotors, hubs in B's x-y plane): the drag lies in the rotor plane,
    perpendicular to the thrust T, so T = m g cos(theta) and the in-plane forces balance at rest,
    sum_i k sqrt(f_i / f_h) |w| cos(theta) = m g sin(theta).  With the thrusts shared evenly,
    f_i = T / nr = f_h cos(theta) (f_h = m g / nr), so c = cos(theta) is the root in (0, 1] of
    eps^2 c^3 + c^2 = 1, eps = k nr |w| / (m g); the ideal plant (every rotor at hover speed) has
    tan(theta) = eps.  Borinot's centre of mass is off B, so its thrusts differ by up to 8 %; the
    balance with the logged thrusts holds tighter than the even-share closed form."""
    m, g, nr = borinot.spec.total_mass, borinot.spec.gravity, borinot.rotor_count
    k, speed = 0.2, float(np.linalg.norm(wind))
    eps = k * nr * speed / (m * g)
    roots = np.roots([eps * eps, 1.0, 0.0, -1.0])
    c = float(next(r.real for r in roots if abs(r.imag) < 1e-12 and 0.0 < r.real <= 1.0))
    cond = {"wind": {"kind": "constant", "velocity": wind}, "drag": {"rotor": k}}
    res = sim.run(model=borinot, duration=60.0, conditions=cond)
    tilt, z = _steady_tilt(res)
    assert abs(tilt - math.acos(c)) < 1e-3 * math.acos(c), (tilt, math.acos(c))
    assert abs(tilt - math.atan(eps)) > 4e-3 * math.atan(eps)  # the speed scaling shows: not the hover law
    assert np.dot(z[:2], wind[:2]) < 0.0  # leaning into the wind
    assert abs(z[0] * wind[1] - z[1] * wind[0]) < 1e-4 * speed  # in the wind's vertical plane
    f = res.rotor_thrust[-1]
    drag = k * speed * math.cos(tilt) * np.sqrt(f / borinot.rotors.hover_thrust).sum()
    assert abs(drag - m * g * math.sin(tilt)) < 1e-4 * m * g * math.sin(tilt)
    tilt, _ = _steady_tilt(sim.run(model=borinot, duration=60.0, actuation="ideal", conditions=cond))
    assert abs(tilt - math.atan(eps)) < 1e-5, (tilt, math.atan(eps))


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
    ('[[fault]]\nkind = "force"\nknown = true\n', "fault[0].known"),
    ('[[fault]]\nkind = "rotor"\nknown = 1\n', "fault[0].known"),
    ('[[fault]]\nkind = "rotor"\ndetection_delay = 0.1\n', "fault[0].detection_delay"),
    ('[[fault]]\nkind = "rotor"\nknown = true\ndetection_delay = -1\n', "fault[0].detection_delay"),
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
