"""Each control law of the paper (eqs. 10-15) on hand-computed cases, and the exact kdd loop."""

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

from amv_codegen.spec.config import ControllerOptions, Gains, Limits, XYGains, ZGains
from amv_codegen.laws import HierarchicalController, Target, body_yaw_rate, clik_rate, damped_pinv, gamma_from_chi, joint_pd, roll_pitch_pd, to_heading_frame, xy_accel_sensitivity, xy_pid, yaw_moment, yaw_pid, z_pid
from amv_codegen.laws.clik import chi_from_gamma
from amv_codegen.laws.rotations import T_A, euler_zyx_to_matrix, matrix_to_euler_zyx

PAPER = Gains()
XY = PAPER.xy


def hover_state(model, z=2.0):
    chi = np.zeros(model.nq)
    chi[2] = z
    return chi, np.zeros(model.nq)


# --------------------------------------------------------------------------- eq. (13)


def test_positive_x_error_gives_positive_pitch_demand():
    theta_d, phi_d = xy_pid((0.1, 0.0), (0.0, 0.0), velocity_h=(0.0, 0.0), accel_h=(0.0, 0.0),
                            kp=XY.kp, ki=XY.ki, kd=XY.kd, kdd=XY.kdd)
    assert theta_d == pytest.approx(10.0 * 0.1)  # kp_x * e_x
    assert phi_d == 0.0


def test_positive_y_error_gives_negative_roll_demand():
    # R = Rz Ry Rx: a positive roll tilts the thrust towards -y, hence kp_y = -10.
    theta_d, phi_d = xy_pid((0.0, 0.1), (0.0, 0.0), velocity_h=(0.0, 0.0), accel_h=(0.0, 0.0),
                            kp=XY.kp, ki=XY.ki, kd=XY.kd, kdd=XY.kdd)
    assert theta_d == 0.0
    assert phi_d == pytest.approx(-10.0 * 0.1)
    thrust_dir = euler_zyx_to_matrix([0.0, 0.0, phi_d])[:, 2]
    assert thrust_dir[1] > 0.0  # the roll demand pushes towards +y


def test_xy_pid_all_terms_hand_computed():
    # theta* = kp (e + ki I - kd v - kdd a) = 10 (0.2 + 0.1*0.5 - 7*0.03 - 1*0.04) = 0.0
    # phi*   = -10 (-0.1 + 0.1*(-1) - 7*(-0.02) - 1*0.01) = 0.7
    th, ph = xy_pid((0.2, -0.1), (0.5, -1.0), velocity_h=(0.03, -0.02), accel_h=(0.04, 0.01),
                    kp=XY.kp, ki=XY.ki, kd=XY.kd, kdd=XY.kdd)
    assert th == pytest.approx(10.0 * (0.2 + 0.05 - 0.21 - 0.04), abs=1e-15)
    assert ph == pytest.approx(-10.0 * (-0.1 - 0.1 + 0.14 - 0.01))


def test_heading_frame_rotation():
    # Rz(psi)^T: at psi = 90 deg a world +x error is the heading frame's -y.
    ex, ey = to_heading_frame(math.pi / 2, (1.0, 0.0))
    assert ex == pytest.approx(0.0, abs=1e-15) and ey == pytest.approx(-1.0)
    ex, ey = to_heading_frame(0.3, (0.4, -0.2))
    R = euler_zyx_to_matrix([0.3, 0.0, 0.0])
    assert np.allclose([ex, ey], (R.T @ [0.4, -0.2, 0.0])[:2])


