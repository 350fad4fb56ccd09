"""Attitude loops: roll/pitch PD, eq. (11), and yaw PID, eq. (12).

Interpretation (CONVENTIONS.md): the roll/pitch PD damps the Euler-angle
rates; the pitch channel gives ``tau_y``, the roll channel ``tau_x``.  The
yaw PID damps the body yaw rate ``Omega_z`` and its output maps to the body
moment as ``tau_z = -U_yaw`` (with it the published ``kp = -3`` is
stabilizing).  Integral states are owned by the caller
(:class:`amv_codegen.laws.hierarchy.ControllerState`).  The functions take
floats or CasADi symbols (:mod:`amv_codegen.laws.ops`).
"""

from __future__ import annotations

from amv_codegen.laws.ops import cos, sin

__all__ = ["roll_pitch_pd", "yaw_pid", "yaw_moment", "body_yaw_rate"]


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
