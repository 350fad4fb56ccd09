"""Euler-Lagrange model, eq. (8)-(9), with the generators that emit it.

``A`` is assembled from the bodies' Jacobians and inertias in body-local
coordinates: with ``nu = [R_b^T dp_b; omega^B; dq] = Lambda dchi``,
``Lambda = blockdiag(R_b^T, W, I)``, the kinetic energy is ``nu^T M(q) nu / 2``
with a "locked" mass matrix ``M(q)`` that depends on the joints only, and
``A = Lambda^T M Lambda``.  The translational block is ``m_total I``
exactly (no ``R_b R_b^T`` is ever formed).  ``g`` is the gradient of the
potential energy; ``B`` comes from the Christoffel symbols of the first kind
(CONVENTIONS.md).  Forward dynamics solves ``A ddchi = u - B dchi - g`` with
an LDL^T factorization written out in the generated code (``A`` is SPD); the
product ``B dchi + g`` it needs is computed by recursive Newton-Euler
(``newton_euler.py``, O(n) operations), which equals the Christoffel form
exactly (tests compare the two).
"""

from __future__ import annotations

import casadi as ca
import sympy as sp

from amv_codegen.contract.actuators import actuator_for

from .emit import Emitter
from .kinematics import (
    angular_jacobian,
    arm_frames,
    base_rotation,
    body_rate_matrix,
    ee_frame_in_base,
    point_jacobian,
)
from .newton_euler import rnea_bias, rnea_bias_body
from .linalg import add, bind, dot, matmul, matvec, skew, transpose, zeros
from .program import num
from .vehicle import SymbolicVehicle, cached

__all__ = [
    "bodies",
    "locked_mass_matrix",
    "mass_matrix",
    "potential_energy",
    "gravity_vector",
    "mass_matrix_rate",
    "coriolis_matrix",
    "bias_forces",
    "input_matrix",
    "ldl_solve",
    "generate_mass_matrix",
    "generate_gravity",
    "generate_coriolis_matrix",
    "generate_bias",
    "generate_energy",
    "generate_input_matrix",
    "generate_generalized_force",
    "generate_forward_dynamics",
    "generate_inverse_dynamics",
    "generate_fd_derivatives",
    "generate_fd_commands",
    "generate_link_points",
    "generate_command_response",
    "generate_fd_external",
    "body_solve",
    "generate_mass_matrix_rate",
]


def bodies(v: SymbolicVehicle) -> list[dict]:
    """Each body in B: mass, CoM ``c`` (3,), rotational inertia ``I`` (3, 3) about the CoM,
    and its Jacobians ``Jc`` (3, n), ``Jw`` (3, n) w.r.t. ``dq``.  Base, links, payload."""

    def build():
        prog = v.prog
        out = [{"m": v.base.mass, "c": list(v.base.com), "I": v.base.inertia, "Jc": None, "Jw": None}]
        for i, (frame, link) in enumerate(zip(arm_frames(v), v.links)):
            c = bind(prog, add(frame.p, matvec(frame.R, link.com)), f"c{i + 1}_")
            IB = bind(prog, matmul(matmul(frame.R, link.inertia), transpose(frame.R)), f"I{i + 1}_")
            Jc = bind(prog, point_jacobian(v, c, i + 1), f"Jc{i + 1}_")
            Jw = angular_jacobian(v, i + 1)
            out.append({"m": link.mass, "c": c, "I": IB, "Jc": Jc, "Jw": Jw})
        m_pl, *c_pl = v.payload_terms
        p_eb, R_eb = ee_frame_in_base(v)
        c = bind(prog, add(p_eb, matvec(R_eb, c_pl)), "cpl")
        Jc = bind(prog, point_jacobian(v, c, v.n), "Jcpl") if v.n else None
        out.append({"m": m_pl, "c": c, "I": None, "Jc": Jc, "Jw": None})
        return out

    return cached(v, "bodies", build)