def test_xy_accel_sensitivity_is_minus_kp_kdd_in_heading_frame():
    psi = 0.4
    S = np.array(xy_accel_sensitivity(psi, kp=XY.kp, kdd=XY.kdd))
    a = np.array([0.3, -0.7, 2.0])
    ah = to_heading_frame(psi, a)
    base = xy_pid((0.1, 0.2), (0.0, 0.0), velocity_h=(0.0, 0.0), accel_h=(0.0, 0.0), kp=XY.kp, ki=XY.ki,
                  kd=XY.kd, kdd=XY.kdd)
    full = xy_pid((0.1, 0.2), (0.0, 0.0), velocity_h=(0.0, 0.0), accel_h=ah, kp=XY.kp, ki=XY.ki, kd=XY.kd,
                  kdd=XY.kdd)
    assert np.allclose(np.array(full) - np.array(base), S @ a, atol=1e-14)


# --------------------------------------------------------------------------- eq. (14)


def test_z_pid_gravity_feed_forward_and_terms():
    zg = PAPER.z
    kw = dict(kp=zg.kp, ki=zg.ki, kd=zg.kd, kdd=zg.kdd, m_total=2.11, g=9.81)
    assert z_pid(0.0, 0.0, velocity=0.0, accel=0.0, **kw) == pytest.approx(2.11 * 9.81)
    # 20.6991 + 10 (0.1 + 0.1*0.2 - 5*0.01 - 1*0.05) = 20.6991 + 0.2
    assert z_pid(0.1, 0.2, velocity=0.01, accel=0.05, **kw) == pytest.approx(20.6991 + 0.2)
    assert z_pid(0.1, 0.0, velocity=0.0, accel=0.0, **kw) > 2.11 * 9.81  # below the reference: climb


# --------------------------------------------------------------------------- eqs. (11), (12)


def test_roll_pitch_pd_hand_computed():
    rp = PAPER.roll_pitch
    # 5 ((0.1 - 0.02) - 5 * 0.01) = 0.15
    assert roll_pitch_pd(0.1, 0.02, rate=0.01, kp=rp.kp, kd=rp.kd) == pytest.approx(0.15)
    # a positive pitch demand gives a positive tau_y
    assert roll_pitch_pd(0.1, 0.0, rate=0.0, kp=rp.kp, kd=rp.kd) > 0.0


def test_yaw_sign_convention():
    yg = PAPER.yaw
    # positive yaw error: U_yaw = kp eps = -3 * 0.1, tau_z = -U_yaw = +0.3 (turn towards the reference)
    u = yaw_pid(0.1, 0.0, body_rate=0.0, kp=yg.kp, ki=yg.ki, kd=yg.kd)
    assert u == pytest.approx(-0.3)
    assert yaw_moment(u) == pytest.approx(0.3)
    # integral and derivative: -3 (0 + 0.001 * 2 - 0.01 * 0.5)
    assert yaw_pid(0.0, 2.0, body_rate=0.5, kp=yg.kp, ki=yg.ki, kd=yg.kd) == pytest.approx(-3.0 * (0.002 - 0.005))
    # a positive body yaw rate gives a negative tau_z: damping
    assert yaw_moment(yaw_pid(0.0, 0.0, body_rate=1.0, kp=yg.kp, ki=yg.ki, kd=yg.kd)) == pytest.approx(-0.03)


def test_yaw_moment_accelerates_yaw_towards_reference(model):
    chi, dchi = hover_state(model)
    yg = PAPER.yaw
    tau_z = yaw_moment(yaw_pid(0.1, 0.0, body_rate=0.0, kp=yg.kp, ki=yg.ki, kd=yg.kd))
    u = model.generalized_force(chi, model.total_mass * model.gravity_accel, [0.0, 0.0, tau_z], np.zeros(model.n_joints))
    dd = model.forward_dynamics(chi, dchi, u)
    assert dd[3] > 0.0  # psi* - psi > 0 -> psi accelerates upwards


def test_body_yaw_rate():
    assert body_yaw_rate([0.3, 0.0, 0.0], [0.7, 0.0, 0.0]) == pytest.approx(0.7)
    phi_b = np.array([0.2, 0.3, -0.4])
    dphi = np.array([0.5, -0.2, 0.1])
    omega_body = euler_zyx_to_matrix(phi_b).T @ (T_A(phi_b)[3:, 3:] @ dphi)
    assert body_yaw_rate(phi_b, dphi) == pytest.approx(omega_body[2])


