"""The free-flyer model: the same vehicle with Pinocchio's ``JointModelFreeFlyer`` as its root.

Coordinates (docs/conventions.md, "The free flyer"):

- ``q = [x, y, z, qx, qy, qz, qw, q_1..q_n]`` (``7 + n``): the world position of B's
  origin, the unit quaternion of ``R_b`` (B to world, Hamilton, scalar last), the joints;
- ``v = [v^B, omega^B, dq]`` (``6 + n``): the linear velocity of B's origin and the angular
  velocity, both in B, then the joint rates;
- ``u = [f^B, m^B, tau]``: the force and the moment about B's origin on the base, in B, then
  the joint torques; ``dv`` is the time derivative of ``v``'s components (Pinocchio's
  spatial acceleration of a free flyer).

These are the body coordinates ``nu`` in which ``dynamics.locked_mass_matrix`` is built
(``nu = Lambda dchi`` of the ZYX model), so the free flyer's mass matrix is that ``M(q)``
itself, with no ``Lambda``: its equations of motion are ``M(q) dv + h(q, v) = u``, regular
at every attitude.  ``h`` is one Newton-Euler pass (``newton_euler.newton_euler_pass``) from
the base's twist ``v[0:6]``; at ``dv = 0`` the base's spatial acceleration is zero and
gravity enters as the upward acceleration ``g R_b^T e_z`` (no ``-omega x v^B`` term: that
term of the ZYX pass comes from holding ``ddp = 0`` in the world, not ``dv^B = 0``).

The quaternion is used as given (Eigen's ``toRotationMatrix`` of a unit quaternion, as
Pinocchio does); the integrator keeps it unit (``runtime.freeflyer.integrate``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import sympy as sp

from .dynamics import command_wrench, commands_group, ldl_solve, locked_mass_matrix, locked_mass_matrix_full
from .emit import Emitter
from .kinematics import angular_jacobian, ee_frame_in_base, point_jacobian
from .linalg import add, bind, dot, matmul, matvec, skew, transpose, zeros
from .newton_euler import newton_euler_pass
from .program import num
from .vehicle import SymbolicVehicle, cached

__all__ = [
    "FreeFlyerSymbols",
    "ff_symbols",
    "quaternion_rotation",
    "ff_mass_matrix",
    "ff_bias",
    "ff_gravity",
    "ff_ee_pose",
    "ff_jacobian",
    "GENERATORS",
]


@dataclass(frozen=True)
class FreeFlyerSymbols:
    """The free flyer's own inputs; position, joints and joint rates are the ZYX vehicle's symbols.

    Attributes
    ----------
    quat : list of sympy.Symbol, (4,)
        ``[qx, qy, qz, qw]``, unit quaternion of ``R_b``.
    vB, wB : list of sympy.Symbol, (3,)
        Linear velocity of B's origin (m/s) and angular velocity (rad/s), in B.
    q, v : list, (7 + n,), (6 + n,)
        The configuration and velocity in the order of the kernels' inputs.
    """

    quat: list
    vB: list
    wB: list
    q: list
    v: list


def ff_symbols(v: SymbolicVehicle) -> FreeFlyerSymbols:
    """The free flyer's symbols of ``v`` (created once, after the ZYX ones)."""

    def build():
        quat = [v.prog.input(nm) for nm in ("qx", "qy", "qz", "qw")]
        vB = [v.prog.input(nm) for nm in ("vx_B", "vy_B", "vz_B")]
        wB = [v.prog.input(nm) for nm in ("wx_B", "wy_B", "wz_B")]
        return FreeFlyerSymbols(quat, vB, wB, [*v.chi[:3], *quat, *v.q], [*vB, *wB, *v.dchi[6:]])

    return cached(v, "ff_symbols", build)