def locked_mass_matrix(v: SymbolicVehicle) -> dict:
    """Blocks of ``M(q)`` in body coordinates ``nu = [v^B; omega^B; dq]``.

    Returns a dict with ``m`` (total mass, kg), ``mc`` (3,) first moment in B,
    ``vw`` (3, 3), ``vq`` (3, n), ``ww`` (3, 3), ``wq`` (3, n), ``qq`` (n, n).
    """

    def build():
        prog, n = v.prog, v.n
        m_tot = sp.Integer(0)
        mc = [sp.Integer(0)] * 3
        ww = zeros(3, 3)
        vq, wq, qq = zeros(3, n), zeros(3, n), zeros(n, n)
        for b in bodies(v):
            m, c = b["m"], b["c"]
            m_tot += m
            mc = [mc[k] + m * c[k] for k in range(3)]
            cc = dot(c, c)
            for i in range(3):
                for j in range(3):
                    ww[i][j] += m * ((cc if i == j else 0) - c[i] * c[j])
            if b["I"] is not None:
                ww = add(ww, b["I"])
            if n and b["Jc"] is not None:
                Jc = b["Jc"]
                vq = add(vq, [[m * x for x in row] for row in Jc])
                wq = add(wq, [[m * x for x in row] for row in matmul(skew(c), Jc)])
                qq = add(qq, [[m * x for x in row] for row in matmul(transpose(Jc), Jc)])
            if n and b["Jw"] is not None:
                IJw = matmul(b["I"], b["Jw"])
                wq = add(wq, IJw)
                qq = add(qq, matmul(transpose(b["Jw"]), IJw))
        m_tot = prog.define(m_tot, "mtot")
        mc = bind(prog, mc, "mc")
        vw = [[-e for e in row] for row in skew(mc)]
        # Symmetrize qq and ww by construction: bind the upper triangle once.
        def sym_bind(M, tag):
            k = len(M)
            out = zeros(k, k)
            for i in range(k):
                for j in range(i, k):
                    out[i][j] = out[j][i] = prog.define(M[i][j], tag)
            return out

        return {
            "m": m_tot,
            "mc": mc,
            "vw": vw,
            "vq": bind(prog, vq, "Mvq") if n else vq,
            "ww": sym_bind(ww, "Mww"),
            "wq": bind(prog, wq, "Mwq") if n else wq,
            "qq": sym_bind(qq, "Mqq") if n else qq,
        }

    return cached(v, "locked", build)


def mass_matrix(v: SymbolicVehicle) -> list:
    """Eq. (8): ``A(chi) = Lambda^T M(q) Lambda``, (nq, nq), symmetric by construction."""

    def build():
        prog, n, nq = v.prog, v.n, v.nq
        M = locked_mass_matrix(v)
        R_b = base_rotation(v)
        W = body_rate_matrix(v)
        Wt = transpose(W)
        blocks = {
            "pa": matmul(matmul(R_b, M["vw"]), W),
            "pq": matmul(R_b, M["vq"]) if n else [],
            "aa": matmul(matmul(Wt, M["ww"]), W),
            "aq": matmul(Wt, M["wq"]) if n else [],
        }
        A = zeros(nq, nq)

        def put(i, j, e):
            s = prog.define(e, "A")
            A[i][j] = A[j][i] = s

        for i in range(3):
            put(i, i, M["m"])
            for j in range(3):
                put(i, 3 + j, blocks["pa"][i][j])
                for k in range(n):
                    put(i, 6 + k, blocks["pq"][i][k])
        for i in range(3):
            for j in range(i, 3):
                put(3 + i, 3 + j, blocks["aa"][i][j])
            for k in range(n):
                put(3 + i, 6 + k, blocks["aq"][i][k])
        for i in range(n):
            for j in range(i, n):
                put(6 + i, 6 + j, M["qq"][i][j])
        return A

    return cached(v, "A", build)


def potential_energy(v: SymbolicVehicle) -> sp.Expr:
    """``V = g (m_total z + e_z^T R_b sum_i m_i c_i)``, J (gravity along -z of the world)."""

    def build():
        M = locked_mass_matrix(v)
        R_b = base_rotation(v)
        grav = num(v.spec.gravity)
        return v.prog.define(grav * (M["m"] * v.chi[2] + dot(R_b[2], M["mc"])), "V")

    return cached(v, "V", build)


def gravity_vector(v: SymbolicVehicle) -> list:
    """``g(chi) = dV/dchi``, (nq,)."""
    return cached(v, "g", lambda: [v.prog.d(potential_energy(v), x, "g") for x in v.chi])


