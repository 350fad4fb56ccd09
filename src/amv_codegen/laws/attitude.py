"""Attitude loops: roll/pitch PD, eq. (11), and yaw PID, eq. (12); the geometric law on SO(3).

Interpretation (CONVENTIONS.md): the roll/pitch PD damps the Euler-angle
rates; the pitch channel gives ``tau_y``, the roll channel ``tau_x``.  The
yaw PID damps the body yaw rate ``Omega_z`` and its output maps to the body
moment as ``tau_z = -U_yaw`` (with it the published ``kp = -3`` is
stabilizing).  Integral states are owned by the caller
(:class:`amv_codegen.laws.hierarchy.ControllerState`).  The functions take
floats or CasADi symbols (:mod:`amv_codegen.laws.ops`).

``[controller] attitude = "geometric"`` replaces eqs. (11)-(12) by the SO(3) law of Lee, Leok and
McClamroch (2010, "Geometric tracking control of a quadrotor UAV on SE(3)", CDC), eqs. (11)-(12) and
(15)-(16) there: :func:`desired_force`, :func:`desired_attitude`, :func:`geometric_thrust`,
:func:`geometric_moment` (floats only; the C in ``derive/templates/controller/laws.c.j2`` is the same
arithmetic, docs/geometric.md).  The attitude ``R_b`` and body rate ``Omega`` are rebuilt from the
ZYX measurement (:func:`zyx_rotation`, :func:`body_rate`: smooth everywhere); the errors never use
Euler angles.
"""

from __future__ import annotations

import math

from amv_codegen.contract.constants import MIN_DESIRED_FORCE, MIN_HEADING_SINE
from amv_codegen.laws.ops import cos, sin

__all__ = ["roll_pitch_pd", "yaw_pid", "yaw_moment", "body_yaw_rate", "zyx_rotation", "body_rate",
           "desired_force", "desired_attitude", "geometric_thrust", "geometric_moment", "geometric_gains"]


def roll_pitch_pd(demand: float, angle: float, *, rate: float, kp: float, kd: float) -> float:
    """Eq. (11): ``U = kp (eps - kd dTheta)``, ``eps = demand - angle``.

    Parameters
    ----------
    demand : float
        ``theta*`` or ``phi*``, rad.
    angle : float
        Measured ``theta`` or ``phi``, rad.
    rate : float
        Its Euler-angle rate, rad/s.
    kp : float
        N m / rad.
    kd : float
        s.

    Returns
    -------
    float
        Body moment ``tau_y`` (pitch) or ``tau_x`` (roll), N m.
    """
    return kp * ((demand - angle) - kd * rate)


def yaw_pid(error: float, integral: float, *, body_rate: float, kp: float, ki: float, kd: float) -> float:
    """Eq. (12): ``U_yaw = kp (eps + ki int eps - kd Omega_z)``.

    Parameters
    ----------
    error : float
        ``eps_yaw = psi* - psi`` wrapped to (-pi, pi], rad.
    integral : float
        ``int eps_yaw dt`` (already including this period), rad s.
    body_rate : float
        ``Omega_z``, body yaw rate, rad/s (:func:`body_yaw_rate`).
    kp, ki, kd : float
        N m / rad, 1/s, s.

    Returns
    -------
    float
        ``U_yaw``, N m (apply :func:`yaw_moment` to get ``tau_z``).
    """
    return kp * (error + ki * integral - kd * body_rate)


def yaw_moment(u_yaw: float) -> float:
    """Body yaw moment of the yaw command: ``tau_z = -U_yaw`` (N m, CONVENTIONS.md)."""
    return -u_yaw


def body_yaw_rate(phi_b, dphi_b) -> float:
    """``Omega_z``: z component of the body angular velocity ``R_b^T T(phi_b) dphi_b``.

    Parameters
    ----------
    phi_b : array_like, shape (3,)
        ``[psi, theta, phi]``, rad.
    dphi_b : array_like, shape (3,)
        Their rates, rad/s.

    Returns
    -------
    float
        ``dpsi cos(theta) cos(phi) - dtheta sin(phi)``, rad/s.
    """
    theta, roll = phi_b[1], phi_b[2]
    return dphi_b[0] * cos(theta) * cos(roll) - dphi_b[1] * sin(roll)