# --------------------------------------------------------------------------- eq. (15)


def test_joint_pd_hand_computed_and_gravity_compensation():
    jg = PAPER.joint
    # 1 * (50 * 0.01 - 0.1 * 0.2) = 0.48 ; 1 * (50 * (-0.02) - 0.1 * 0) = -1.0
    tau = joint_pd([0.01, -0.02], [0.0, 0.0], dq=[0.2, 0.0], kp=jg.kp, kp1=jg.kp1, kd=jg.kd)
    assert np.allclose(tau, [0.48, -1.0])
    tau_g = joint_pd([0.01, -0.02], [0.0, 0.0], dq=[0.2, 0.0], kp=jg.kp, kp1=jg.kp1, kd=jg.kd, gravity=[-0.14, 0.0])
    assert np.allclose(tau_g, [0.34, -1.0])
    assert joint_pd([], [], dq=[], kp=1.0, kp1=1.0, kd=1.0).shape == (0,)


def test_joint_sag_without_gravity_compensation_is_about_2_9_mrad(model):
    # Steady state of (15) under the shoulder's gravity load: q* - q = g_1 / (kp kp1)
    chi, _ = hover_state(model)
    g1 = model.gravity(chi)[6]
    sag = -g1 / (PAPER.joint.kp * PAPER.joint.kp1)
    assert sag == pytest.approx(2.87e-3, rel=0.02)  # the EE pitch residual without gravity compensation (a regression pin)


# --------------------------------------------------------------------------- eq. (10)


def test_damped_pinv_is_pinv_above_threshold():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(6, 6))
    Ji, active, s_min = damped_pinv(J, threshold=1e-3, damping=1e-2)
    assert not active
    assert np.allclose(Ji, np.linalg.pinv(J))
    s_true = np.linalg.svd(J, compute_uv=False)[-1]
    # the square fast path returns 1/||J^-1||_F: below s_min, above s_min / sqrt(6)
    assert s_true / np.sqrt(6) * (1 - 1e-12) <= s_min <= s_true * (1 + 1e-12)
    J8 = rng.normal(size=(6, 8))  # redundant arm: minimum-norm pseudo-inverse
    Ji8, active8, s8 = damped_pinv(J8)
    assert not active8 and np.allclose(Ji8, np.linalg.pinv(J8))
    assert s8 == pytest.approx(np.linalg.svd(J8, compute_uv=False)[-1])


def test_damped_pinv_switches_to_dls_below_threshold():
    rng = np.random.default_rng(2)
    U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    eps, lam = 1e-3, 1e-2
    for s_last in (5e-4, 0.0):
        s = np.array([2.0, 1.5, 1.0, 0.7, 0.3, s_last])
        J = U @ np.diag(s) @ V.T
        Ji, active, s_min = damped_pinv(J, threshold=eps, damping=lam)
        assert active
        assert s_min == pytest.approx(s_last, abs=1e-12)
        lam2 = lam**2 * (1.0 - (s_last / eps) ** 2)
        expected = V @ np.diag(s / (s**2 + lam2)) @ U.T
        assert np.allclose(Ji, expected, atol=1e-9)
        assert np.all(np.isfinite(Ji))
    # continuous at the switch: just below the threshold the DLS is the pseudo-inverse
    s = np.array([2.0, 1.5, 1.0, 0.7, 0.3, eps * (1 - 1e-9)])
    J = U @ np.diag(s) @ V.T
    Ji, active, _ = damped_pinv(J, threshold=eps, damping=lam)
    assert active and np.allclose(Ji, np.linalg.pinv(J), rtol=1e-5)


