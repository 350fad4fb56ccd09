"""ZYX Euler angles and the maps of eq. (5)-(6) (numpy, CONVENTIONS.md).

``phi = [psi, theta, phi]`` (yaw, pitch, roll); ``R = Rz(psi) Ry(theta) Rx(phi)``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["euler_zyx_to_matrix", "matrix_to_euler_zyx", "T_euler", "T_A", "wrap_angle", "skew"]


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
