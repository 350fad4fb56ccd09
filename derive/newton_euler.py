"""Recursive Newton-Euler bias forces ``h = B(chi, dchi) dchi + g(chi)`` in O(n) operations.

The Christoffel route (``dynamics.bias_forces``) differentiates every entry of
``A`` and costs O(n^3)-O(n^4) operations; forward dynamics only needs the
product ``B dchi + g``, which the recursive Newton-Euler algorithm gives
directly.  Both are exact and a test checks they agree.

Body coordinates: the base twist ``[omega^B; v^B] = [W dphi; R_b^T dp]``; with
``ddchi = 0`` its time derivative is ``[dW dphi; -omega^B x v^B]``, and gravity
enters as an upward acceleration of the base (``R_b^T g e_z``).  The arm is the
usual outward velocity/acceleration pass and inward force pass in link
coordinates (spatial vectors ``[angular; linear]``).  Generalized forces map back
through ``Lambda^T``: ``[R_b f^B; W^T n^B; tau]``.
"""

from __future__ import annotations

import sympy as sp

from amv_codegen.spec.model import rpy_to_matrix

from .kinematics import _axis_rotation, _numeric_matrix, base_rotation, body_rate_matrix
from .linalg import add, bind, cross, matvec, transpose, matmul
from .program import num
from .vehicle import SymbolicVehicle, cached

__all__ = ["rnea_bias", "rnea_bias_body", "newton_euler_pass"]


def _body_force(prog, m, h, I_o, w, vlin, dw, alin, tag):
    """Spatial force ``I a + v x* I v`` of a body with mass ``m``, first moment ``h = m c``
    and rotational inertia ``I_o`` about the frame origin, all in the body frame."""
    # I v = [I_o w + h x v; m v - h x w]
    nv = add(matvec(I_o, w), cross(h, vlin))
    fv = [m * vlin[k] - cross(h, w)[k] for k in range(3)]
    nv, fv = bind(prog, nv, f"nv{tag}"), bind(prog, fv, f"fv{tag}")
    # I a = [I_o dw + h x a; m a - h x dw]
    na = add(matvec(I_o, dw), cross(h, alin))
    fa = [m * alin[k] - cross(h, dw)[k] for k in range(3)]
    # v x* f = [w x n + v x f; w x f]
    n = add(add(na, cross(w, nv)), cross(vlin, fv))
    f = add(fa, cross(w, fv))
    return bind(prog, n, f"n{tag}"), bind(prog, f, f"f{tag}")


def _inertia_about_origin(m, c, I_c):
    """``I_o = I_c + m (|c|^2 1 - c c^T)``, (3, 3)."""
    cc = sum(ci * ci for ci in c)
    return [[I_c[i][j] + m * ((cc if i == j else 0) - c[i] * c[j]) for j in range(3)] for i in range(3)]


def rnea_bias(v: SymbolicVehicle) -> list:
    """``h(chi, dchi) = B dchi + g`` by recursive Newton-Euler, (nq,)."""
    return cached(v, "rnea", lambda: _rnea(v))[1]


def rnea_bias_body(v: SymbolicVehicle) -> list:
    """The same bias in body coordinates, ``h_nu = [f^B; n^B; tau]`` with ``h = Lambda^T h_nu``, (nq,)."""
    return cached(v, "rnea", lambda: _rnea(v))[0]


def _rnea(v: SymbolicVehicle) -> tuple[list, list]:
    """``(h_nu, h)``: one Newton-Euler pass, both coordinate forms."""
    prog = v.prog
    R_b = base_rotation(v)
    W = body_rate_matrix(v)
    dphi = v.dchi[3:6]
    w = bind(prog, matvec(W, dphi), "wB")
    vlin = bind(prog, matvec(transpose(R_b), v.dchi[:3]), "vB")
    # d/dt (W dphi) at ddphi = 0
    dW = [[prog.d_expr(W[i][j], v.chi[4]) * v.dchi[4] + prog.d_expr(W[i][j], v.chi[5]) * v.dchi[5] for j in range(3)] for i in range(3)]
    dw = bind(prog, matvec(dW, dphi), "dwB")
    grav = num(v.spec.gravity)
    alin = bind(prog, [-cross(w, vlin)[k] + grav * R_b[2][k] for k in range(3)], "aB")
    f_B, n_B, tau = newton_euler_pass(v, w, vlin, dw, alin, v.dchi[6:])
    h_p = matvec(R_b, f_B)
    h_a = matvec(transpose(W), n_B)
    return f_B + n_B + tau, [prog.define(e, "hr") for e in h_p + h_a] + tau