def quaternion_rotation(v: SymbolicVehicle) -> list:
    """``R_b`` (3, 3), B to world, of the unit quaternion ``[qx, qy, qz, qw]`` (Eigen's ``toRotationMatrix``)."""

    def build():
        x, y, z, w = ff_symbols(v).quat
        two = sp.Integer(2)
        return bind(
            v.prog,
            [
                [1 - two * (y * y + z * z), two * (x * y - z * w), two * (x * z + y * w)],
                [two * (x * y + z * w), 1 - two * (x * x + z * z), two * (y * z - x * w)],
                [two * (x * z - y * w), two * (y * z + x * w), 1 - two * (x * x + y * y)],
            ],
            "Rq",
        )

    return cached(v, "ff_R", build)


def ff_mass_matrix(v: SymbolicVehicle) -> list:
    """``M(q)`` (6 + n, 6 + n) in ``v = [v^B; omega^B; dq]``: :func:`dynamics.locked_mass_matrix` (joints only)."""
    return locked_mass_matrix_full(v)


def _gravity_accel(v: SymbolicVehicle) -> list:
    """``g R_b^T e_z`` (3,), m/s^2 in B: gravity as an upward acceleration of the base."""
    R = quaternion_rotation(v)
    grav = num(v.spec.gravity)
    return cached(v, "ff_ag", lambda: bind(v.prog, [grav * R[2][k] for k in range(3)], "agB"))


def ff_bias(v: SymbolicVehicle) -> list:
    """``h(q, v)`` (6 + n,): Pinocchio's ``nonLinearEffects``, one Newton-Euler pass at ``dv = 0``."""

    def build():
        s = ff_symbols(v)
        z = [sp.Integer(0)] * 3
        f_B, n_B, tau = newton_euler_pass(v, s.wB, s.vB, z, _gravity_accel(v), v.dchi[6:])
        return list(f_B) + list(n_B) + list(tau)

    return cached(v, "ff_h", build)


def ff_gravity(v: SymbolicVehicle) -> list:
    """``g(q) = M(q) [g R_b^T e_z; 0; 0]`` (6 + n,): the bias at ``v = 0`` (Pinocchio's generalized gravity)."""

    def build():
        M = locked_mass_matrix_full(v)
        a = _gravity_accel(v)
        return [v.prog.define(sum((M[i][k] * a[k] for k in range(3)), sp.Integer(0)), "gff") for i in range(v.nq)]

    return cached(v, "ff_g", build)


def ff_energy(v: SymbolicVehicle) -> tuple:
    """``(T, V)``: kinetic energy ``v^T M v / 2`` and potential ``g (m z + e_z^T R_b m c)`` (J; zero at z = 0)."""
    s = ff_symbols(v)
    M = locked_mass_matrix_full(v)
    T = sp.Rational(1, 2) * dot(s.v, matvec(M, s.v))
    L = locked_mass_matrix(v)
    R = quaternion_rotation(v)
    V = num(v.spec.gravity) * (L["m"] * v.chi[2] + dot(R[2], L["mc"]))
    return T, V


def ff_ee_pose(v: SymbolicVehicle) -> tuple[list, list]:
    """``p_e = p_b + R_b p_eb^b`` (3,), ``R_e = R_b R_e^b`` (3, 3), world frame (eq. (1)-(2) with the quaternion's ``R_b``)."""

    def build():
        R = quaternion_rotation(v)
        p_eb, R_eb = ee_frame_in_base(v)
        p_e = bind(v.prog, add(v.chi[:3], matvec(R, p_eb)), "pef")
        R_e = bind(v.prog, matmul(R, R_eb), "Ref")
        return p_e, R_e

    return cached(v, "ff_ee", build)