# --------------------------------------------------------------------------- geometric (SO(3))


def zyx_rotation(euler) -> list:
    """``R_b = Rz(psi) Ry(theta) Rx(phi)`` as 9 floats, row-major (smooth in the angles everywhere).

    Parameters
    ----------
    euler : sequence of 3 floats
        ``[psi, theta, phi]``, rad (``chi[3:6]``).
    """
    cs, ss = math.cos(euler[0]), math.sin(euler[0])
    ct, st = math.cos(euler[1]), math.sin(euler[1])
    cr, sr = math.cos(euler[2]), math.sin(euler[2])
    return [cs * ct, cs * st * sr - ss * cr, cs * st * cr + ss * sr,
            ss * ct, ss * st * sr + cs * cr, ss * st * cr - cs * sr,
            -st, ct * sr, ct * cr]


def body_rate(euler, rates) -> list:
    """``Omega = W(theta, phi) dphi``: the body angular velocity ``R_b^T T(phi) dphi`` of eq. (6), rad/s.

    Parameters
    ----------
    euler : sequence of 3 floats
        ``[psi, theta, phi]``, rad.
    rates : sequence of 3 floats
        ``[dpsi, dtheta, dphi]``, rad/s.

    Returns
    -------
    list of 3 floats
        ``[dphi - sin(theta) dpsi, cos(phi) dtheta + sin(phi) cos(theta) dpsi,
        -sin(phi) dtheta + cos(phi) cos(theta) dpsi]`` (its z entry is :func:`body_yaw_rate`).
    """
    ct, st = math.cos(euler[1]), math.sin(euler[1])
    cr, sr = math.cos(euler[2]), math.sin(euler[2])
    dpsi, dth, dph = rates[0], rates[1], rates[2]
    return [dph - st * dpsi, cr * dth + sr * ct * dpsi, -sr * dth + cr * ct * dpsi]


def geometric_gains(gains, g) -> tuple:
    """``(k_R, k_Omega)``, each 3 floats (diagonal, body axes x, y, z), from the paper's gains.

    Chosen so that the geometric law is the paper's eqs. (11)-(13) linearised at hover, for a rigid base
    with B at its CoM (with an arm, the paper's exact loop solve also carries the arm's reaction,
    docs/geometric.md).  There, with
    the base acceleration ``g theta`` (x) and ``-g phi`` (y) in the ``kdd`` term of eq. (13), the pitch
    moment is ``kp_rp kp_x E_x - kp_rp (1 + g kp_x kdd_x) theta - kp_rp kd_rp dtheta``; the geometric
    law gives ``k_R (theta_d - theta) - k_Omega Omega_y`` with ``theta_d = kp_x E_x / (1 + g kp_x kdd_x)``
    (:func:`desired_force`).  So::

        k_R     = [kp_rp (1 - g kp_y kdd_y), kp_rp (1 + g kp_x kdd_x), -kp_yaw]   N m/rad
        k_Omega = [kp_rp kd_rp,              kp_rp kd_rp,              -kp_yaw kd_yaw]   N m s/rad

    (the paper's gains: ``[495.5, 495.5, 3]`` and ``[25, 25, 0.03]``; the published yaw ``kp = -3`` is
    negative because ``tau_z = -U_yaw``).  The yaw integral of eq. (12) has no counterpart (Lee et al.
    have none); eq. (11) damps the Euler rates, this law the body rates (the same at hover).

    Parameters
    ----------
    gains : Gains
    g : float
        Gravity, m/s^2.
    """
    rp, yg, xy = gains.roll_pitch, gains.yaw, gains.xy
    return ([rp.kp * (1.0 - g * xy.kp[1] * xy.kdd[1]), rp.kp * (1.0 + g * xy.kp[0] * xy.kdd[0]), -yg.kp],
            [rp.kp * rp.kd, rp.kp * rp.kd, -yg.kp * yg.kd])


