"""The free-flyer integrators on SE(3) x R^n: the group maps against Pinocchio, the order of convergence
of RKMK4 and the Euler methods, and the ZYX conversions (issue 25)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from amv_codegen.laws import rotations as rot
from amv_codegen.spec.integrators import INTEGRATORS

# A rigid body spinning near its intermediate axis, falling, pushed by a body-fixed force, with one
# joint a damped oscillator: origin at the centre of mass, so v^B' = -w x v + R^T g + f/m,
# I w' = tau - w x I w.
MASS = 1.3
INERTIA = np.diag([0.02, 0.035, 0.05])
FORCE_B = np.array([0.3, -0.2, 15.0])
TORQUE_B = np.array([0.01, -0.02, 0.005])
GRAVITY = np.array([0.0, 0.0, -9.81])
Q0 = np.array([0.1, -0.2, 2.0, *rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([0.3, -0.4, 2.5])), 0.4])
V0 = np.array([0.5, -0.3, 0.2, 0.2, 3.0, -0.4, 0.1])
T_END = 1.0


def body_accel(q, v):
    R = rot.quaternion_to_matrix(q[3:7])
    lin, w = v[:3], v[3:6]
    a = np.empty(7)
    a[:3] = -np.cross(w, lin) + R.T @ GRAVITY + FORCE_B / MASS
    a[3:6] = np.linalg.solve(INERTIA, TORQUE_B - np.cross(w, INERTIA @ w))
    a[6] = -4.0 * q[7] - 0.2 * v[6]
    return a


def embedded_rhs(y):
    """The same motion in the embedding R^3 x R^4 (quaternion) x R x R^7: the reference by classical RK4."""
    q, v = y[:8], y[8:]
    quat = q[3:7]
    dq = np.empty(8)
    dq[:3] = rot.quaternion_to_matrix(quat) @ v[:3]
    dq[3:7] = 0.5 * rot.quaternion_multiply(quat, np.array([*v[3:6], 0.0]))
    dq[7] = v[6]
    return np.concatenate((dq, body_accel(q, v)))


def reference(h=2.5e-4):
    y = np.concatenate((Q0, V0))
    for _ in range(int(round(T_END / h))):
        k1 = embedded_rhs(y)
        k2 = embedded_rhs(y + 0.5 * h * k1)
        k3 = embedded_rhs(y + 0.5 * h * k2)
        k4 = embedded_rhs(y + h * k3)
        y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    y[3:7] /= np.linalg.norm(y[3:7])
    return y[:8], y[8:]


REF = reference()


def lie_error(method, h):
    step = INTEGRATORS[method].lie_step
    q, v = Q0.copy(), V0.copy()
    for _ in range(int(round(T_END / h))):
        q, v = step(body_accel, (q, v), h=h, group=rot.FREEFLYER_GROUP)
    return math.hypot(np.linalg.norm(rot.freeflyer_difference(REF[0], q)), np.linalg.norm(v - REF[1]))


@pytest.mark.parametrize("method, ratio_lo, ratio_hi",
                         [("rk4", 14.0, 18.0), ("euler", 1.7, 2.3), ("semi_implicit_euler", 1.7, 2.3)])
def test_lie_group_error_ratio_when_dt_halves(method, ratio_lo, ratio_hi):
    hs = (0.02, 0.01, 0.005) if method == "rk4" else (0.002, 0.001, 0.0005)
    e = [lie_error(method, h) for h in hs]
    assert ratio_lo < e[0] / e[1] < ratio_hi
    assert ratio_lo < e[1] / e[2] < ratio_hi


def test_rkmk4_keeps_the_quaternion_unit_and_is_rk4_without_rotation():
    q, v = Q0.copy(), V0.copy()
    for _ in range(200):
        q, v = INTEGRATORS["rk4"].lie_step(body_accel, (q, v), h=0.005, group=rot.FREEFLYER_GROUP)
    assert abs(np.linalg.norm(q[3:7]) - 1.0) < 1e-15
    # with omega = 0 held the group is a vector space along the translation: RKMK4 = RK4 on p
    def acc(q, v):
        return np.array([1.0, -2.0, 0.5, 0.0, 0.0, 0.0, -q[7]])
    q0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0])
    v0 = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    q1, v1 = INTEGRATORS["rk4"].lie_step(acc, (q0, v0), h=0.1, group=rot.FREEFLYER_GROUP)
    c1, d1 = INTEGRATORS["rk4"].step(lambda x, dx: np.array([1.0, -2.0, 0.5, -x[3]]),
                                     (np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.1, 0.0, 0.0, 0.0])), h=0.1)
    np.testing.assert_allclose(q1[[0, 1, 2, 7]], c1, rtol=0, atol=1e-15)
    np.testing.assert_allclose(v1[[0, 1, 2, 6]], d1, rtol=0, atol=1e-15)


def _pin_freeflyer_arm():
    m = pin.Model()
    j = m.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    m.addJoint(j, pin.JointModelRY(), pin.SE3.Identity(), "j1")
    return m


def test_integrate_and_difference_equal_pinocchio_on_random_states():
    m = _pin_freeflyer_arm()
    rng = np.random.default_rng(25)
    for _ in range(200):
        pin.seed(int(rng.integers(1 << 30)))
        q = pin.randomConfiguration(m, -np.ones(8), np.ones(8))
        q1 = pin.randomConfiguration(m, -np.ones(8), np.ones(8))
        v = rng.normal(size=7) * 3.0
        for dt in (1.0, 1e-6):
            a, b = pin.integrate(m, q, v * dt), rot.freeflyer_integrate(q, v, dt)
            np.testing.assert_allclose(b[:3], a[:3], rtol=0, atol=1e-13)
            np.testing.assert_allclose(rot.quaternion_to_matrix(b[3:7]), rot.quaternion_to_matrix(a[3:7]),
                                       rtol=0, atol=1e-14)
        np.testing.assert_allclose(rot.freeflyer_difference(q, q1), pin.difference(m, q, q1), rtol=0, atol=1e-12)
        R = pin.Quaternion(q[3:7]).toRotationMatrix()
        np.testing.assert_allclose(rot.quaternion_to_matrix(q[3:7]), R, rtol=0, atol=4e-15)
        np.testing.assert_allclose(rot.quaternion_to_matrix(rot.matrix_to_quaternion(R)), R, rtol=0, atol=4e-15)


def test_zyx_view_round_trips_and_matches_the_euler_rate_map():
    rng = np.random.default_rng(7)
    for _ in range(200):
        chi = np.concatenate((rng.uniform(-3, 3, 3), [rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)],
                              rng.uniform(-1, 1, 2)))
        dchi = rng.normal(size=8)
        q, v = rot.freeflyer_from_zyx(chi, dchi)
        c2, d2 = rot.zyx_from_freeflyer(q, v)
        np.testing.assert_allclose(c2, chi, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d2, dchi, rtol=0, atol=1e-9)
        # world angular velocity: R omega^B = T(eta) deta (eq. 6)
        R = rot.euler_zyx_to_matrix(chi[3:6])
        np.testing.assert_allclose(R @ v[3:6], rot.T_euler(chi[3:6]) @ dchi[3:6], rtol=0, atol=1e-12)


def test_zyx_view_is_finite_at_pitch_90_deg_and_continuous_in_yaw():
    q = np.array([0.0, 0.0, 1.0, *rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([0.2, math.pi / 2, 0.1])), 0.0])
    chi, dchi = rot.zyx_from_freeflyer(q, np.array([0.1, 0.2, 0.3, 1.0, 2.0, 3.0, 0.5]))
    assert np.all(np.isfinite(chi)) and np.all(np.isfinite(dchi))
    assert abs(chi[4] - math.pi / 2) < 1e-7
    # a yaw past pi stays continuous with near=
    q = np.array([0.0, 0.0, 1.0, *rot.matrix_to_quaternion(rot.euler_zyx_to_matrix([3.3, 0.1, -0.2])), 0.0])
    chi, _ = rot.zyx_from_freeflyer(q, np.zeros(7), near=np.array([0, 0, 0, 3.2, 0.1, -0.2, 0.0]))
    assert abs(chi[3] - 3.3) < 1e-12
    chi, _ = rot.zyx_from_freeflyer(q, np.zeros(7))
    assert abs(chi[3] - (3.3 - 2 * math.pi)) < 1e-12
