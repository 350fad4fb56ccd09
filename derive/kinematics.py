"""Kinematics and Jacobians, eq. (1)-(7), with the generators that emit them.

Arm quantities are built in the base frame B (body-local, so they depend on
``q`` only); the base pose enters once, at the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from amv_codegen.spec.model import rpy_to_matrix

from .emit import Emitter
from .linalg import add, bind, cross, eye, matmul, matvec, skew, transpose, zeros
from .program import num
from .vehicle import SymbolicVehicle, cached

__all__ = [
    "ArmFrame",
    "base_rotation",
    "euler_rate_matrix",
    "body_rate_matrix",
    "arm_frames",
    "ee_frame_in_base",
    "point_jacobian",
    "angular_jacobian",
    "ee_pose",
    "jacobians",
    "generate_ee_pose",
    "generate_jacobians",
    "generate_clik_kinematics",
]


def _numeric_matrix(m: np.ndarray) -> list:
    return [[num(v) for v in row] for row in m]


def base_rotation(v: SymbolicVehicle) -> list:
    """``R_b = Rz(psi) Ry(theta) Rx(phi)``, (3, 3), B to world."""

    def build():
        (ss, cs), (st, ct), (sr, cr) = (v.sc[a] for a in v.angles)
        return bind(
            v.prog,
            [
                [cs * ct, cs * st * sr - ss * cr, cs * st * cr + ss * sr],
                [ss * ct, ss * st * sr + cs * cr, ss * st * cr - cs * sr],
                [-st, ct * sr, ct * cr],
            ],
            "Rb",
        )

    return cached(v, "R_b", build)


def euler_rate_matrix(v: SymbolicVehicle) -> list:
    """Eq. (6): ``T(phi_b)``, world angular velocity = ``T @ d(phi_b)/dt``, (3, 3)."""
    (ss, cs), (st, ct), _ = (v.sc[a] for a in v.angles)
    z = sp.Integer(0)
    return [[z, -ss, cs * ct], [z, cs, ss * ct], [sp.Integer(1), z, -st]]


def body_rate_matrix(v: SymbolicVehicle) -> list:
    """``W = R_b^T T``: body angular velocity = ``W @ d(phi_b)/dt``, (3, 3).

    Written in closed form (it depends on theta and phi only) so that no
    ``sin^2 + cos^2`` survives in the expressions; a test checks it equals ``R_b^T T``.
    """
    _, (st, ct), (sr, cr) = (v.sc[a] for a in v.angles)
    z = sp.Integer(0)
    return [[-st, z, sp.Integer(1)], [ct * sr, cr, z], [ct * cr, -sr, z]]


@dataclass
class ArmFrame:
    """Joint ``i`` in B: joint origin and unit axis, and the child link frame (R, p)."""

    type: str
    origin: list  # (3,) joint origin in B
    axis: list  # (3,) unit axis in B
    R: list  # (3, 3) link frame to B
    p: list  # (3,) link frame origin in B


def _axis_rotation(axis, s, c) -> list:
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    k2 = k @ k
    return [[num(float(i == j)) + s * num(k[i, j]) + (1 - c) * num(k2[i, j]) for j in range(3)] for i in range(3)]


def arm_frames(v: SymbolicVehicle) -> list:
    """Forward kinematics of the arm in B, one :class:`ArmFrame` per joint (URDF semantics)."""

    def build():
        prog = v.prog
        R = eye(3)
        p = [sp.Integer(0)] * 3
        frames = []
        for i, (joint, qi) in enumerate(zip(v.spec.joints, v.q)):
            Ro = _numeric_matrix(rpy_to_matrix(joint.origin_rpy))
            origin = bind(prog, add(p, matvec(R, [num(x) for x in joint.origin_xyz])), f"o{i + 1}_")
            Rj = bind(prog, matmul(R, Ro), f"Rj{i + 1}_")
            axis = bind(prog, matvec(Rj, [num(a) for a in joint.axis]), f"a{i + 1}_")
            if joint.type == "revolute":
                s, c = v.sc[qi]
                R = bind(prog, matmul(Rj, _axis_rotation(joint.axis, s, c)), f"R{i + 1}_")
                p = origin
            else:
                R = Rj
                p = bind(prog, [origin[k] + axis[k] * qi for k in range(3)], f"p{i + 1}_")
            frames.append(ArmFrame(joint.type, origin, axis, R, p))
        return frames

    return cached(v, "frames", build)


def ee_frame_in_base(v: SymbolicVehicle) -> tuple[list, list]:
    """``(p_eb^b, R_e^b)``: end-effector position (3,) and orientation (3, 3) in B, eq. (1)-(2)."""

    def build():
        frames = arm_frames(v)
        R, p = (frames[-1].R, frames[-1].p) if frames else (eye(3), [sp.Integer(0)] * 3)
        ee = v.spec.end_effector
        p_eb = bind(v.prog, add(p, matvec(R, [num(x) for x in ee.origin_xyz])), "peb")
        R_eb = bind(v.prog, matmul(R, _numeric_matrix(rpy_to_matrix(ee.origin_rpy))), "Reb")
        return p_eb, R_eb

    return cached(v, "ee_b", build)


def point_jacobian(v: SymbolicVehicle, r, upto: int) -> list:
    """Linear-velocity Jacobian (in B, w.r.t. ``dq``) of a point ``r`` (B) on link ``upto``, (3, n).

    Columns of joints after ``upto`` (1-based link index) are zero.
    """
    frames = arm_frames(v)
    cols = []
    for j, f in enumerate(frames):
        if j >= upto:
            cols.append([sp.Integer(0)] * 3)
        elif f.type == "revolute":
            cols.append(cross(f.axis, [r[k] - f.origin[k] for k in range(3)]))
        else:
            cols.append(list(f.axis))
    return transpose(cols) if cols else [[] for _ in range(3)]


def angular_jacobian(v: SymbolicVehicle, upto: int) -> list:
    """Angular-velocity Jacobian (in B, w.r.t. ``dq``) of link ``upto``, (3, n)."""
    frames = arm_frames(v)
    cols = []
    for j, f in enumerate(frames):
        if j < upto and f.type == "revolute":
            cols.append(list(f.axis))
        else:
            cols.append([sp.Integer(0)] * 3)
    return transpose(cols) if cols else [[] for _ in range(3)]


def ee_pose(v: SymbolicVehicle) -> tuple[list, list]:
    """Eq. (1)-(2): ``p_e = p_b + R_b p_eb^b`` (3,), ``R_e = R_b R_e^b`` (3, 3), world frame."""
    R_b = base_rotation(v)
    p_eb, R_eb = ee_frame_in_base(v)
    p_e = bind(v.prog, add(v.chi[:3], matvec(R_b, p_eb)), "pe")
    R_e = bind(v.prog, matmul(R_b, R_eb), "Re")
    return p_e, R_e


def generate_ee_pose(v: SymbolicVehicle, em: Emitter) -> None:
    p_e, R_e = ee_pose(v)
    em.function(
        "ee_pose",
        "End-effector pose, eq. (1)-(2).",
        inputs=[em.chi],
        outputs=[
            ("p_e", [[e] for e in p_e], "(3,) m, world frame: end-effector position"),
            ("R_e", R_e, "(3, 3), end-effector frame to world"),
        ],
    )


def jacobians(v: SymbolicVehicle) -> tuple[list, list, list, list]:
    """Eq. (3)-(4): ``(J_gamma (6, 4+n), J_sigma (6, 2), J_b (6, 6), J_eb (6, n))``.

    ``v_e = [dp_e; omega_e] = J_gamma d(gamma) + J_sigma d(sigma_b)``, world frame,
    ``gamma = [p_b; psi; q]``, ``sigma_b = [theta; phi]``.
    """
    n = v.n
    R_b = base_rotation(v)
    p_eb, _ = ee_frame_in_base(v)
    r = bind(v.prog, matvec(R_b, p_eb), "rw")  # R_b p_eb^b, world
    T = euler_rate_matrix(v)
    J_b = zeros(6, 6)
    S = skew(r)
    for i in range(3):
        J_b[i][i] = sp.Integer(1)
        J_b[3 + i][3 + i] = sp.Integer(1)
        for j in range(3):
            J_b[i][3 + j] = -S[i][j]
    # J_b T_A: the angular columns are -S(r) T and T.
    JbTA = zeros(6, 6)
    ST = matmul([[-S[i][j] for j in range(3)] for i in range(3)], T)
    for i in range(3):
        JbTA[i][i] = sp.Integer(1)
        for j in range(3):
            JbTA[i][3 + j] = ST[i][j]
            JbTA[3 + i][3 + j] = T[i][j]
    JbTA = bind(v.prog, JbTA, "JbTA")
    Jp = point_jacobian(v, p_eb, n)
    Jw = angular_jacobian(v, n)
    Jeb_b = Jp + Jw  # (6, n) rows: linear then angular, in B
    J_eb = zeros(6, n)
    if n:
        top = matmul(R_b, Jeb_b[:3])
        bot = matmul(R_b, Jeb_b[3:])
        J_eb = bind(v.prog, top + bot, "Jeb")
    J_gamma = [JbTA[i][:4] + list(J_eb[i]) for i in range(6)]
    J_sigma = [JbTA[i][4:6] for i in range(6)]
    return J_gamma, J_sigma, J_b, J_eb


def generate_jacobians(v: SymbolicVehicle, em: Emitter) -> None:
    J_gamma, J_sigma, J_b, J_eb = jacobians(v)
    em.function(
        "jacobians",
        "Differential kinematics, eq. (3)-(5).",
        inputs=[em.chi],
        outputs=[
            ("J_gamma", J_gamma, f"(6, {4 + v.n}): v_e = J_gamma d(gamma) + J_sigma d(sigma_b), v_e = [dp_e (m/s); omega_e (rad/s)] world"),
            ("J_sigma", J_sigma, "(6, 2): columns of J_b T_A for (theta, phi)"),
            ("J_b", J_b, "(6, 6): eq. (4), world"),
            ("J_eb", J_eb if v.n else [[] for _ in range(6)], f"(6, {v.n}): eq. (4), arm Jacobian in world axes"),
        ],
    )


def generate_clik_kinematics(v: SymbolicVehicle, em: Emitter) -> None:
    """Pose and task Jacobians in one kernel: the CLIK (10) evaluates both at the same point."""
    p_e, R_e = ee_pose(v)
    J_gamma, J_sigma, _, _ = jacobians(v)
    em = em.trig_inputs()
    em.function(
        "clik_kinematics",
        "End-effector pose (1)-(2) and the CLIK Jacobians (3)-(5) at one point; the angles enter as sc.",
        inputs=[em.chi, em.sc],
        outputs=[
            ("p_e", [[e] for e in p_e], "(3,) m, world frame: end-effector position"),
            ("R_e", R_e, "(3, 3), end-effector frame to world"),
            ("J_gamma", J_gamma, f"(6, {4 + v.n}): v_e = J_gamma d(gamma) + J_sigma d(sigma_b), world"),
            ("J_sigma", J_sigma, "(6, 2): columns of J_b T_A for (theta, phi)"),
        ],
    )