def newton_euler_pass(v: SymbolicVehicle, w, vlin, dw, alin, dq) -> tuple[list, list, list]:
    """One Newton-Euler pass from the base's twist and acceleration: ``(f^B, n^B, tau)``.

    Parameters
    ----------
    v : SymbolicVehicle
    w, vlin : list, (3,)
        The base's angular velocity (rad/s) and the linear velocity of B's origin (m/s), in B.
    dw, alin : list, (3,)
        Their spatial acceleration in B (rad/s^2, m/s^2), gravity included as an upward
        acceleration ``g R_b^T e_z``.
    dq : list, (n,)
        Joint rates (rad/s or m/s); the joint accelerations are zero.

    Returns
    -------
    f_B, n_B : list, (3,)
        Force (N) and moment about B's origin (N m) on the base, in B.
    tau : list, (n,)
        Joint torques (N m) or forces (N).
    """
    prog = v.prog
    # The payload (a point mass rigidly attached to the last body, or to the base
    # without an arm) is folded into that body's inertial parameters: one body force, not two.
    ee = v.spec.end_effector
    m_pl, *c_pl = v.payload_terms
    c_last = bind(prog, add([num(x) for x in ee.origin_xyz], matvec(_numeric_matrix(rpy_to_matrix(ee.origin_rpy)), c_pl)), "cplL")
    z3 = [[sp.Integer(0)] * 3 for _ in range(3)]
    pl = (m_pl, [m_pl * x for x in c_last], _inertia_about_origin(m_pl, c_last, z3))

    def with_payload(i, m, h, I_o):
        if i != v.n - 1 or m_pl == 0:
            return m, h, I_o
        return m + pl[0], add(h, pl[1]), add(I_o, pl[2])

    # outward pass
    links = []
    wp, vp, dwp, ap = w, vlin, dw, alin
    for i, (joint, body, qi, dqi) in enumerate(zip(v.spec.joints, v.links, v.q, dq)):
        tag = f"{i + 1}_"
        Ro = _numeric_matrix(rpy_to_matrix(joint.origin_rpy))
        axis = [num(a) for a in joint.axis]
        xyz = [num(x) for x in joint.origin_xyz]
        if joint.type == "revolute":
            s, c = v.sc[qi]
            R_rel = bind(prog, matmul(Ro, _axis_rotation(joint.axis, s, c)), f"Rr{tag}")
            r = xyz
        else:
            R_rel = Ro
            r = bind(prog, add(xyz, [e * qi for e in matvec(Ro, axis)]), f"rr{tag}")
        E = transpose(R_rel)  # parent -> child coordinates
        # child twist: w = E w_p (+ axis dq); v = E (v_p + w_p x r) (+ axis dq)
        w_c = matvec(E, wp)
        v_c = matvec(E, add(vp, cross(wp, r)))
        dw_c = matvec(E, dwp)
        a_c = matvec(E, add(ap, cross(dwp, r)))  # spatial (not classical) acceleration: no w x (w x r)
        w_c, v_c = bind(prog, w_c, f"wx{tag}"), bind(prog, v_c, f"vx{tag}")
        if joint.type == "revolute":
            sq = [a * dqi for a in axis]
            # a = X a_p + v x (S dq): angular w x sq, linear v x sq
            dw_c = add(dw_c, cross(w_c, sq))
            a_c = add(a_c, cross(v_c, sq))
            w_c = bind(prog, add(w_c, sq), f"w{tag}")
            v_new = v_c
        else:
            sq = [a * dqi for a in axis]
            a_c = add(a_c, cross(w_c, sq))
            v_new = bind(prog, add(v_c, sq), f"v{tag}")
        dw_c, a_c = bind(prog, dw_c, f"dw{tag}"), bind(prog, a_c, f"a{tag}")
        m, com, I_c = body.mass, body.com, body.inertia
        h = [m * x for x in com]
        I_o = _inertia_about_origin(m, com, I_c)
        n_i, f_i = _body_force(prog, *with_payload(i, m, h, I_o), w_c, v_new, dw_c, a_c, tag)
        links.append({"E": E, "r": r, "n": n_i, "f": f_i, "type": joint.type, "axis": axis})
        wp, vp, dwp, ap = w_c, v_new, dw_c, a_c

    # inward pass
    n_up, f_up = [sp.Integer(0)] * 3, [sp.Integer(0)] * 3
    tau = [None] * v.n
    for i in reversed(range(v.n)):
        L = links[i]
        n_i = add(L["n"], n_up)
        f_i = add(L["f"], f_up)
        n_i, f_i = bind(prog, n_i, f"nt{i + 1}_"), bind(prog, f_i, f"ft{i + 1}_")
        tau[i] = prog.define(sum(a * x for a, x in zip(L["axis"], n_i if L["type"] == "revolute" else f_i)), "tau")
        # to parent coordinates: f_p = E^T f, n_p = E^T n + r x f_p
        Et = transpose(L["E"])
        f_p = matvec(Et, f_i)
        n_p = add(matvec(Et, n_i), cross(L["r"], f_p))
        n_up, f_up = bind(prog, n_p, f"np{i + 1}_"), bind(prog, f_p, f"fp{i + 1}_")

    m_b, c_b = v.base.mass, v.base.com
    if any(c != 0 for c in c_b):  # frame B off the base's CoM: first moment and inertia about B's origin
        base = (m_b, [m_b * c for c in c_b], _inertia_about_origin(m_b, c_b, v.base.inertia))
    else:
        base = (m_b, [sp.Integer(0)] * 3, v.base.inertia)
    if v.n == 0 and m_pl != 0:
        base = (base[0] + pl[0], add(base[1], pl[1]), add(base[2], pl[2]))
    n_b, f_b = _body_force(prog, *base, w, vlin, dw, alin, "b")
    n_B, f_B = add(n_b, n_up), add(f_b, f_up)
    f_B, n_B = bind(prog, f_B, "fB"), bind(prog, n_B, "nB")
    return f_B, n_B, tau