def mass_matrix_rate(v: SymbolicVehicle) -> list:
    """``dA/dt = sum_k (dA/dchi_k) dchi_k``, (nq, nq), as one directional derivative along ``dchi``."""

    def build():
        t = v.prog.direction("t_dchi", dict(zip(v.chi, v.dchi)))
        A = mass_matrix(v)
        nq = v.nq
        out = zeros(nq, nq)
        for i in range(nq):
            for j in range(i, nq):
                out[i][j] = out[j][i] = v.prog.d(A[i][j], t, "Ad")
        return out

    return cached(v, "Adot", build)


def _Ddchi(v: SymbolicVehicle) -> list:
    """``V_i = (dA/dchi_i) dchi = d(A dchi)/dchi_i``: row i of the result, (nq, nq).

    Differentiating the vector ``A dchi`` costs nq^2 derivatives instead of the nq^3 / 2 of every ``dA/dchi_k``.
    """

    def build():
        A = mass_matrix(v)
        p = bind(v.prog, matvec(A, v.dchi), "Ap")
        return [[v.prog.d(pk, x, "Vd") for pk in p] for x in v.chi]

    return cached(v, "Vd", build)


def coriolis_matrix(v: SymbolicVehicle) -> list:
    """``B_ij = sum_k 1/2 (dA_ij/dchi_k + dA_ik/dchi_j - dA_jk/dchi_i) dchi_k``, (nq, nq).

    Written as ``B = (dA/dt + [V_j]_i - [V_i]_j) / 2`` with ``V_j = (dA/dchi_j) dchi``.
    """
    Ad = mass_matrix_rate(v)
    Vd = _Ddchi(v)
    nq = v.nq
    half = sp.Rational(1, 2)
    return [[v.prog.define(half * (Ad[i][j] + Vd[j][i] - Vd[i][j]), "B") for j in range(nq)] for i in range(nq)]


def bias_forces(v: SymbolicVehicle) -> list:
    """``h = B dchi + g = (dA/dt) dchi - 1/2 [dchi^T (dA/dchi_i) dchi]_i + g``, (nq,)."""

    def build():
        Ad = mass_matrix_rate(v)
        Vd = _Ddchi(v)
        g = gravity_vector(v)
        half = sp.Rational(1, 2)
        return [
            v.prog.define(dot(Ad[i], v.dchi) - half * dot(Vd[i], v.dchi) + g[i], "h") for i in range(v.nq)
        ]

    return cached(v, "h", build)


def _wrench_terms(v: SymbolicVehicle) -> list[list[tuple[int, float]]]:
    """Per base command of the model's actuator, its body-wrench components ``[(row, coefficient), ...]``.

    From :meth:`amv_codegen.contract.actuators.Actuator.wrench_matrix` (rows: force
    along x_B, y_B, z_B, moment about them); zero coefficients are dropped so that a
    selection (the ideal wrench) costs no operation.
    """
    W = actuator_for(v.spec).wrench_matrix()
    return [[(r, float(W[r, j])) for r in range(6) if W[r, j] != 0.0] for j in range(W.shape[1])]


def _times(coef: float, x):
    """``coef * x`` without a multiplication when ``coef`` is 1 (a selection stays a selection)."""
    return x if coef == 1.0 else coef * x


def input_matrix(v: SymbolicVehicle) -> list:
    """Eq. (9) as ``u = G c`` for the actuator's commands ``c``, (nq, nu).

    A force along body axis ``a`` enters as ``R_b e_a`` (thrust along +z_B:
    ``[R_b e_z; 0; 0]``); a body moment about axis ``a`` maps through
    ``T^T R_b = W^T``; joint torques pass through.
    """
    n, nq = v.n, v.nq
    R_b = base_rotation(v)
    W = body_rate_matrix(v)
    terms = _wrench_terms(v)
    nb = len(terms)
    G = zeros(nq, nb + n)
    for j, col in enumerate(terms):
        for i in range(3):
            G[i][j] = sum([_times(c, R_b[i][r]) for r, c in col if r < 3], sp.Integer(0))
            G[3 + i][j] = sum([_times(c, W[r - 3][i]) for r, c in col if r >= 3], sp.Integer(0))
    for k in range(n):
        G[6 + k][nb + k] = sp.Integer(1)
    return G


