"""ZYX Euler angles and the maps of eq. (5)-(6) (numpy, CONVENTIONS.md); the free-flyer base's group
(SE(3) x R^n, Pinocchio's FreeFlyer conventions) and its conversions to and from the ZYX view.

``phi = [psi, theta, phi]`` (yaw, pitch, roll); ``R = Rz(psi) Ry(theta) Rx(phi)``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["euler_zyx_to_matrix", "matrix_to_euler_zyx", "T_euler", "T_A", "wrap_angle", "skew",
           "quaternion_to_matrix", "matrix_to_quaternion", "quaternion_multiply", "quaternion_exp",
           "freeflyer_integrate", "freeflyer_difference", "freeflyer_bracket", "freeflyer_dexpinv", "FreeFlyerGroup",
           "FREEFLYER_GROUP", "euler_rate_matrix_body", "freeflyer_accel_from_zyx", "MIN_COS_PITCH_REUSE", "zyx_from_freeflyer", "freeflyer_from_zyx", "MIN_COS_PITCH", "GIMBAL_COS_PITCH",
           "GIMBAL_HOLD_YAW"]


def euler_zyx_to_matrix(phi) -> np.ndarray:
    """Rotation matrix of ZYX angles.

    Parameters
    ----------
    phi : array_like, shape (3,)
        ``[psi, theta, phi]`` in rad.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        ``Rz(psi) @ Ry(theta) @ Rx(phi)``.
    """
    psi, theta, roll = (float(v) for v in phi)
    cs, ss = math.cos(psi), math.sin(psi)
    ct, st = math.cos(theta), math.sin(theta)
    cr, sr = math.cos(roll), math.sin(roll)
    return np.array(
        [
            [cs * ct, cs * st * sr - ss * cr, cs * st * cr + ss * sr],
            [ss * ct, ss * st * sr + cs * cr, ss * st * cr - cs * sr],
            [-st, ct * sr, ct * cr],
        ]
    )


def matrix_to_euler_zyx(R) -> np.ndarray:
    """ZYX angles ``[psi, theta, phi]`` (rad) of a rotation matrix, theta in [-pi/2, pi/2]."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"R must have shape (3, 3), got {R.shape}")
    theta = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    psi = math.atan2(R[1, 0], R[0, 0])
    roll = math.atan2(R[2, 1], R[2, 2])
    return np.array([psi, theta, roll])


def T_euler(phi) -> np.ndarray:
    """Eq. (6): world angular velocity ``omega = T(phi) @ dphi`` for ZYX angles, shape (3, 3)."""
    psi, theta = float(phi[0]), float(phi[1])
    cs, ss, ct, st = math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta)
    return np.array([[0.0, -ss, cs * ct], [0.0, cs, ss * ct], [1.0, 0.0, -st]])


def T_A(phi) -> np.ndarray:
    """Eq. (5): ``blockdiag(I3, T(phi))``, shape (6, 6)."""
    out = np.eye(6)
    out[3:, 3:] = T_euler(phi)
    return out


def wrap_angle(a):
    """Wrap angles (rad) to (-pi, pi]; works elementwise on arrays.

    Angles already inside (-pi, pi) are returned exactly (the shift by pi
    would round small ones), and without the slow floating-point modulo when
    all are (the common case of logged errors).
    """
    a = np.asarray(a, dtype=float)
    inside = np.abs(a) < np.pi
    if inside.all():
        return a.copy() if a.ndim else float(a)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    w = np.where(w == -np.pi, np.pi, w)
    w = np.where(inside, a, w)
    return w if w.ndim else float(w)


