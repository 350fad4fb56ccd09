"""Frames of the vehicle for drawing: base, arm links, joints and end effector, many rows at once.

The replay page only poses meshes; every pose it shows is computed here, in
numpy, from the model file's kinematics (``ModelSpec``: the joints'
``origin_xyz``, ``origin_rpy`` and ``axis``, URDF semantics) and the logged
``chi``.  The composition is the one of ``derive/kinematics.arm_frames``
(eq. 1-2):

- base frame B: ``p_b = chi[0:3]``, ``R_b = Rz(psi) Ry(theta) Rx(phi)``
  (``docs/conventions.md``);
- joint ``i``: origin ``o_i = p_{i-1} + R_{i-1} origin_xyz_i``, joint frame
  ``R_j = R_{i-1} Rpy(origin_rpy_i)``; a revolute joint turns the child
  link frame, ``R_i = R_j Rot(axis_i, q_i)``, ``p_i = o_i``; a prismatic one
  slides it, ``R_i = R_j``, ``p_i = o_i + R_j axis_i q_i``;
- end effector: ``p_e = p_n + R_n origin_xyz_e``, ``R_e = R_n Rpy(origin_rpy_e)``.

:func:`check_against_log` compares the end effector computed here with the
logged ``ee_pos`` (which the generated C computed), so a replay drawn with the
wrong model is refused instead of shown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amv_codegen.spec.model import ModelSpec, rpy_to_matrix

__all__ = [
    "VehicleFrames",
    "zyx_matrices",
    "axis_rotations",
    "vehicle_frames",
    "matrices_to_quaternions",
    "quaternions_to_matrices",
    "check_against_log",
    "EE_CHECK_TOLERANCE",
]

#: Largest distance (m) between the end effector computed here and the logged ``ee_pos``
#: that still counts as the same model (the two agree to ~1e-15 m for the run's own model).
EE_CHECK_TOLERANCE = 1e-6


@dataclass(frozen=True)
class VehicleFrames:
    """World poses of the vehicle's frames over ``N`` rows.

    Attributes
    ----------
    base_p : numpy.ndarray, shape (N, 3)
        Origin of B, m, world frame.
    base_R : numpy.ndarray, shape (N, 3, 3)
        B to world.
    joint_p : numpy.ndarray, shape (N, n, 3)
        Joint origins ``o_i``, m.
    joint_axis : numpy.ndarray, shape (N, n, 3)
        Unit joint axes in the world frame.
    link_p : numpy.ndarray, shape (N, n, 3)
        Origins of the child link frames, m.
    link_R : numpy.ndarray, shape (N, n, 3, 3)
        Child link frames to world.
    ee_p : numpy.ndarray, shape (N, 3)
        End-effector position ``p_e``, m (eq. 1).
    ee_R : numpy.ndarray, shape (N, 3, 3)
        End-effector frame to world (eq. 2).
    """

    base_p: np.ndarray
    base_R: np.ndarray
    joint_p: np.ndarray
    joint_axis: np.ndarray
    link_p: np.ndarray
    link_R: np.ndarray
    ee_p: np.ndarray
    ee_R: np.ndarray


def zyx_matrices(euler: np.ndarray) -> np.ndarray:
    """``Rz(psi) Ry(theta) Rx(phi)`` for rows of ZYX angles.

    Parameters
    ----------
    euler : numpy.ndarray, shape (N, 3)
        ``[psi, theta, phi]`` (yaw, pitch, roll), rad.

    Returns
    -------
    numpy.ndarray, shape (N, 3, 3)
    """
    e = np.asarray(euler, dtype=float).reshape(-1, 3)
    cy, sy = np.cos(e[:, 0]), np.sin(e[:, 0])
    cp, sp = np.cos(e[:, 1]), np.sin(e[:, 1])
    cr, sr = np.cos(e[:, 2]), np.sin(e[:, 2])
    R = np.empty((e.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sp, cp * sr, cp * cr
    return R


def axis_rotations(axis, angle: np.ndarray) -> np.ndarray:
    """Rotations about one fixed unit axis by many angles (Rodrigues).

    Parameters
    ----------
    axis : array_like, shape (3,)
        Unit axis.
    angle : numpy.ndarray, shape (N,)
        rad.

    Returns
    -------
    numpy.ndarray, shape (N, 3, 3)
        ``I + sin(a) K + (1 - cos(a)) K^2``, ``K`` the cross-product matrix of ``axis``.
    """
    a = np.asarray(axis, dtype=float)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    q = np.asarray(angle, dtype=float).reshape(-1, 1, 1)
    return np.eye(3) + np.sin(q) * K + (1.0 - np.cos(q)) * (K @ K)


def vehicle_frames(spec: ModelSpec, chi: np.ndarray, *, q: np.ndarray | None = None) -> VehicleFrames:
    """Forward kinematics of the whole vehicle for every row of ``chi``.

    Parameters
    ----------
    spec : ModelSpec
        The model's kinematics (a serial chain, joints in chain order).
    chi : numpy.ndarray, shape (N, 6 + n)
        ``[x, y, z, psi, theta, phi, q_1 .. q_n]`` (m, rad; m for a prismatic joint).
    q : numpy.ndarray, shape (N, 7 + n), optional
        A free-flyer run's ``[x, y, z, qx, qy, qz, qw, q_1 .. q_n]``: the base pose from its position and
        quaternion (exact at any attitude; the ZYX angles lose digits near pitch +-90 deg).

    Returns
    -------
    VehicleFrames

    Raises
    ------
    ValueError
        ``chi`` does not have ``6 + n`` columns.
    """
    chi = np.asarray(chi, dtype=float)
    n = len(spec.joints)
    if chi.ndim != 2 or chi.shape[1] != 6 + n:
        raise ValueError(f"chi must have shape (N, {6 + n}) for model {spec.name!r}, got {chi.shape}")
    rows = chi.shape[0]
    if q is not None:
        q = np.asarray(q, dtype=float)
        if q.shape != (rows, 7 + n):
            raise ValueError(f"q must have shape ({rows}, {7 + n}) for model {spec.name!r}, got {q.shape}")
        quat = q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
        base_p, base_R = q[:, 0:3].copy(), quaternions_to_matrices(quat)
    else:
        base_p = chi[:, 0:3].copy()
        base_R = zyx_matrices(chi[:, 3:6])
    joint_p = np.empty((rows, n, 3))
    joint_axis = np.empty((rows, n, 3))
    link_p = np.empty((rows, n, 3))
    link_R = np.empty((rows, n, 3, 3))
    p, R = base_p, base_R
    for i, joint in enumerate(spec.joints):
        origin = p + R @ np.asarray(joint.origin_xyz, dtype=float)
        Rj = R @ rpy_to_matrix(joint.origin_rpy)
        axis = Rj @ np.asarray(joint.axis, dtype=float)
        q = chi[:, 6 + i]
        if joint.type == "revolute":
            R = Rj @ axis_rotations(joint.axis, q)
            p = origin
        else:  # prismatic: the link frame slides along the axis, unrotated
            R = Rj
            p = origin + axis * q[:, None]
        joint_p[:, i], joint_axis[:, i], link_p[:, i], link_R[:, i] = origin, axis, p, R
    ee = spec.end_effector
    ee_p = p + R @ np.asarray(ee.origin_xyz, dtype=float)
    ee_R = R @ rpy_to_matrix(ee.origin_rpy)
    return VehicleFrames(base_p, base_R, joint_p, joint_axis, link_p, link_R, ee_p, ee_R)


def matrices_to_quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[x, y, z, w]`` (three.js order) of rotation matrices.

    Shepperd's method: each row uses the largest of ``w, x, y, z`` as pivot,
    so no division by a small number happens.  The sign is fixed by ``w >= 0``.

    Parameters
    ----------
    R : numpy.ndarray, shape (..., 3, 3)

    Returns
    -------
    numpy.ndarray, shape (..., 4)
    """
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # 4 w^2, 4 x^2, 4 y^2, 4 z^2
    cand = np.stack([1 + tr, 1 + 2 * m[:, 0, 0] - tr, 1 + 2 * m[:, 1, 1] - tr, 1 + 2 * m[:, 2, 2] - tr], axis=1)
    k = np.argmax(cand, axis=1)
    s = 2.0 * np.sqrt(np.maximum(cand[np.arange(m.shape[0]), k], 1e-300))  # 4 * pivot
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    s01, s02, s12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    q = np.empty((m.shape[0], 4))  # x, y, z, w
    for pivot, (x, y, z, w) in enumerate((
        (d21, d02, d10, s * s / 4),
        (s * s / 4, s01, s02, d21),
        (s01, s * s / 4, s12, d02),
        (s02, s12, s * s / 4, d10),
    )):
        sel = k == pivot
        q[sel] = np.stack([x[sel], y[sel], z[sel], w[sel]], axis=1) / s[sel, None]
    q *= np.where(q[:, 3:4] < 0.0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(*shape, 4)


def quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions ``[x, y, z, w]`` (the inverse of :func:`matrices_to_quaternions`).

    Parameters
    ----------
    q : numpy.ndarray, shape (..., 4)

    Returns
    -------
    numpy.ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=float)
    x, y, z, w = (q[..., i] for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def check_against_log(frames: VehicleFrames, ee_pos: np.ndarray, *, model_name: str,
                      tolerance: float = EE_CHECK_TOLERANCE) -> float:
    """Check that the computed end effector is the logged one.

    Parameters
    ----------
    frames : VehicleFrames
        Of the logged ``chi``.
    ee_pos : numpy.ndarray, shape (N, 3)
        The logged ``p_e``, m.
    model_name : str
        For the message.
    tolerance : float, optional
        m, :data:`EE_CHECK_TOLERANCE` by default.

    Returns
    -------
    float
        The largest distance over the finite rows, m.

    Raises
    ------
    ValueError
        The distance exceeds ``tolerance``: the model is not the run's.
    """
    ee_pos = np.asarray(ee_pos, dtype=float).reshape(-1, 3)
    if ee_pos.shape[0] != frames.ee_p.shape[0]:
        raise ValueError(f"ee_pos has {ee_pos.shape[0]} rows, chi has {frames.ee_p.shape[0]}")
    ok = np.all(np.isfinite(ee_pos), axis=1) & np.all(np.isfinite(frames.ee_p), axis=1)
    if not ok.any():
        return 0.0
    worst = float(np.max(np.linalg.norm(frames.ee_p[ok] - ee_pos[ok], axis=1)))
    if worst > tolerance:
        raise ValueError(
            f"the kinematics of model {model_name!r} put the end effector up to {worst:.3g} m away from the "
            f"logged ee_pos (tolerance {tolerance:g} m): this run was not flown with this model (pass its --model)"
        )
    return worst