def ldl_solve(A: ca.SX, b: ca.SX) -> ca.SX:
    """Solve ``A X = b`` for SPD ``A`` by an unrolled LDL^T, skipping structural zeros.

    ``b`` may have several columns; they share one factorization, and zero
    right-hand-side entries (unit columns) fold away in the substitutions.
    No pivoting is needed (``A`` is symmetric positive definite).  One
    division per pivot: the factor is kept as ``N = -L`` with ``-1/D``, because
    CasADi rewrites ``x * (1/d)`` into a division ``x/d`` (a division costs
    several multiplications) but leaves ``x * (-1/d)`` alone.
    """
    n = A.size1()
    a = [[A[i, j] for j in range(n)] for i in range(n)]
    N = [[None] * n for _ in range(n)]  # N = -L (strictly lower part)
    D, nDinv = [None] * n, [None] * n

    def nz(x):
        return not (x.is_zero())

    for j in range(n):
        d = a[j][j]
        for k in range(j):
            if nz(N[j][k]):
                d = d - N[j][k] * N[j][k] * D[k]
        D[j], nDinv[j] = d, -1 / d
        for i in range(j + 1, n):
            s = a[i][j]
            for k in range(j):
                if nz(N[i][k]) and nz(N[j][k]):
                    s = s - N[i][k] * N[j][k] * D[k]
            N[i][j] = s * nDinv[j] if nz(s) else ca.SX(0)
    cols = []
    for c in range(b.size2()):
        y = [None] * n  # L y = b
        for i in range(n):
            s = b[i, c]
            for k in range(i):
                if nz(N[i][k]) and nz(y[k]):
                    s = s + N[i][k] * y[k]
            y[i] = s
        x = [None] * n  # D L^T x = y
        for i in reversed(range(n)):
            s = ca.SX(0)
            for k in range(i + 1, n):
                if nz(N[k][i]) and nz(x[k]):
                    s = s + N[k][i] * x[k]
            x[i] = s - y[i] * nDinv[i] if nz(y[i]) else s
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


# ---------------------------------------------------------------- generators


def _col(vec) -> list:
    return [[e] for e in vec]


def generate_mass_matrix(v: SymbolicVehicle, em: Emitter) -> None:
    em.function(
        "mass_matrix",
        "Inertia matrix A(chi) of eq. (8), symmetric positive definite.",
        inputs=[em.chi, *em.model_inputs()],
        outputs=[("A", mass_matrix(v), f"({v.nq}, {v.nq}) kg, kg m, kg m^2 by block")],
    )


def generate_mass_matrix_rate(v: SymbolicVehicle, em: Emitter) -> None:
    em.function(
        "mass_matrix_rate",
        "dA/dt along dchi (for the skew-symmetry check of dA/dt - 2B).",
        inputs=[em.chi, em.dchi, *em.model_inputs()],
        outputs=[("A_dot", mass_matrix_rate(v), f"({v.nq}, {v.nq})")],
    )


def generate_gravity(v: SymbolicVehicle, em: Emitter) -> None:
    em.function(
        "gravity",
        "Gravity term g(chi) of eq. (8) = dV/dchi.",
        inputs=[em.chi, *em.model_inputs()],
        outputs=[("g", _col(gravity_vector(v)), f"({v.nq},) N, N m")],
    )


def generate_coriolis_matrix(v: SymbolicVehicle, em: Emitter) -> None:
    em.function(
        "coriolis_matrix",
        "Coriolis/centrifugal matrix B(chi, dchi) of eq. (8), Christoffel form (dA/dt - 2B skew).",
        inputs=[em.chi, em.dchi, *em.model_inputs()],
        outputs=[("B", coriolis_matrix(v), f"({v.nq}, {v.nq})")],
    )


def generate_bias(v: SymbolicVehicle, em: Emitter) -> None:
    em.function(
        "bias",
        "Bias forces h = B(chi, dchi) dchi + g(chi), by recursive Newton-Euler (O(n)).",
        inputs=[em.chi, em.dchi, *em.model_inputs()],
        outputs=[("h", _col(rnea_bias(v)), f"({v.nq},) N, N m")],
    )


def generate_energy(v: SymbolicVehicle, em: Emitter) -> None:
    A = mass_matrix(v)
    T = sp.Rational(1, 2) * dot(v.dchi, matvec(A, v.dchi))
    em.function(
        "energy",
        "Kinetic and potential energy.",
        inputs=[em.chi, em.dchi, *em.model_inputs()],
        outputs=[("T", [[T]], "(1,) J kinetic"), ("V", [[potential_energy(v)]], "(1,) J potential (zero at z = 0)")],
    )