def skew(v) -> np.ndarray:
    """``S(v)`` with ``S(v) @ w = v x w``, shape (3, 3)."""
    x, y, z = (float(c) for c in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


# --------------------------------------------------------------------------- the free-flyer base (issue 25)
# Pinocchio's JointModelFreeFlyer: q = [p (3, world); quaternion [qx, qy, qz, qw] (R_b); joints (n)],
# v = [v^B (3, linear velocity of B's origin in B); omega^B (3, in B); dq (n)].  The group is
# SE(3) x R^n with the body (right) trivialisation: dq/dt = q . v^ (docs/conventions.md).

#: Below this |cos(theta)| the Euler-rate map of :func:`zyx_from_freeflyer` is singular (pitch +-90 deg):
#: the rates are computed with cos(theta) held at this magnitude (finite, documented, never NaN).
MIN_COS_PITCH = 1e-9

#: Below this ``cos(theta) = hypot(R[0, 0], R[1, 0])`` the ZYX view of :func:`zyx_from_freeflyer` is near the
#: gimbal lock, where ``asin(-R[2, 0])`` loses ``cos(theta)`` and ``atan2(R[2, 1], R[2, 2])`` of rounding-level
#: entries gives a roll that does not rebuild ``R`` (0.068 of R's entries at pitch 90 deg and roll 150 deg): there
#: the pitch is ``atan2(-R[2, 0], cos(theta))`` and the roll is solved from ``R`` for the yaw, so
#: ``Rz(psi) Ry(theta) Rx(phi) = R`` to rounding.
GIMBAL_COS_PITCH = 1e-6

#: Below this ``cos(theta)`` the yaw ``atan2(R[1, 0], R[0, 0])`` is rounding noise: the view keeps the previous
#: yaw (``near``; 0 without one), which moves ``R`` by at most ``2 cos(theta)``.
GIMBAL_HOLD_YAW = 1e-12


def quaternion_to_matrix(quat) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``[qx, qy, qz, qw]`` (Hamilton, as Eigen and Pinocchio), shape (3, 3).

    The quaternion is normalised first (a drift of 1e-16 per step does not accumulate in R).
    """
    x, y, z, w = (float(c) for c in quat)
    s = 1.0 / math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x * s, y * s, z * s, w * s
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(R) -> np.ndarray:
    """The unit quaternion ``[qx, qy, qz, qw]`` of a rotation matrix, ``qw >= 0`` (Shepperd's method), shape (4,)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    # the largest of 4 w^2, 4 x^2, 4 y^2, 4 z^2 is divided by: no cancellation near 180 deg
    if tr >= max(R[0, 0], R[1, 1], R[2, 2]):
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        q = np.array([0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s])
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 0.0))
        q = np.array([(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s])
    else:
        s = 2.0 * math.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 0.0))
        q = np.array([(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0.0 else q


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a b`` of quaternions ``[x, y, z, w]`` (``R(a b) = R(a) R(b)``), shape (4,)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def quaternion_exp(omega) -> np.ndarray:
    """The unit quaternion of the rotation vector ``omega`` (rad): ``R = exp(S(omega))``, shape (4,).

    ``sin(|omega|/2) / |omega|`` by its Taylor series below ``|omega| = 1e-4`` (exact to 1e-17).
    """
    wx, wy, wz = (float(c) for c in omega)
    t2 = wx * wx + wy * wy + wz * wz
    if t2 < 1e-8:
        k = 0.5 - t2 / 48.0
        return np.array([k * wx, k * wy, k * wz, 1.0 - t2 / 8.0 + t2 * t2 / 384.0])
    t = math.sqrt(t2)
    k = math.sin(0.5 * t) / t
    return np.array([k * wx, k * wy, k * wz, math.cos(0.5 * t)])


def _se3_V(omega) -> np.ndarray:
    """``V(omega) = I + (1 - cos t)/t^2 S + (t - sin t)/t^3 S^2`` (t = |omega|): the translation of exp6, (3, 3)."""
    S = skew(omega)
    t2 = float(np.dot(omega, omega))
    if t2 < 1e-8:  # the series: exact to 1e-17 below |omega| = 1e-4
        a, b = 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        t = math.sqrt(t2)
        a, b = (1.0 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)
    return np.eye(3) + a * S + b * (S @ S)


def _so3_log(R) -> np.ndarray:
    """The rotation vector of ``R`` (rad), ``|omega| <= pi``, shape (3,)."""
    quat = matrix_to_quaternion(R)
    s = math.sqrt(quat[0] ** 2 + quat[1] ** 2 + quat[2] ** 2)
    if s < 1e-12:
        return 2.0 * quat[:3] / quat[3]
    t = 2.0 * math.atan2(s, quat[3])
    return quat[:3] * (t / s)


def freeflyer_integrate(q, v, dt: float = 1.0) -> np.ndarray:
    """``q (+) v dt``: the group exponential of SE(3) x R^n (Pinocchio's ``integrate`` for a FreeFlyer root).

    Parameters
    ----------
    q : array_like, shape (7 + n,)
        ``[p; quaternion [qx, qy, qz, qw]; joints]`` (m, -, rad or m).
    v : array_like, shape (6 + n,)
        ``[v^B; omega^B; dq]`` (m/s, rad/s, rad/s or m/s), held over ``dt``.
    dt : float
        s.

    Returns
    -------
    numpy.ndarray, shape (7 + n,)
        ``p+ = p + R V(omega dt) v^B dt``, ``quat+ = quat exp(omega dt / 2)``, ``q_j+ = q_j + dq dt``;
        the quaternion renormalised (a unit quaternion to 1 ulp).
    """
    # plain floats, the C's ff_exp step for step: the plant calls this at every integration stage, where
    # numpy's per-call cost on 3- and 4-vectors would be most of the time
    ql = np.asarray(q, dtype=float).tolist()
    xl = [e * dt for e in np.asarray(v, dtype=float).tolist()]
    px, py, pz, x, y, z, w = ql[:7]
    nx, ny, nz, ox, oy, oz = xl[:6]
    t2 = ox * ox + oy * oy + oz * oz
    if t2 < 1e-8:  # the series: exact to 1e-17 below |omega| = 1e-4
        a, b, k = 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0, 0.5 - t2 / 48.0
        ew = 1.0 - t2 / 8.0 + t2 * t2 / 384.0
    else:
        t = math.sqrt(t2)
        a, b = (1.0 - math.cos(t)) / t2, (t - math.sin(t)) / (t2 * t)
        k, ew = math.sin(0.5 * t) / t, math.cos(0.5 * t)
    # V(omega) nu = nu + a omega x nu + b omega x (omega x nu), then R of the normalised quaternion
    c1x, c1y, c1z = oy * nz - oz * ny, oz * nx - ox * nz, ox * ny - oy * nx
    c2x, c2y, c2z = oy * c1z - oz * c1y, oz * c1x - ox * c1z, ox * c1y - oy * c1x
    tx, ty, tz = nx + a * c1x + b * c2x, ny + a * c1y + b * c2y, nz + a * c1z + b * c2z
    R = quaternion_to_matrix((x, y, z, w)).tolist()
    p1 = [p0 + Ri[0] * tx + Ri[1] * ty + Ri[2] * tz for p0, Ri in zip((px, py, pz), R)]
    ex, ey, ez = k * ox, k * oy, k * oz
    rx = w * ex + x * ew + y * ez - z * ey  # the Hamilton product quat exp(omega / 2)
    ry = w * ey - x * ez + y * ew + z * ex
    rz = w * ez + x * ey - y * ex + z * ew
    rw = w * ew - x * ex - y * ey - z * ez
    n = math.sqrt(rx * rx + ry * ry + rz * rz + rw * rw)
    return np.array(p1 + [rx / n, ry / n, rz / n, rw / n] + [qi + di for qi, di in zip(ql[7:], xl[6:])])


def freeflyer_difference(q0, q1) -> np.ndarray:
    """``v`` with ``freeflyer_integrate(q0, v) = q1`` (Pinocchio's ``difference``: log6 of ``M0^-1 M1``), shape (6 + n,)."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    R0, R1 = quaternion_to_matrix(q0[3:7]), quaternion_to_matrix(q1[3:7])
    omega = _so3_log(R0.T @ R1)
    out = np.empty(q0.size - 1)
    out[:3] = np.linalg.solve(_se3_V(omega), R0.T @ (q1[:3] - q0[:3]))
    out[3:6] = omega
    out[6:] = q1[7:] - q0[7:]
    return out


def freeflyer_bracket(a, b) -> np.ndarray:
    """The Lie bracket ``[a, b]`` of se(3) x R^n on ``[v; omega; dq]``: ``[w_a x v_b - w_b x v_a; w_a x w_b; 0]``."""
    # plain floats: np.cross costs 10x more than the arithmetic on 3-vectors
    av0, av1, av2, aw0, aw1, aw2 = (float(x) for x in a[:6])
    bv0, bv1, bv2, bw0, bw1, bw2 = (float(x) for x in b[:6])
    out = np.zeros(len(b))
    out[0] = (aw1 * bv2 - aw2 * bv1) - (bw1 * av2 - bw2 * av1)
    out[1] = (aw2 * bv0 - aw0 * bv2) - (bw2 * av0 - bw0 * av2)
    out[2] = (aw0 * bv1 - aw1 * bv0) - (bw0 * av1 - bw1 * av0)
    out[3] = aw1 * bw2 - aw2 * bw1
    out[4] = aw2 * bw0 - aw0 * bw2
    out[5] = aw0 * bw1 - aw1 * bw0
    return out


def freeflyer_dexpinv(theta, xi) -> np.ndarray:
    """``dexp^-1`` of the body trivialisation to 4th order: ``xi + [theta, xi]/2 + [theta, [theta, xi]]/12``.

    With ``q(t) = q0 exp(theta(t))`` and ``dq/dt = q xi``, ``d theta/dt = dexp^-1_{-theta}(xi)``
    (Bernoulli numbers: 1, -1/2, 1/6, 0, -1/30); the next term is ``ad_theta^4 xi / 720``, so with
    ``theta = O(h)`` the truncation is below the local error of a 4th-order method (Iserles,
    Munthe-Kaas, Norsett, Zanna, Acta Numerica 2000, sec. 5).
    """
    b1 = freeflyer_bracket(theta, xi)
    return np.asarray(xi, dtype=float) + 0.5 * b1 + freeflyer_bracket(theta, b1) / 12.0


class FreeFlyerGroup:
    """SE(3) x R^n as the integrators of :mod:`amv_codegen.spec.integrators` use it (``lie_step``).

    ``exp(q, theta) = freeflyer_integrate(q, theta)`` (``q exp(theta)``), ``dexpinv(theta, xi)``.
    """

    exp = staticmethod(freeflyer_integrate)
    dexpinv = staticmethod(freeflyer_dexpinv)


#: The group the free-flyer plant integrates on.
FREEFLYER_GROUP = FreeFlyerGroup()


def euler_rate_matrix_body(theta: float, roll: float) -> np.ndarray:
    """``W(theta, phi)``: ``omega^B = W @ [dpsi, dtheta, dphi]`` for ZYX angles, shape (3, 3) (smooth everywhere)."""
    st, ct, sr, cr = math.sin(theta), math.cos(theta), math.sin(roll), math.cos(roll)
    return np.array([[-st, 0.0, 1.0], [sr * ct, cr, 0.0], [cr * ct, -sr, 0.0]])


def zyx_from_freeflyer(q, v, *, near=None) -> tuple[np.ndarray, np.ndarray]:
    """The ZYX view ``(chi, dchi)`` of a free-flyer state (what the paper's controller measures).

    Parameters
    ----------
    q : array_like, shape (7 + n,)
        ``[p; [qx, qy, qz, qw]; joints]``.
    v : array_like, shape (6 + n,)
        ``[v^B; omega^B; dq]``.
    near : array_like, shape (6 + n,), optional
        A previous ``chi``: yaw and roll are shifted by multiples of 2 pi to the nearest of its own
        (a continuous view over many turns); default: both in (-pi, pi].  At the gimbal lock
        (``cos theta`` below :data:`GIMBAL_COS_PITCH`) the pitch and roll are solved from ``R`` for the
        yaw, which is ``near``'s (0 without it) below :data:`GIMBAL_HOLD_YAW`.

    Returns
    -------
    chi : numpy.ndarray, shape (6 + n,)
        ``[p; psi, theta, phi; joints]``, theta in [-pi/2, pi/2].
    dchi : numpy.ndarray, shape (6 + n,)
        ``[R v^B; W(theta, phi)^-1 omega^B; dq]``.  ``W`` is singular at pitch +-90 deg (``cos theta = 0``):
        there ``cos theta`` is held at :data:`MIN_COS_PITCH` in magnitude, so the rates stay finite
        (large); the plant's divergence checks read ``v``, never these rates.
    """
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    R = quaternion_to_matrix(q[3:7])
    eta = matrix_to_euler_zyx(R)
    c_pitch = math.hypot(R[0, 0], R[1, 0])
    if c_pitch < GIMBAL_COS_PITCH:  # near the gimbal lock: yaw and roll are nearly one angle
        if c_pitch < GIMBAL_HOLD_YAW:
            eta[0] = float(near[3]) if near is not None else 0.0
        eta[1] = math.atan2(-R[2, 0], c_pitch)  # asin(-R[2, 0]) loses cos(theta) near 1
        # the roll of R for this yaw and pitch: Rx(phi) = Ry(theta)^T Rz(psi)^T R, read in its second column
        sy, cy, sp, cp = math.sin(eta[0]), math.cos(eta[0]), math.sin(eta[1]), math.cos(eta[1])
        eta[2] = math.atan2(sp * (cy * R[0, 1] + sy * R[1, 1]) + cp * R[2, 1], cy * R[1, 1] - sy * R[0, 1])
    if near is not None:
        for i in (0, 2):
            eta[i] += 2.0 * math.pi * round((float(near[3 + i]) - eta[i]) / (2.0 * math.pi))
    n = q.size - 7
    chi = np.empty(6 + n)
    chi[:3], chi[3:6], chi[6:] = q[:3], eta, q[7:]
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    if abs(ct) < MIN_COS_PITCH:  # the documented guard at pitch +-90 deg: finite rates
        ct = math.copysign(MIN_COS_PITCH, ct) if ct != 0.0 else MIN_COS_PITCH
    sr, cr = math.sin(eta[2]), math.cos(eta[2])
    w0, w1, w2 = v[3], v[4], v[5]
    dpsi = (sr * w1 + cr * w2) / ct
    dchi = np.empty(6 + n)
    dchi[:3] = R @ v[:3]
    dchi[3], dchi[4], dchi[5] = dpsi, cr * w1 - sr * w2, w0 + st * dpsi
    dchi[6:] = v[6:]
    return chi, dchi


#: :func:`freeflyer_accel_from_zyx` is used only where ``|cos theta|`` is at least this (the Euler rates are
#: well conditioned there; nearer pitch +-90 deg the plant evaluates its own kernel).
MIN_COS_PITCH_REUSE = 0.1


def freeflyer_accel_from_zyx(q, v, chi, dchi, ddchi) -> np.ndarray:
    """``dv`` (6 + n,) of the ZYX accelerations ``ddchi`` at the state ``(q, v)`` whose ZYX view is ``(chi, dchi)``.

    ``v = [R^T dp; W(theta, phi) deta; dq]`` differentiated: ``dv^B = R^T ddp - omega^B x v^B``,
    ``d omega^B = W deta_dd + (dW/dt) deta``, ``ddq``.  The free-flyer plant takes the controller's ``ddchi``
    (its forward dynamics at this state under the period's commands) as its first stage this way, as the
    ZYX plant does, where ``|cos theta| >= MIN_COS_PITCH_REUSE`` (the Euler rates are well conditioned).
    """
    q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
    R = quaternion_to_matrix(q[3:7])
    dpsi, dth, dph = (float(x) for x in dchi[3:6])
    st, ct, sp, cp = math.sin(chi[4]), math.cos(chi[4]), math.sin(chi[5]), math.cos(chi[5])
    a = np.empty(v.size)
    a[:3] = R.T @ ddchi[:3]
    w0, w1, w2 = (float(x) for x in v[3:6])
    l0, l1, l2 = (float(x) for x in v[:3])
    a[0] -= w1 * l2 - w2 * l1
    a[1] -= w2 * l0 - w0 * l2
    a[2] -= w0 * l1 - w1 * l0
    ddpsi, ddth, ddph = (float(x) for x in ddchi[3:6])
    a[3] = -st * ddpsi + ddph - ct * dth * dpsi
    a[4] = sp * ct * ddpsi + cp * ddth - sp * st * dth * dpsi + dph * (cp * ct * dpsi - sp * dth)
    a[5] = cp * ct * ddpsi - sp * ddth - cp * st * dth * dpsi - dph * (sp * ct * dpsi + cp * dth)
    a[6:] = ddchi[6:]
    return a


def freeflyer_from_zyx(chi, dchi) -> tuple[np.ndarray, np.ndarray]:
    """The free-flyer state ``(q, v)`` of a ZYX state (the inverse of :func:`zyx_from_freeflyer`; smooth everywhere).

    Returns
    -------
    q : numpy.ndarray, shape (7 + n,)
        ``[p; quaternion of Rz(psi) Ry(theta) Rx(phi) (qw >= 0); joints]``.
    v : numpy.ndarray, shape (6 + n,)
        ``[R^T dp; W(theta, phi) deta; dq]``.
    """
    chi, dchi = np.asarray(chi, dtype=float), np.asarray(dchi, dtype=float)
    R = euler_zyx_to_matrix(chi[3:6])
    n = chi.size - 6
    q = np.empty(7 + n)
    q[:3], q[3:7], q[7:] = chi[:3], matrix_to_quaternion(R), chi[6:]
    v = np.empty(6 + n)
    v[:3] = R.T @ dchi[:3]
    v[3:6] = euler_rate_matrix_body(chi[4], chi[5]) @ dchi[3:6]
    v[6:] = dchi[6:]
    return q, v