def test_clik_zero_error_zero_rate(model):
    chi, _ = hover_state(model)
    p, R = model.ee_pose(chi)
    x_ed = np.concatenate((p, matrix_to_euler_zyx(R)))
    res = clik_rate(model, gamma_from_chi(chi), sigma_b=chi[4:6], dsigma_b=[0.0, 0.0], x_ed=x_ed)
    assert not res.dls_active
    assert np.allclose(res.dgamma_r, 0.0, atol=1e-14)


def test_clik_rate_solves_eq_10(model):
    rng = np.random.default_rng(3)
    chi = np.array([0.1, -0.2, 2.0, 0.2, 0.05, -0.03, 0.3, -0.4])
    gamma = gamma_from_chi(chi)
    dsig = rng.normal(size=2) * 0.1
    k = np.array([1.0, 2.0, 0.5, 1.0, 1.5, 3.0])
    x_ed = np.array([0.5, 0.3, 1.8, 0.1, -0.1, 0.2])
    res = clik_rate(model, gamma, sigma_b=chi[4:6], dsigma_b=dsig, x_ed=x_ed, k=k)
    J_g, J_s = model.jacobians(chi)
    p, R = model.ee_pose(chi)
    phi_e = matrix_to_euler_zyx(R)
    e = x_ed - np.concatenate((p, phi_e))
    assert np.allclose(res.error, e)
    # J_gamma dgamma_r + J_sigma dsigma_b = T_A(phi_er) K e  (J_gamma square and invertible here)
    assert np.allclose(J_g @ res.dgamma_r + J_s @ dsig, T_A(phi_e) @ (k * e), atol=1e-12)


def test_clik_flags_dls_at_singularity(model):
    # shoulder at 90 deg: the wrist roll axis is vertical, parallel to yaw -> J_gamma rank 5
    chi, _ = hover_state(model)
    chi[6] = math.pi / 2
    J_g, _ = model.jacobians(chi)
    assert np.linalg.svd(J_g, compute_uv=False)[-1] < 1e-12
    res = clik_rate(model, gamma_from_chi(chi), sigma_b=chi[4:6], dsigma_b=[0.0, 0.0],
                    x_ed=[1.0, 0.0, 1.5, 0.0, 0.0, 0.0])
    assert res.dls_active
    assert np.all(np.isfinite(res.dgamma_r))
    assert np.abs(res.dgamma_r).max() < 1.0 / (2 * 1e-2) * np.linalg.norm(T_A(np.zeros(3)) @ res.error) + 1e-9


def test_chi_gamma_round_trip():
    chi = np.arange(8.0)
    assert np.array_equal(chi_from_gamma(gamma_from_chi(chi), chi[4:6]), chi)


# --------------------------------------------------------------------------- hierarchy


def perturbed_state(model, seed=4):
    rng = np.random.default_rng(seed)
    chi = np.array([0.05, -0.03, 1.9, 0.02, 0.01, -0.015, 0.05, -0.04]) + rng.normal(size=8) * 1e-3
    dchi = rng.normal(size=8) * 0.005
    return chi, dchi


def test_kdd_acceleration_is_forward_dynamics_of_its_commands(model):
    chi, dchi = perturbed_state(model)
    ctrl = HierarchicalController(model, dt=1e-3, limits=Limits())
    ctrl.reset(chi + 0.02)  # gamma_r away from chi: nonzero errors and a large acceleration
    out = ctrl.step(chi, dchi, target=Target((0.8, 0.5, 1.4), (0.0, 0.0, 0.0)))
    u = model.input_matrix(chi) @ out.commands
    dd = model.forward_dynamics(chi, dchi, u)
    assert np.linalg.norm(out.base_accel) > 0.1
    assert np.allclose(out.ddchi, dd, rtol=1e-10, atol=1e-10)
    assert np.allclose(out.base_accel, dd[:3], rtol=1e-10, atol=1e-10)