def generate_input_matrix(v: SymbolicVehicle, em: Emitter) -> None:
    em.function(
        "input_matrix",
        "Eq. (9) as a matrix: u = G [thrust; tau_x; tau_y; tau_z; tau_1..n].",
        inputs=[em.chi],
        outputs=[("G", input_matrix(v), f"({v.nq}, {4 + v.n})")],
    )


def generate_generalized_force(v: SymbolicVehicle, em: Emitter) -> None:
    G = em.sx(input_matrix(v))
    # one input per command group of the actuator (the ideal wrench: thrust, body_moment, joint_torque)
    groups = []
    for grp in actuator_for(v.spec).groups:
        k = grp.count(v.n)
        doc = grp.kernel_doc if grp.kernel_doc.startswith("(") else f"({k},) {grp.kernel_doc}"
        groups.append(em.group(grp.name, k, doc))
    w = ca.vertcat(*(g.sx for g in groups))
    em.function(
        "generalized_force",
        "Generalized force u of eq. (9).",
        inputs=[em.chi, *groups],
        outputs=[("u", ca.mtimes(G, w), f"({v.nq},)")],
    )


def locked_mass_matrix_full(v: SymbolicVehicle) -> list:
    """``M(q)`` of :func:`locked_mass_matrix` as one (nq, nq) matrix."""
    M, n = locked_mass_matrix(v), v.n
    out = zeros(v.nq, v.nq)
    for i in range(3):
        out[i][i] = M["m"]
        for j in range(3):
            out[i][3 + j], out[3 + j][i] = M["vw"][i][j], M["vw"][i][j]
            out[3 + i][3 + j] = M["ww"][i][j]
        for k in range(n):
            out[i][6 + k] = out[6 + k][i] = M["vq"][i][k]
            out[3 + i][6 + k] = out[6 + k][3 + i] = M["wq"][i][k]
    for i in range(n):
        for j in range(n):
            out[6 + i][6 + j] = M["qq"][i][j]
    return out


def body_rate_matrix_inverse(v: SymbolicVehicle) -> list:
    """``W^{-1}``: Euler-angle rates from the body angular velocity, (3, 3) (singular at theta = +-pi/2)."""
    _, (st, ct), (sr, cr) = (v.sc[a] for a in v.angles)
    sec = v.prog.define(1 / ct, "sec")
    z = sp.Integer(0)
    return [[z, sr * sec, cr * sec], [z, cr, -sr], [sp.Integer(1), sr * st * sec, cr * st * sec]]


def body_solve(v: SymbolicVehicle, em: Emitter, rhs: ca.SX) -> ca.SX:
    """``Lambda^{-1} M(q)^{-1} rhs`` for body-coordinate right-hand sides ``rhs`` (nq, k).

    ``A = Lambda^T M Lambda`` with ``Lambda = blockdiag(R_b^T, W, I)``, so
    ``A^{-1} Lambda^T = Lambda^{-1} M^{-1}``: the system solved is the locked
    mass matrix ``M(q)``, which depends on the joints only and is much cheaper
    to form than ``A``.  Returns ``[R_b y_v; W^{-1} y_w; y_q]`` per column.
    """
    Y = ldl_solve(em.sx(locked_mass_matrix_full(v)), rhs)
    Rb, Wi = em.sx(base_rotation(v)), em.sx(body_rate_matrix_inverse(v))
    return ca.vertcat(ca.mtimes(Rb, Y[0:3, :]), ca.mtimes(Wi, Y[3:6, :]), Y[6:, :])


def body_bias(v: SymbolicVehicle, em: Emitter) -> ca.SX:
    """``h_nu = Lambda^{-T} (B dchi + g)``, the Newton-Euler bias in body coordinates, (nq, 1)."""
    return em.sx(_col(rnea_bias_body(v)))


def command_wrench(v: SymbolicVehicle, c: ca.SX) -> ca.SX:
    """``Lambda^{-T} G(chi) c``: the body wrench of the commands c (nu, k) and the joint torques, (nq, k).

    Eq. (9) in body coordinates: the actuator's wrench matrix applied to the
    base commands, joint torques unchanged, so the commands enter without any
    trigonometry (the ideal wrench: ``[0, 0, T, tau_x, tau_y, tau_z, tau_1..n]``).
    """
    terms = _wrench_terms(v)
    k = c.size2()
    rows = []
    for r in range(6):
        parts = [_times(coef, c[j, :]) for j, col in enumerate(terms) for rr, coef in col if rr == r]
        rows.append(sum(parts[1:], parts[0]) if parts else ca.SX.zeros(1, k))
    return ca.vertcat(*rows, c[len(terms):, :])