def desired_force(psi, e_h, i_h, v_h, e_z, i_z, v_z, *, xy, z, m_total, g) -> list:
    """The position loops (13)-(14) as Lee's desired force ``F_d`` (world, N).

    Eq. (13) gives a tilt demand and eq. (14) a thrust, each with an acceleration term (``kdd``).  As
    a force, the small-angle tilt demand is the horizontal acceleration ``g theta*`` (x) and
    ``-g phi*`` (y), and each acceleration term is closed on the rigid body (``a = F_d / m_total -
    g e3``) in closed form, per heading-frame axis ``i`` (``sigma = (+1, -1)``)::

        a_i = sigma_i g kp_i E_i / (1 + sigma_i g kp_i kdd_i),   E_i = e_i + ki_i int e_i - kd_i v_i
        a_z = kp_z E_z / (m_total + kp_z kdd_z),                 E_z = e_z + ki_z int e_z - kd_z v_z
        F_d = m_total (Rz(psi) [a_x, a_y, 0] + (g + a_z) e3)

    so that ``F_d`` is the force eqs. (13)-(14) with their acceleration feedback ask for at small tilt
    (the paper's loop solved exactly with the attitude held at its demand).

    Parameters
    ----------
    psi : float
        Measured yaw, rad: the heading frame of eq. (13) (``F_d`` does not depend on it when the x and
        y gains are the same up to the sign of ``kp``, as the paper's).
    e_h, i_h, v_h : sequence of 2 floats
        Heading-frame error (m), its integral (m s, this period's included) and velocity (m/s).
    e_z, i_z, v_z : float
        ``z* - z`` (m), its integral (m s), ``v_z`` (m/s).
    xy, z : gains of eqs. (13), (14) (``kp, ki, kd, kdd``).
    m_total : float
        kg.
    g : float
        m/s^2.

    Returns
    -------
    list of 3 floats
        ``F_d``, N, world frame.

    Raises
    ------
    ValueError
        When a denominator is not > 0 (gains whose acceleration feedback is not stabilising).
    """
    a = []
    for i, sigma in ((0, 1.0), (1, -1.0)):
        den = 1.0 + sigma * g * xy.kp[i] * xy.kdd[i]
        if not den > 0.0:
            raise ValueError(f"attitude = \"geometric\": 1 + sigma g kp kdd of gains.xy[{i}] = {den!r} must be > 0")
        a.append(sigma * g * xy.kp[i] * (e_h[i] + xy.ki[i] * i_h[i] - xy.kd[i] * v_h[i]) / den)
    den = m_total + z.kp * z.kdd
    if not den > 0.0:
        raise ValueError(f"attitude = \"geometric\": m_total + kp kdd of gains.z = {den!r} must be > 0")
    az = z.kp * (e_z + z.ki * i_z - z.kd * v_z) / den
    c, s = math.cos(psi), math.sin(psi)
    return [m_total * (c * a[0] - s * a[1]), m_total * (s * a[0] + c * a[1]), m_total * (g + az)]


def desired_attitude(f_d, psi_r, *, tilt=None):
    """Lee et al.'s desired attitude ``R_d = [b1d, b2d, b3d]`` (eq. (15) there) from ``F_d`` and the heading.

    ``b3d = F_d / |F_d|``; ``b1c = [cos psi_r, sin psi_r, 0]`` (the CLIK's yaw reference);
    ``b2d = b3d x b1c / |b3d x b1c|``; ``b1d = b2d x b3d``.  With a tilt bound, a ``b3d`` farther than
    ``tilt`` from ``e3`` is moved onto that cone in its vertical plane (``e3`` itself when ``F_d`` is
    vertical and pointing down).

    Parameters
    ----------
    f_d : sequence of 3 floats
        N, world.
    psi_r : float
        Yaw reference, rad.
    tilt : float, optional
        Bound on the angle between ``b3d`` and ``e3``, rad (``[limits] tilt``).

    Returns
    -------
    (list of 9 floats or None, bool)
        ``R_d`` row-major (None when ``|F_d| <= MIN_DESIRED_FORCE`` or ``|b3d x b1c| <=
        MIN_HEADING_SINE``: no thrust axis or no heading), and whether the tilt bound clipped ``b3d``.
    """
    n = math.sqrt(f_d[0] * f_d[0] + f_d[1] * f_d[1] + f_d[2] * f_d[2])
    if not n > MIN_DESIRED_FORCE:
        return None, False
    b3 = [f_d[0] / n, f_d[1] / n, f_d[2] / n]
    clipped = False
    if tilt is not None and b3[2] < math.cos(tilt):
        h = math.sqrt(b3[0] * b3[0] + b3[1] * b3[1])
        if h > 0.0:
            st = math.sin(tilt)
            b3 = [st * b3[0] / h, st * b3[1] / h, math.cos(tilt)]
        else:
            b3 = [0.0, 0.0, 1.0]
        clipped = True
    c1 = [math.cos(psi_r), math.sin(psi_r), 0.0]
    b2 = [b3[1] * c1[2] - b3[2] * c1[1], b3[2] * c1[0] - b3[0] * c1[2], b3[0] * c1[1] - b3[1] * c1[0]]
    n2 = math.sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2])
    if not n2 > MIN_HEADING_SINE:
        return None, clipped
    b2 = [b2[0] / n2, b2[1] / n2, b2[2] / n2]
    b1 = [b2[1] * b3[2] - b2[2] * b3[1], b2[2] * b3[0] - b2[0] * b3[2], b2[0] * b3[1] - b2[1] * b3[0]]
    return [b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2]], clipped