def test_hierarchy_commands_equal_laws_at_solved_acceleration(model):
    chi, dchi = perturbed_state(model, seed=5)
    dt = 1e-3
    ctrl = HierarchicalController(model, dt=dt, limits=Limits())
    ctrl.reset(chi)
    st = ctrl.state
    st.gamma_r = gamma_from_chi(chi) + np.array([0.03, -0.02, 0.01, 0.004, 0.01, -0.02])
    st.int_xy[:] = [0.2, -0.1]
    st.int_z, st.int_yaw = 0.05, -0.3
    g0 = st.gamma_r.copy()
    ints0 = (st.int_xy.copy(), st.int_z, st.int_yaw)
    out = ctrl.step(chi, dchi, target=Target((0.8, 0.5, 1.4), (0.0, 0.0, 0.0)))
    a = out.base_accel
    psi, theta, roll = chi[3:6]
    # integrals: updated first, by error * dt, and used in this period
    e_h = to_heading_frame(psi, g0[:2] - chi[:2])
    int_xy = ints0[0] + np.array(e_h) * dt
    int_z = ints0[1] + (g0[2] - chi[2]) * dt
    int_yaw = ints0[2] + (g0[3] - psi) * dt
    assert np.allclose(st.int_xy, int_xy) and st.int_z == pytest.approx(int_z) and st.int_yaw == pytest.approx(int_yaw)
    th_d, ph_d = xy_pid(e_h, int_xy, velocity_h=to_heading_frame(psi, dchi[:2]), accel_h=to_heading_frame(psi, a),
                        kp=XY.kp, ki=XY.ki, kd=XY.kd, kdd=XY.kdd)
    zg, rp, yg, jg = PAPER.z, PAPER.roll_pitch, PAPER.yaw, PAPER.joint
    T = z_pid(g0[2] - chi[2], int_z, velocity=dchi[2], accel=a[2], kp=zg.kp, ki=zg.ki, kd=zg.kd, kdd=zg.kdd,
              m_total=model.total_mass, g=model.gravity_accel)
    tx = roll_pitch_pd(ph_d, roll, rate=dchi[5], kp=rp.kp, kd=rp.kd)
    ty = roll_pitch_pd(th_d, theta, rate=dchi[4], kp=rp.kp, kd=rp.kd)
    tz = yaw_moment(yaw_pid(g0[3] - psi, int_yaw, body_rate=body_yaw_rate(chi[3:6], dchi[3:6]),
                            kp=yg.kp, ki=yg.ki, kd=yg.kd))
    tq = joint_pd(g0[4:], chi[6:], dq=dchi[6:], kp=jg.kp, kp1=jg.kp1, kd=jg.kd)
    assert np.allclose(out.commands, np.concatenate(([T, tx, ty, tz], tq)), rtol=1e-12, atol=1e-12)
    assert out.demand == pytest.approx((th_d, ph_d))
    # CLIK: the period used gamma_r at its start, and gamma_r advanced by forward Euler
    assert np.array_equal(out.gamma_r, g0)
    ck = clik_rate(model, g0, sigma_b=chi[4:6], dsigma_b=dchi[4:6], x_ed=[0.8, 0.5, 1.4, 0.0, 0.0, 0.0])
    assert np.allclose(st.gamma_r, g0 + dt * ck.dgamma_r, rtol=1e-13, atol=1e-15)
    assert st.steps == 1