def forward_dynamics_body(v: SymbolicVehicle, em: Emitter) -> ca.SX:
    """Forward dynamics in body coordinates: ``ddchi = Lambda^{-1} M(q)^{-1} (Lambda^{-T} u - h_nu)``.

    ``h_nu`` is the Newton-Euler bias before it is mapped to ``chi``.
    """
    cache = v.__dict__.setdefault("_cache", {})
    if "fd_sx" not in cache:
        R_b = base_rotation(v)
        Winv = body_rate_matrix_inverse(v)
        u = v.u
        rhs = (
            matvec(transpose(R_b), u[:3])
            + matvec(transpose(Winv), u[3:6])
            + list(u[6:])
        )
        h_nu = rnea_bias_body(v)
        rhs = bind(v.prog, [r - h for r, h in zip(rhs, h_nu)], "rhs")
        cache["fd_sx"] = body_solve(v, em, em.sx(_col(rhs)))
    return cache["fd_sx"]


def commands_group(v: SymbolicVehicle, em: Emitter):
    """The actuator-command input ``c`` (4 + n) of the closed-loop kernels."""
    return em.group(
        "c", 4 + v.n,
        f"({4 + v.n},) actuator commands [T (N, along +z_B); tau_x tau_y tau_z (N m, body frame B); "
        "tau_1..n (N m or N)]",
    )


def generate_fd_commands(v: SymbolicVehicle, em: Emitter) -> None:
    et = em.trig_inputs()
    c = commands_group(v, et)
    ddchi = body_solve(v, et, command_wrench(v, c.sx) - body_bias(v, et))
    et.function(
        "fd_commands",
        "Forward dynamics under the actuator commands: ddchi = A^-1 (G(chi) c - B dchi - g), with "
        "Lambda^-T G c formed in body coordinates (no input matrix, no Lambda^-T); the angles enter as sc.",
        inputs=[et.chi, et.sc, et.dchi, c, *et.model_inputs()],
        outputs=[("ddchi", ddchi, f"({v.nq},) generalized accelerations")],
    )


def generate_fd_external(v: SymbolicVehicle, em: Emitter) -> None:
    """Forward dynamics under the commands plus an external wrench on the base at B's origin (wind drag, faults).

    The wrench is given in body coordinates, where it adds to the command wrench
    ``Lambda^-T G c`` row for row: for a force through B's origin the generalized
    force is ``[R_b f_b; 0; 0]`` (virtual work: ``p_b = chi[0:3]``), for a moment
    ``[0; T^T R_b nu_b; 0]`` (``omega_b = T dphi_b``), which is eq. (9)'s form.
    """
    et = em.trig_inputs()
    c = commands_group(v, et)
    w = et.group("w_ext", 6, "(6,) external wrench on the base at B's origin, body frame B: "
                 "[f_x f_y f_z (N); m_x m_y m_z (N m)]")
    ext = ca.vertcat(w.sx, ca.SX.zeros(v.n, 1))
    ddchi = body_solve(v, et, command_wrench(v, c.sx) + ext - body_bias(v, et))
    et.function(
        "fd_external",
        "Forward dynamics under the actuator commands and an external base wrench: ddchi = A^-1 (G(chi) c + "
        "u_ext - B dchi - g), u_ext = [R_b f_b; T^T R_b m_b; 0] (both formed in body coordinates); the angles enter as sc.",
        inputs=[et.chi, et.sc, et.dchi, c, w, *et.model_inputs()],
        outputs=[("ddchi", ddchi, f"({v.nq},) generalized accelerations")],
    )