def geometric_thrust(f_d, R_b, R_d, *, tilt_clipped=False) -> float:
    """Lee et al.'s thrust ``T = F_d . R_b e3`` (eq. (15) there), N.

    With the tilt bound active ``F_d`` is first projected on the clipped ``b3d``
    (``(F_d . b3d) b3d``), so the commanded force stays inside the cone.
    """
    b3 = (R_b[2], R_b[5], R_b[8])
    if tilt_clipped:
        d = (R_d[2], R_d[5], R_d[8])
        f = f_d[0] * d[0] + f_d[1] * d[1] + f_d[2] * d[2]
        return f * (d[0] * b3[0] + d[1] * b3[1] + d[2] * b3[2])
    return f_d[0] * b3[0] + f_d[1] * b3[1] + f_d[2] * b3[2]


def geometric_moment(R_b, R_d, omega, *, k_R, k_Omega, inertia) -> list:
    """Lee et al.'s moment ``M = -k_R e_R - k_Omega e_Omega + Omega x J Omega`` (eq. (16) there), N m in B.

    ``e_R = vee(R_d^T R_b - R_b^T R_d) / 2`` (eq. (10) there), ``e_Omega = Omega - R_b^T R_d Omega_d``
    with ``Omega_d = 0``: the demand is a set point each period, as the paper's PD (11) treats its
    demand (its derivative term acts on the measured rate), so ``e_Omega = Omega``.

    Parameters
    ----------
    R_b, R_d : sequence of 9 floats
        Measured and desired attitude, row-major.
    omega : sequence of 3 floats
        Body angular velocity, rad/s (:func:`body_rate`).
    k_R, k_Omega : sequence of 3 floats
        Diagonal gains, N m/rad and N m s/rad (:func:`geometric_gains`).
    inertia : sequence of 9 floats
        ``J``, the base's inertia about its CoM in B ([base] inertia), kg m^2, row-major.

    Returns
    -------
    list of 3 floats
        ``[tau_x, tau_y, tau_z]``, N m.
    """
    # E = R_d^T R_b; e_R = vee(E - E^T) / 2
    E = [[R_d[0 + k] * R_b[0 + j] + R_d[3 + k] * R_b[3 + j] + R_d[6 + k] * R_b[6 + j] for j in range(3)]
         for k in range(3)]
    e_R = [0.5 * (E[2][1] - E[1][2]), 0.5 * (E[0][2] - E[2][0]), 0.5 * (E[1][0] - E[0][1])]
    J = inertia
    Jw = [J[0] * omega[0] + J[1] * omega[1] + J[2] * omega[2],
          J[3] * omega[0] + J[4] * omega[1] + J[5] * omega[2],
          J[6] * omega[0] + J[7] * omega[1] + J[8] * omega[2]]
    gyro = [omega[1] * Jw[2] - omega[2] * Jw[1], omega[2] * Jw[0] - omega[0] * Jw[2], omega[0] * Jw[1] - omega[1] * Jw[0]]
    return [-k_R[i] * e_R[i] - k_Omega[i] * omega[i] + gyro[i] for i in range(3)]