def ff_jacobian(v: SymbolicVehicle) -> list:
    """``J`` (6, 6 + n): ``[dp_e; omega_e] = J v``, world axes (Pinocchio's frame Jacobian, LOCAL_WORLD_ALIGNED).

    ``dp_e = R_b (v^B + omega^B x p_eb^b + Jp dq)`` and ``omega_e = R_b (omega^B + Jw dq)``,
    ``Jp``, ``Jw`` the arm's Jacobians in B (eq. (4)).
    """

    def build():
        n = v.n
        R = quaternion_rotation(v)
        p_eb, _ = ee_frame_in_base(v)
        S = skew(p_eb)
        Jp = point_jacobian(v, p_eb, n)
        Jw = angular_jacobian(v, n)
        top = [[sp.Integer(int(i == j)) for j in range(3)] + [-S[i][j] for j in range(3)] + list(Jp[i]) for i in range(3)]
        bot = [[sp.Integer(0)] * 3 + [sp.Integer(int(i == j)) for j in range(3)] + list(Jw[i]) for i in range(3)]
        return bind(v.prog, matmul(R, top) + matmul(R, bot), "Jff")

    return cached(v, "ff_J", build)


# ---------------------------------------------------------------- generators

_Q_DOC = ("({n},) free-flyer configuration [x y z (m, world: B's origin); qx qy qz qw (unit quaternion of R_b, "
          "B to world, scalar last); q_1..q_n (rad or m)]")
_V_DOC = ("({n},) free-flyer velocity [v^B (m/s: B's origin, in B); omega^B (rad/s, in B); dq (rad/s or m/s)]")


def ff_emitter(v: SymbolicVehicle, em: Emitter) -> Emitter:
    """A sibling emitter whose inputs are the free flyer's ``q`` and ``v`` (functions recorded with ``em``'s)."""
    view = em.__dict__.get("_ff_view")
    if view is None:
        s = ff_symbols(v)
        view = Emitter(v, em.out_dir, source_name=em.source_name)
        view.functions, view.sx_functions = em.functions, em.sx_functions
        # the position, joint and joint-rate symbols are the ZYX vehicle's: bind them to q and v here
        view.ff_q = view._group("q", 7 + v.n, _Q_DOC.format(n=7 + v.n), s.q)
        view.ff_v = view._group("v", 6 + v.n, _V_DOC.format(n=6 + v.n), s.v)
        em.__dict__["_ff_view"] = view
    return view


def _col(vec) -> list:
    return [[e] for e in vec]


def _solve(v: SymbolicVehicle, e: Emitter, rhs: ca.SX) -> ca.SX:
    """``M(q)^{-1} rhs`` by the unrolled LDL^T of ``dynamics.ldl_solve``."""
    return ldl_solve(e.sx(ff_mass_matrix(v)), rhs)


def _bias_sx(v: SymbolicVehicle, e: Emitter) -> ca.SX:
    return e.sx(_col(ff_bias(v)))


