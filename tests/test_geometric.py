"""``[controller] attitude = "geometric"``: Lee, Leok and McClamroch's SO(3) attitude law (docs/geometric.md).

The Python law (``laws/attitude.py``, ``laws/hierarchy.py``) against the generated C on single steps at
random states, large attitudes included; its errors against their definition on SO(3); its refusals (fail
safe); the paper's scenario with it; and the recovery from a roll of 150 deg, which the paper's law
refuses.  The recovery here flies outside the simulator, whose ZYX plant stops a run at a tilt of 90 deg
(``sim/result.check_state``): :func:`fly` is a plain closed loop over the model's dynamics.  The same
recoveries through ``sim.run`` on the free-flyer plant, and the one from pitch 90 deg and roll 150 deg, are
in ``tests/test_geometric_freeflyer.py``.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amv_codegen.laws import HierarchicalController, Target
from amv_codegen.laws.attitude import (body_rate, desired_attitude, geometric_gains, geometric_moment,
                                      zyx_rotation)
from amv_codegen.laws.hierarchy import STATUS
from amv_codegen.laws.rotations import T_euler, euler_zyx_to_matrix, matrix_to_euler_zyx, skew
from amv_codegen.runtime.model import load_model
from amv_codegen.runtime import loop as compiled_loop
from amv_codegen.sim import run
from amv_codegen.spec.config import ConfigError, ControllerOptions, Gains, Limits, Scenario
from cases import LIMIT_SETS, random_case

pytestmark = pytest.mark.tools("cc")

ROOT = Path(__file__).resolve().parents[1]
GEOMETRIC = ControllerOptions(attitude="geometric")
#: the paper's target (the bundled scenario's)
PAPER_TARGET = Target((0.77587, 0.5, 1.3816), (0.0, 0.0, 0.0))


def _close(a, b, tol=1e-12):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.all(np.abs(a - b) <= tol * np.maximum(1.0, np.abs(b))))


# --------------------------------------------------------------------------- the law on SO(3)


def test_the_measured_attitude_and_body_rate_are_the_zyx_maps():
    rng = np.random.default_rng(11)
    for _ in range(20):
        euler = rng.uniform(-math.pi, math.pi, 3)
        rates = rng.uniform(-2, 2, 3)
        R = euler_zyx_to_matrix(euler)
        assert _close(np.reshape(zyx_rotation(euler), (3, 3)), R, 1e-15)
        assert _close(body_rate(euler, rates), R.T @ T_euler(euler) @ rates, 1e-14)  # Omega = R^T T(phi) dphi


def test_the_attitude_error_is_lees_and_uses_no_euler_angles():
    rng = np.random.default_rng(12)
    J = [1.24, 0.01, -0.02, 0.01, 1.3, 0.03, -0.02, 0.03, 2.48]
    kR, kW = [3.0, 4.0, 5.0], [0.5, 0.6, 0.7]
    for _ in range(20):
        R = euler_zyx_to_matrix(rng.uniform(-math.pi, math.pi, 3))
        Rd = euler_zyx_to_matrix(rng.uniform(-math.pi, math.pi, 3))
        w = rng.uniform(-2, 2, 3)
        E = Rd.T @ R - R.T @ Rd
        e_R = 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])
        assert _close(skew(e_R), 0.5 * E, 1e-15)  # E is skew: vee is well defined
        Jm = np.reshape(J, (3, 3))
        want = -np.array(kR) * e_R - np.array(kW) * w + np.cross(w, Jm @ w)
        got = geometric_moment(R.ravel().tolist(), Rd.ravel().tolist(), w.tolist(), k_R=kR, k_Omega=kW, inertia=J)
        assert _close(got, want, 1e-13)
    # the same attitude written with other Euler angles (yaw + pi, pitch pi - theta, roll + pi): the same error
    a = np.array([0.3, 0.4, 2.6])
    b = np.array([a[0] + math.pi, math.pi - a[1], a[2] - math.pi])
    assert _close(euler_zyx_to_matrix(a), euler_zyx_to_matrix(b), 1e-15)
    Rd = euler_zyx_to_matrix([0.1, 0.0, 0.0]).ravel().tolist()
    ma = geometric_moment(zyx_rotation(a), Rd, [0.0] * 3, k_R=kR, k_Omega=kW, inertia=J)
    mb = geometric_moment(zyx_rotation(b), Rd, [0.0] * 3, k_R=kR, k_Omega=kW, inertia=J)
    assert _close(ma, mb, 1e-14)


def test_the_desired_attitude_has_b3d_along_the_force_and_the_heading_of_the_yaw_reference():
    Rd, clipped = desired_attitude([1.0, -2.0, 19.0], 0.7)
    Rd = np.reshape(Rd, (3, 3))
    assert not clipped and _close(Rd.T @ Rd, np.eye(3), 1e-15) and abs(np.linalg.det(Rd) - 1) < 1e-15
    assert _close(Rd[:, 2], np.array([1.0, -2.0, 19.0]) / math.sqrt(366.0), 1e-15)
    assert abs(Rd[:, 1] @ [math.cos(0.7), math.sin(0.7), 0.0]) < 1e-15  # b2d is normal to b1c
    # the tilt bound puts b3d on its cone; a degenerate force or heading gives no attitude
    Rd, clipped = desired_attitude([10.0, 0.0, 10.0], 0.0, tilt=0.3)
    assert clipped and abs(math.acos(Rd[8]) - 0.3) < 1e-15
    assert desired_attitude([0.0, 0.0, 1e-7], 0.0)[0] is None
    assert desired_attitude([3.0, 0.0, 0.0], 0.0)[0] is None  # b3d along b1c


def test_the_gains_are_the_papers_law_linearised_at_hover():
    k_R, k_W = geometric_gains(Gains(), 9.81)
    # kp_rp (1 + g kp kdd) = 5 (1 + 9.81 * 10 * 1); kp_rp kd_rp = 25; the yaw's -kp, -kp kd
    assert k_R == pytest.approx([495.5, 495.5, 3.0]) and k_W == pytest.approx([25.0, 25.0, 0.03])


def test_on_a_bare_quadrotor_it_is_the_papers_law_to_first_order_at_hover(tmp_path):
    # arm0: no arm, B at the CoM, so the paper's exact kdd loop and the rigid-body closed form coincide
    subprocess.run([sys.executable, "-m", "derive", str(ROOT / "tests" / "models" / "arm0.toml"), "--out",
                    str(tmp_path), "--quiet"], check=True, cwd=ROOT, capture_output=True)
    m = load_model(tmp_path / "arm0")
    chi0 = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    p, R = m.ee_pose(chi0)
    target = Target(tuple(p), tuple(matrix_to_euler_zyx(R)))
    hover = np.array([m.total_mass * m.gravity_accel, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(13)
    for _ in range(5):
        d_chi, d_rate = rng.uniform(-1e-6, 1e-6, 6), rng.uniform(-1e-6, 1e-6, 6)
        got = []
        for attitude in ("paper", "geometric"):
            c = HierarchicalController(m, Gains(), dt=1e-3, limits=Limits(), options=ControllerOptions(attitude=attitude))
            c.reset(chi0)
            got.append(c.step(chi0 + d_chi, d_rate, target=target).commands - hover)
        scale = np.abs(got[0]).max()
        assert scale > 1e-7 and np.abs(got[1] - got[0]).max() < 1e-4 * scale, got  # second order: ~1e-6 relative


# --------------------------------------------------------------------------- Python = C


def _large_attitude_case(rng, n):
    chi, dchi, gamma_r, target = random_case(rng, n)
    chi[4] = rng.uniform(-1.4, 1.4)  # pitch within the ZYX chart
    chi[5] = rng.uniform(-math.pi, math.pi)  # any roll: upside down included
    dchi[3:6] = rng.uniform(-3, 3, 3)
    return chi, dchi, gamma_r, target


@pytest.mark.parametrize("limits", sorted(LIMIT_SETS))
@pytest.mark.parametrize("reference_rates", [False, True])
def test_single_steps_match_python_at_random_attitudes(model, limits, reference_rates):
    rng = np.random.default_rng(2025 + len(limits) + 3 * reference_rates)
    lim = LIMIT_SETS[limits]
    opts = ControllerOptions(attitude="geometric", reference_rates=reference_rates, gravity_compensation=True)
    py = HierarchicalController(model, Gains(), dt=1e-3, limits=lim, options=opts)
    cc = compiled_loop.CompiledController(model, Gains(), dt=1e-3, limits=lim, options=opts)
    upside_down = n_sat = 0
    for i in range(40):
        chi, dchi, gamma_r, target = _large_attitude_case(rng, model.n_joints)
        upside_down += math.cos(chi[4]) * math.cos(chi[5]) < 0.0
        ints = rng.uniform(-0.5, 0.5, 4)
        for ctrl in (py, cc):
            st = ctrl.reset(chi)
            st.gamma_r = gamma_r.copy()
            st.int_xy = ints[:2].copy()
            st.int_z, st.int_yaw = float(ints[2]), float(ints[3])
        for _ in range(2):  # two consecutive periods: the state carries over
            op = py.step(chi, dchi, target=target)
            oc = cc.step(chi, dchi, target=target)
            assert op.status == oc.status == 0
            for name in ("commands", "gamma_r", "demand", "base_accel", "ddchi"):
                assert _close(getattr(oc, name), getattr(op, name)), (i, name, getattr(oc, name), getattr(op, name))
            assert oc.saturated == op.saturated and sorted(oc.saturation) == sorted(op.saturation)
            sp, sc = py.state, cc.state
            assert _close(sc.gamma_r, sp.gamma_r) and _close(sc.int_xy, sp.int_xy) and sc.steps == sp.steps
            assert _close(sc.int_z, sp.int_z) and _close(sc.int_yaw, sp.int_yaw)
            n_sat += op.saturated
            chi = chi + 1e-3 * dchi
    assert upside_down > 5  # tilts beyond 90 deg, which the paper's law refuses, were flown
    if limits != "none":
        assert n_sat > 0


def test_the_paper_scenario_flies_the_same_in_c_and_python_and_converges(model):
    rc = run(model=model, duration=3.0, options=GEOMETRIC)
    rp = run(model=model, duration=3.0, options=GEOMETRIC, backend="python")
    assert rc.status == rp.status == "ok"
    assert np.abs(rc.chi - rp.chi).max() < 1e-12 and np.abs(rc.thrust - rp.thrust).max() < 1e-9
    paper = run(model=model, duration=3.0)
    assert np.abs(rc.chi - paper.chi).max() > 1e-5  # a different law
    full = run(model=model, options=GEOMETRIC)  # 120 s in C
    s = full.summary()
    # measured: 0.80 mm at 120 s, under 1 cm from 62.73 s (the paper's law: 0.80 mm, 62.73 s)
    assert full.status == "ok" and s["final_ee_pos_err_norm_m"] < 1e-3 and s["time_below_1cm_s"] < 65.0


# --------------------------------------------------------------------------- fail safe


@pytest.mark.parametrize("backend", ["python", "c"])
def test_a_degenerate_desired_force_returns_the_safe_command_and_keeps_the_state(model, backend):
    # at the reference height, rising at the speed for which the z loop asks for free fall (a_z = -g):
    # kp_z (0 - kd_z v_z) / (m_total + kp_z kdd_z) = -g, so F_d = 0 and b3d is undefined
    g, z = model.gravity_accel, Gains().z
    v_z = g * (model.total_mass + z.kp * z.kdd) / (z.kp * z.kd)
    cls = HierarchicalController if backend == "python" else compiled_loop.CompiledController
    ctrl = cls(model, Gains(), dt=1e-3, limits=Limits(), options=GEOMETRIC)
    chi = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0] + [0.0] * model.n_joints)
    dchi = np.zeros_like(chi)
    dchi[2] = v_z
    ctrl.reset(chi)
    before = ctrl.state.copy()
    out = ctrl.step(chi, dchi, target=PAPER_TARGET)
    assert out.status == STATUS["no_thrust_direction"] == 3
    assert out.commands.tolist() == [model.total_mass * g] + [0.0] * (3 + model.n_joints)  # hover, no moment
    st = ctrl.state
    assert st.steps == before.steps and np.array_equal(st.int_xy, before.int_xy) and st.int_z == before.int_z
    assert np.array_equal(st.gamma_r, before.gamma_r)
    dchi[2] = 0.99 * v_z  # a little slower: a thrust axis again
    assert ctrl.step(chi, dchi, target=PAPER_TARGET).status == 0


@pytest.mark.parametrize("backend", ["python", "c"])
def test_non_finite_input_is_refused_and_any_tilt_is_accepted(model, backend):
    cls = HierarchicalController if backend == "python" else compiled_loop.CompiledController
    ctrl = cls(model, Gains(), dt=1e-3, options=GEOMETRIC)
    chi = np.array([0.0, 0.0, 2.0, 0.0, 0.0, math.radians(150)] + [0.0] * model.n_joints)
    assert ctrl.step(chi, np.zeros_like(chi), target=PAPER_TARGET).status == 0  # upside down: flown
    bad = chi.copy()
    bad[5] = math.nan
    out = ctrl.step(bad, np.zeros_like(chi), target=PAPER_TARGET)
    assert out.status == STATUS["bad_measurement"] and np.all(np.isfinite(out.commands))
    paper = cls(model, Gains(), dt=1e-3)
    assert paper.step(chi, np.zeros_like(chi), target=PAPER_TARGET).status == STATUS["bad_measurement"]


# --------------------------------------------------------------------------- recovery


def fly(model, chi0, *, options, duration, dt=1e-3, target=PAPER_TARGET, dchi0=None, controller=None):
    """The closed loop at ``dt`` from ``chi0`` (any attitude ZYX represents), semi-implicit Euler on ZYX.

    The C controller (or ``controller``) gives the commands and, in ``ddchi``, the model's forward dynamics
    under them at the measured state, which is what the ideal plant integrates.  No tilt stop (the
    simulator's ZYX plant has one).  Returns the EE position error (m) every 10 periods and the
    statuses seen.
    """
    ctrl = controller if controller is not None else compiled_loop.CompiledController(model, Gains(), dt=dt,
                                                                                      options=options)
    chi = np.array(chi0, dtype=float)
    dchi = np.zeros_like(chi) if dchi0 is None else np.array(dchi0, dtype=float)
    ctrl.reset(chi)
    errors, statuses = [], set()
    p_ed = np.asarray(target.position)
    for k in range(int(round(duration / dt))):
        out = ctrl.step(chi, dchi, target=target)
        statuses.add(out.status)
        if out.status:
            break
        dchi = dchi + dt * out.ddchi
        chi = chi + dt * dchi
        if k % 10 == 9:
            errors.append(float(np.linalg.norm(model.ee_pose(chi)[0] - p_ed)))
            if not (errors[-1] < 1e3):
                break
    return np.array(errors), statuses


def _start(model, roll_deg, pitch_deg=0.0):
    return [0.0, 0.0, 2.0, 0.0, math.radians(pitch_deg), math.radians(roll_deg)] + [0.0] * model.n_joints


def test_python_and_c_recover_alike_from_a_roll_of_150_deg(model):
    chi0 = _start(model, 150.0)
    e_c, s_c = fly(model, chi0, options=GEOMETRIC, duration=1.5)
    py = HierarchicalController(model, Gains(), dt=1e-3, options=GEOMETRIC)
    e_p, s_p = fly(model, chi0, options=GEOMETRIC, duration=1.5, controller=py)
    assert s_c == s_p == {0} and len(e_c) == len(e_p) == 150
    assert np.abs(e_c - e_p).max() < 1e-10


def test_the_geometric_law_recovers_from_a_roll_of_150_deg_where_the_papers_refuses(model):
    # the paper's law: the measurement is refused at once (tilt >= 90 deg), so it never acts
    e, statuses = fly(model, _start(model, 150.0), options=ControllerOptions(), duration=0.01)
    assert statuses == {STATUS["bad_measurement"]} and len(e) == 0
    # and even from a roll of 60 deg, which it accepts, the paper's law loses the vehicle in the simulator
    # (measured: diverged at t = 71.8 s; from 30 deg it converges, under 1 cm from 100 s), the geometric
    # law converges from there as from hover (under 1 cm from 63.1 s)
    scn = Scenario(duration=80.0, base_euler0=(0.0, 0.0, math.radians(60.0)))
    assert run(scn, model=model).status == "diverged"
    assert run(scn, model=model, options=GEOMETRIC).summary()["time_below_1cm_s"] < 65.0
    e, statuses = fly(model, _start(model, 150.0), options=GEOMETRIC, duration=100.0)
    assert statuses == {0} and len(e) == 10000 and np.all(np.isfinite(e))
    below = np.nonzero(e >= 0.01)[0]
    t_1cm = (below[-1] + 1) * 0.01
    # measured: under 1 cm from 62.6 s on (the paper's scenario from hover: 62.7 s), 0.9 mm at 120 s
    assert e[-1] < 0.01 and t_1cm < 80.0 and e.max() < 1.5


def test_the_stability_analysis_refuses_the_geometric_law_in_one_line(model):
    from amv_codegen.analysis.stability import ClosedLoopCasadi

    with pytest.raises(ConfigError, match=r"field 'controller.attitude' = 'geometric': the stability analysis"):
        ClosedLoopCasadi(model, target=PAPER_TARGET, options=GEOMETRIC)
