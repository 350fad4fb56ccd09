"""Position loops: x-y PID giving the roll/pitch demands, eq. (13), and z PID giving the thrust, eq. (14).

Interpretation (CONVENTIONS.md): the x-y errors, velocities and
accelerations are rotated into the heading frame ``Rz(psi)^T`` (identical to
the paper at ``psi = 0``); the heading-frame x channel gives the pitch demand
``theta*`` and the y channel the roll demand ``phi*``.  The integral is the
integral of the heading-frame error.  The thrust carries the gravity
feed-forward ``m_total g``.

Both laws are affine in the base acceleration (the ``kdd`` terms);
:func:`xy_accel_sensitivity` and :func:`z_accel_sensitivity` give the slopes
used by the exact algebraic-loop solve of
:mod:`amv_codegen.laws.hierarchy`.
"""

from __future__ import annotations

from amv_codegen.laws.ops import cos, sin

__all__ = ["to_heading_frame", "xy_pid", "z_pid", "xy_accel_sensitivity", "z_accel_sensitivity"]


def to_heading_frame(psi: float, vec_xy):
    """First two components of ``Rz(psi)^T [v_x, v_y, 0]``.

    Parameters
    ----------
    psi : float
        Yaw, rad.
    vec_xy : array_like, shape (2,) or more (extra entries ignored)

    Returns
    -------
    tuple of 2 floats
    """
    c, s = cos(psi), sin(psi)
    vx, vy = vec_xy[0], vec_xy[1]
    return (c * vx + s * vy, -s * vx + c * vy)


def xy_pid(error_h, integral_h, *, velocity_h, accel_h, kp, ki, kd, kdd):
    """Eq. (13): ``Theta* = kp (eps + ki int eps - kd v - kdd dv)``, per heading-frame axis.

    Parameters
    ----------
    error_h : array_like, shape (2,)
        Heading-frame position error ``p* - p``, m.
    integral_h : array_like, shape (2,)
        Its integral (already including this period), m s.
    velocity_h : array_like, shape (2,)
        Heading-frame velocity, m/s.
    accel_h : array_like, shape (2,)
        Heading-frame acceleration, m/s^2.
    kp, ki, kd, kdd : array_like, shape (2,)
        Gains ``[x, y]``: rad/m, 1/s, s, s^2.

    Returns
    -------
    tuple of 2 floats
        ``(theta*, phi*)``, rad: the x channel gives the pitch demand, the y
        channel the roll demand.
    """
    out = []
    for i in range(2):
        out.append(kp[i] * (error_h[i] + ki[i] * integral_h[i] - kd[i] * velocity_h[i] - kdd[i] * accel_h[i]))
    return out[0], out[1]


def z_pid(error: float, integral: float, *, velocity: float, accel: float, kp: float, ki: float, kd: float,
          kdd: float, m_total: float, g: float) -> float:
    """Eq. (14) with gravity feed-forward: ``T = m_total g + kp (eps + ki int eps - kd v_z - kdd dv_z)``.

    Parameters
    ----------
    error : float
        ``z* - z``, m.
    integral : float
        Its integral (already including this period), m s.
    velocity, accel : float
        ``v_z`` (m/s) and ``dv_z`` (m/s^2), world frame.
    kp, ki, kd, kdd : float
        N/m, 1/s, s, s^2.
    m_total : float
        Vehicle mass (base + arm + payload), kg.
    g : float
        Gravity, m/s^2.

    Returns
    -------
    float
        Thrust along +z_B, N.
    """
    return m_total * g + kp * (error + ki * integral - kd * velocity - kdd * accel)


def xy_accel_sensitivity(psi: float, *, kp, kdd) -> list:
    """``d(theta*, phi*) / d(a_world)`` of eq. (13), 2 x 3 nested lists, rad / (m/s^2).

    Row 0 (pitch demand) is ``-kp_x kdd_x [cos psi, sin psi, 0]``, row 1
    (roll demand) ``-kp_y kdd_y [-sin psi, cos psi, 0]``.
    """
    c, s = cos(psi), sin(psi)
    gx, gy = -kp[0] * kdd[0], -kp[1] * kdd[1]
    return [[gx * c, gx * s, 0.0], [-gy * s, gy * c, 0.0]]


def z_accel_sensitivity(*, kp: float, kdd: float) -> list:
    """``d(thrust) / d(a_world)`` of eq. (14), 3 entries, N / (m/s^2): ``[0, 0, -kp kdd]``."""
    return [0.0, 0.0, -kp * kdd]