def generate_ff_ee_pose(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    p_e, R_e = ff_ee_pose(v)
    e.function(
        "ff_ee_pose",
        "Free flyer: end-effector pose, eq. (1)-(2), R_b from the quaternion.",
        inputs=[e.ff_q],
        outputs=[("p_e", _col(p_e), "(3,) m, world frame: end-effector position"),
                 ("R_e", R_e, "(3, 3), end-effector frame to world")],
    )


def generate_ff_jacobians(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    e.function(
        "ff_jacobians",
        "Free flyer: end-effector Jacobian, [dp_e; omega_e] = J v in world axes (Pinocchio LOCAL_WORLD_ALIGNED).",
        inputs=[e.ff_q],
        outputs=[("J", ff_jacobian(v), f"(6, {6 + v.n}): rows dp_e (m/s), omega_e (rad/s), world axes; columns v")],
    )


def generate_ff_mass_matrix(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    e.function(
        "ff_mass_matrix",
        "Free flyer: mass matrix M(q) in v = [v^B; omega^B; dq] (Pinocchio's crba), symmetric positive definite.",
        inputs=[e.ff_q, *e.model_inputs()],
        outputs=[("M", ff_mass_matrix(v), f"({6 + v.n}, {6 + v.n}) kg, kg m, kg m^2 by block")],
    )


def generate_ff_gravity(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    e.function(
        "ff_gravity",
        "Free flyer: generalized gravity g(q) (Pinocchio's computeGeneralizedGravity).",
        inputs=[e.ff_q, *e.model_inputs()],
        outputs=[("g", _col(ff_gravity(v)), f"({6 + v.n},) [N (B); N m (B, about B's origin); N m or N]")],
    )


def generate_ff_bias(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    e.function(
        "ff_bias",
        "Free flyer: bias h(q, v) = C(q, v) v + g(q) by recursive Newton-Euler (Pinocchio's nonLinearEffects).",
        inputs=[e.ff_q, e.ff_v, *e.model_inputs()],
        outputs=[("h", _col(ff_bias(v)), f"({6 + v.n},) [N (B); N m (B, about B's origin); N m or N]")],
    )


def generate_ff_energy(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    T, V = ff_energy(v)
    e.function(
        "ff_energy",
        "Free flyer: kinetic and potential energy.",
        inputs=[e.ff_q, e.ff_v, *e.model_inputs()],
        outputs=[("T", [[T]], "(1,) J kinetic"), ("V", [[V]], "(1,) J potential (zero at z = 0)")],
    )


def generate_ff_forward_dynamics(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    u = e.group("u", 6 + v.n, f"({6 + v.n},) generalized force [f^B (N, in B); m^B (N m, about B's origin, in B); "
                              "tau_1..n (N m or N)]")
    e.function(
        "ff_forward_dynamics",
        "Free flyer: dv from M(q) dv = u - h(q, v) (Pinocchio's aba), unrolled LDL^T of M(q).",
        inputs=[e.ff_q, e.ff_v, u, *e.model_inputs()],
        outputs=[("dv", _solve(v, e, u.sx - _bias_sx(v, e)), f"({6 + v.n},) dv/dt [m/s^2 (B); rad/s^2 (B); rad/s^2 or m/s^2]")],
    )


def generate_ff_fd_commands(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    c = commands_group(v, e)
    e.function(
        "ff_fd_commands",
        "Free flyer: forward dynamics under the actuator commands, M(q) dv = [W c_base; tau] - h(q, v) "
        "(the actuator's body wrench matrix W, as fd_commands).",
        inputs=[e.ff_q, e.ff_v, c, *e.model_inputs()],
        outputs=[("dv", _solve(v, e, command_wrench(v, c.sx) - _bias_sx(v, e)), f"({6 + v.n},) dv/dt")],
    )


def generate_ff_fd_external(v: SymbolicVehicle, em: Emitter) -> None:
    e = ff_emitter(v, em)
    c = commands_group(v, e)
    w = e.group("w_ext", 6, "(6,) external wrench on the base at B's origin, body frame B: "
                            "[f_x f_y f_z (N); m_x m_y m_z (N m)]")
    rhs = command_wrench(v, c.sx) + ca.vertcat(w.sx, ca.SX.zeros(v.n, 1)) - _bias_sx(v, e)
    e.function(
        "ff_fd_external",
        "Free flyer: forward dynamics under the actuator commands and an external base wrench at B's origin "
        "(in B, added to the command wrench row for row: no coordinate map in the free flyer).",
        inputs=[e.ff_q, e.ff_v, c, w, *e.model_inputs()],
        outputs=[("dv", _solve(v, e, rhs), f"({6 + v.n},) dv/dt")],
    )


#: The free flyer's generators, in the order of ``contract.signatures.SIGNATURES``.
GENERATORS = (
    generate_ff_ee_pose,
    generate_ff_jacobians,
    generate_ff_mass_matrix,
    generate_ff_gravity,
    generate_ff_bias,
    generate_ff_energy,
    generate_ff_forward_dynamics,
    generate_ff_fd_commands,
    generate_ff_fd_external,
)