def test_kdd_loop_with_zero_kdd_is_plain_law(model):
    chi, dchi = perturbed_state(model, seed=6)
    gains = Gains(xy=XYGains(kdd=(0.0, 0.0)), z=ZGains(kdd=0.0))
    ctrl = HierarchicalController(model, gains, dt=1e-3, limits=Limits())
    ctrl.reset(chi + 0.01)
    out = ctrl.step(chi, dchi, target=Target((0.8, 0.5, 1.4)))
    ctrl2 = HierarchicalController(model, dt=1e-3, limits=Limits())
    ctrl2.reset(chi + 0.01)
    out2 = ctrl2.step(chi, dchi, target=Target((0.8, 0.5, 1.4)))
    # the tau_z, joint torques do not involve the acceleration; thrust and tau_x, tau_y do
    assert np.allclose(out.commands[3:], out2.commands[3:])
    assert not np.allclose(out.commands[:3], out2.commands[:3])
    zg = gains.z
    T_plain = z_pid(0.01, 0.01 * 1e-3, velocity=dchi[2], accel=0.0, kp=zg.kp, ki=zg.ki, kd=zg.kd, kdd=0.0,
                    m_total=model.total_mass, g=model.gravity_accel)
    assert out.commands[0] == pytest.approx(T_plain)


def test_reset_initialises_gamma_r_and_integrals(model):
    chi, dchi = perturbed_state(model)
    ctrl = HierarchicalController(model, dt=1e-3, limits=Limits())
    ctrl.reset(chi + 0.01)
    ctrl.step(chi, dchi, target=Target((0.8, 0.5, 1.4)))
    assert ctrl.state.steps == 1 and ctrl.state.int_z != 0.0
    st = ctrl.reset(chi)
    assert np.array_equal(st.gamma_r, gamma_from_chi(chi))
    assert np.array_equal(st.int_xy, [0.0, 0.0]) and st.int_z == 0.0 and st.int_yaw == 0.0 and st.steps == 0


def test_gravity_compensation_adds_arm_gravity_rows(model):
    chi, dchi = perturbed_state(model, seed=7)
    target = Target((0.8, 0.5, 1.4))
    outs = []
    for on in (False, True):
        ctrl = HierarchicalController(model, dt=1e-3, options=ControllerOptions(gravity_compensation=on), limits=Limits())
        ctrl.reset(chi)
        outs.append(ctrl.step(chi, dchi, target=target))
    assert np.allclose(outs[1].joint_torque - outs[0].joint_torque, model.gravity(chi)[6:], atol=1e-12)


def test_limits_saturate_and_keep_the_loop_exact(model):
    chi, dchi = perturbed_state(model, seed=8)
    target = Target((0.8, 0.5, 1.4))
    free = HierarchicalController(model, dt=1e-3, limits=Limits())
    free.reset(chi + 0.005)
    out_free = free.step(chi, dchi, target=target)
    assert not out_free.saturated
    T_free = out_free.thrust
    lim = Limits(thrust=(0.0, T_free - 1.0), tilt=abs(out_free.demand[0]) * 0.5, body_moment=1e-3, joint_torque=0.01)
    ctrl = HierarchicalController(model, dt=1e-3, limits=lim)
    ctrl.reset(chi + 0.005)
    out = ctrl.step(chi, dchi, target=target)
    assert out.saturated
    assert "thrust" in out.saturation and "tilt_pitch" in out.saturation
    assert out.thrust == pytest.approx(T_free - 1.0)
    assert abs(out.demand[0]) == pytest.approx(lim.tilt)
    assert np.all(np.abs(out.body_moment) <= 1e-3 + 1e-15)
    assert np.all(np.abs(out.joint_torque) <= 0.01 + 1e-15)
    dd = model.forward_dynamics(chi, dchi, model.input_matrix(chi) @ out.commands)
    assert np.allclose(out.ddchi, dd, rtol=1e-10, atol=1e-10)


def test_joint_position_limit_clips_reference(model):
    chi, dchi = hover_state(model)
    ctrl = HierarchicalController(model, dt=1e-3, limits=Limits(joint_position=(-0.01, 0.01)))
    ctrl.reset(chi)
    ctrl.state.gamma_r[4] = 0.5
    out = ctrl.step(chi, dchi, target=Target((2.0, 0.0, 0.5)))
    assert out.saturated and "q*_1" in out.saturation
    assert -0.01 <= ctrl.state.gamma_r[4] <= 0.01