def generate_link_points(v: SymbolicVehicle, em: Emitter) -> None:
    """Each arm link's centre of mass in B and its point Jacobian w.r.t. ``dq`` (for the link drag).

    The base is rigid, so a link CoM's velocity in B axes is ``R_b^T dp_b + omega_B x c_i + Jc_i dq``
    and a force ``F`` (B axes) there is the body wrench ``[F; c_i x F]`` at B's origin plus the
    joint torques ``Jc_i^T F`` (virtual work).  Both depend on ``q`` only.  Models without arm
    joints have no links: nothing is emitted.
    """
    n = v.n
    if n == 0:
        return
    links = bodies(v)[1:1 + n]
    et = em.trig_inputs()
    C = [[links[i]["c"][k] for i in range(n)] for k in range(3)]
    J = [[links[i]["Jc"][k][j] for j in range(n)] for i in range(n) for k in range(3)]
    et.function(
        "link_points",
        "Arm link centres of mass c_i in B and their point Jacobians Jc_i = d(c_i)/dq in B axes (the link drag); "
        "the angles enter as sc.",
        inputs=[et.chi, et.sc, *et.model_inputs()],
        outputs=[("c", C, f"(3, {n}) m, B: column i is link i + 1's centre of mass"),
                 ("Jc", J, f"({3 * n}, {n}) m/rad or 1, B axes: rows 3 i .. 3 i + 2 are link i + 1's d(c_i)/dq")],
    )


def generate_command_response(v: SymbolicVehicle, em: Emitter) -> None:
    """The forward dynamics as an affine map of (thrust, tau_x, tau_y), the controller's exact kdd loop.

    The kdd terms make only those three commands depend on the base
    acceleration; tau_z and the joint torques are fixed within a period, so
    they enter as an input and the map needs 4 right-hand sides, not 5 + n.
    """
    n = v.n
    em = em.trig_inputs()
    c_rest = em.group("c_rest", 1 + n, f"({1 + n},) the commands fixed in the period: [tau_z (N m, B); tau_1..n (N m or N)]")
    S = command_wrench(v, ca.vertcat(ca.SX.eye(3), ca.SX.zeros(1 + n, 3)))  # the wrench of each of (T, tau_x, tau_y)
    fixed = command_wrench(v, ca.vertcat(ca.SX.zeros(3, 1), c_rest.sx)) - body_bias(v, em)
    both = body_solve(v, em, ca.horzcat(S, fixed))
    em.function(
        "command_response",
        "Forward dynamics as an affine map of c_a = [T, tau_x, tau_y]: ddchi = R c_a + d, R = A^-1 G[:, 0:3], "
        "d = A^-1 (G[:, 3:] c_rest - B dchi - g) (one LDL^T of M(q), 4 right-hand sides).",
        inputs=[em.chi, em.sc, em.dchi, c_rest, *em.model_inputs()],
        outputs=[
            ("R", both[:, :3], f"({v.nq}, 3) d(ddchi)/d[T, tau_x, tau_y]"),
            ("d", both[:, 3], f"({v.nq},) ddchi at T = tau_x = tau_y = 0"),
        ],
    )


def generate_forward_dynamics(v: SymbolicVehicle, em: Emitter) -> None:
    em.function(
        "forward_dynamics",
        "Forward dynamics: ddchi from A ddchi = u - B dchi - g, solved in body coordinates (unrolled LDL^T of M(q)).",
        inputs=[em.chi, em.dchi, em.u, *em.model_inputs()],
        outputs=[("ddchi", forward_dynamics_body(v, em), f"({v.nq},)")],
    )


def generate_inverse_dynamics(v: SymbolicVehicle, em: Emitter) -> None:
    ddchi = em.group("ddchi", v.nq, "(nq,) generalized accelerations")
    A = em.sx(mass_matrix(v))
    h = em.sx(_col(rnea_bias(v)))
    em.function(
        "inverse_dynamics",
        "Inverse dynamics: u = A ddchi + B dchi + g.",
        inputs=[em.chi, em.dchi, ddchi, *em.model_inputs()],
        outputs=[("u", ca.mtimes(A, ddchi.sx) + h, f"({v.nq},)")],
    )


def generate_fd_derivatives(v: SymbolicVehicle, em: Emitter) -> None:
    fd = forward_dynamics_body(v, em)
    em.function(
        "fd_derivatives",
        "Linearization of the forward dynamics: d(ddchi)/d(chi, dchi, u) (CasADi forward AD of the LDL^T solve).",
        inputs=[em.chi, em.dchi, em.u, *em.model_inputs()],
        outputs=[
            ("d_ddchi_d_chi", ca.jacobian(fd, em.chi.sx), f"({v.nq}, {v.nq})"),
            ("d_ddchi_d_dchi", ca.jacobian(fd, em.dchi.sx), f"({v.nq}, {v.nq})"),
            ("d_ddchi_d_u", ca.jacobian(fd, em.u.sx), f"({v.nq}, {v.nq})"),
        ],
    )
