"""Stability analysis of the hierarchical controller: the paper's eqs. (16)-(22), computed.

Two views, both from the *generated* model (its serialized CasADi functions)
linearised at the target equilibrium (hover at the target with the arm's
static load, every integral at the value that holds it there):

Per loop, eq. (16)
    Each loop of Figure 3 is written as ``dx = A x + U`` with ``x`` its own
    state (deviation from the equilibrium), ``A`` its closed-loop matrix (the
    linearised plant channel it acts on, closed by its own law, the inner
    loops assumed to track perfectly as the hierarchy does) and ``U``
    *everything else*: coupling with the other loops, the motion of its
    references, the nonlinearity.  ``U`` is evaluated along a simulated run
    as ``U(t) = dx/dt - A x`` (so eq. 16 holds exactly along the run).
    For Hurwitz ``A``, ``P`` solves ``A^T P + P A = -Q`` (``Q = I`` by
    default, the paper's eq. 21 case) and the Lyapunov derivative is
    negative wherever ``||x|| > 2 lambda_max(P) ||U|| / lambda_min(Q)``
    (the correct form of eq. 20, CONVENTIONS.md).  The report says over
    which part of the run that holds and where it fails.

    Loops and their states (``*`` = reference, all minus their equilibrium values):

    * ``roll_pitch``: ``[theta - theta*, phi - phi*, dtheta, dphi]`` with the PD (11);
    * ``yaw``: ``[int e_yaw, psi - psi*, dpsi]`` with the PID (12), ``tau_z = -U_yaw``;
    * ``xy``: ``[int e_x, int e_y, x - x*, y - y*, dx, dy]`` with the PID (13),
      attitude = demand (perfect attitude tracking), ``kdd`` loop solved;
    * ``z``: ``[int e_z, z - z*, dz]`` with the PID (14), ``kdd`` loop solved;
    * ``joint_i``: ``[q_i - q_i*, dq_i]`` with the PD (15);
    * ``clik``: the EE error ``e = x_ed - x_er`` (6) of eq. (10),
      ``A = -T_A^-1 J_gamma J_gamma^+ T_A K`` (``= -K`` for a square ``J_gamma``).

The whole closed loop
    The complete nonlinear closed loop (vehicle + arm + every controller
    state: ``chi, dchi, gamma_r, int_xy, int_z, int_yaw``) is rebuilt
    symbolically in CasADi from the generated functions and the laws of
    :mod:`amv_codegen.laws` (including the exact ``kdd`` loop solve),
    both as the continuous-time right-hand side and as the one-period map
    the simulator runs (controller update, ZOH, the scenario's integrator
    and ``control_every``).  CasADi's Jacobians
    at the equilibrium give the eigenvalues, the dominant time constant and
    local asymptotic stability (continuous: ``max Re < 0``; sampled:
    spectral radius < 1).  The dominant time constant of the modes that the
    EE position error actually shows is compared with the decay rate fitted
    to the simulated EE error envelope.

Limits are not modelled here (the default ones do not bind in the paper's case); damped least
squares in the CLIK is not modelled (the equilibrium is far from a
singularity; ``sigma_min`` is reported).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from amv_codegen.spec.integrators import get_integrator
from amv_codegen.spec.config import GAIN_LAYOUT, ConfigError, ControllerOptions, Gains, Limits, per_joint
from amv_codegen.laws.clik import T_A_inv_times, T_A_times, pose_error, task_rows
from amv_codegen.laws.hierarchy import ControllerState, HierarchicalController, Target, law_terms, tracking_errors
from amv_codegen.laws.rotations import matrix_to_euler_zyx

__all__ = [
    "ClosedLoopCasadi",
    "LoopReport",
    "lyapunov",
    "loop_systems",
    "find_equilibrium",
    "python_rhs",
    "analyse",
    "disturbance_along_run",
    "fit_envelope_rate",
    "composite_check",
    "EXACT_SUBSTEPS",
    "step_bound",
    "step_bounds",
    "step_warning",
    "check_step",
]


# --------------------------------------------------------------------------- CasADi closed loop


def _load_casadi(model, name: str) -> tuple[ca.Function, list[str]]:
    entry = next(e for e in model.manifest["functions"] if e["name"] == name)
    fn = ca.Function.load(str(Path(model.directory) / f"{entry['symbol']}.casadi"))
    return fn, [i["name"] for i in entry["inputs"]]


def gains_vector_size(n: int) -> int:
    """Length of :func:`gains_vector` for ``n`` joints."""
    return sum(n if e.size == "nj" else e.size for e in GAIN_LAYOUT)


def gains_vector(gains: Gains, n: int) -> np.ndarray:
    """The gains as one flat vector (order of :data:`~amv_codegen.spec.config.GAIN_LAYOUT`, per-joint gains expanded)."""
    return np.concatenate([np.atleast_1d(np.asarray(e.value(gains, n), dtype=float)) for e in GAIN_LAYOUT])


def _gains_namespace(p, n: int):
    """The gains structure with the entries of the symbolic vector ``p``."""
    from types import SimpleNamespace

    ns: dict = {}
    i = 0
    for e in GAIN_LAYOUT:
        k = n if e.size == "nj" else e.size
        ns.setdefault(e.section, {})[e.key] = p[i] if e.size == 1 else [p[i + j] for j in range(k)]
        i += k
    return SimpleNamespace(**{k: SimpleNamespace(**v) for k, v in ns.items()})


class _Bound:
    """A function of ``(x, p)`` called as ``f(x)`` with the closed loop's current gains."""

    def __init__(self, fn, owner):
        self.fn, self.owner = fn, owner

    def __call__(self, x):
        return self.fn(x, self.owner.p0)


class ClosedLoopCasadi:
    """The closed loop of Figure 3 as CasADi expressions (no limits, pseudo-inverse CLIK).

    State ``x = [chi (nq), dchi (nq), gamma_r (4+n), int_xy (2), int_z, int_yaw]``
    (``nx = 2 nq + 4 + n + 4``), and with ``actuation="rotors"`` the thrusts ``f`` of the rotors
    that have a motor lag after it (``nx + nl``).

    ``actuation="rotors"`` closes the loop through the rotor plant as the simulator flies it
    (``sim.core.run``, docs/rotors.md): the controller's ``[T, tau_x, tau_y, tau_z]`` allocated to
    thrust commands ``f_c = A c`` (``RotorSet.allocation``; the desaturation is the identity within
    the thrust limits, where the equilibrium lies), each thrust a first-order lag
    ``df/dt = (f_c - f) / tau_m`` (a rotor without lag: ``f = f_c``), the body wrench ``W f``
    (tilted rotors push along x_B, y_B too) entering as :meth:`Model.rotor_generalized_force`; the
    sampled map holds ``f_c`` over the period (zero-order hold) and integrates ``f`` with the body.
    The controller is unchanged: it still solves its ``kdd`` loop with the ideal-wrench model.

    Parameters
    ----------
    model : Model
    gains : Gains, optional
    target : Target
    dt : float
        Control period of the sampled map, s (the integrals' and the CLIK's step).
    control_every : int
        Integration steps per control period (``Scenario.control_every``); the
        plant's step is ``dt / control_every``.
    integrator : str
        Name in :data:`amv_codegen.spec.integrators.INTEGRATORS` (``Scenario.integrator``).
    options : ControllerOptions, optional
        ``gravity_compensation`` and ``reference_rates`` are honoured.
    m_total : float, optional
        Mass of the controller's gravity feed-forward (default ``model.total_mass``).
    actuation : {"ideal", "rotors"}
        The plant's input: the ideal wrench of eq. (9) (default), or the model's ``[[rotor]]``
        tables with their motor lag (above).
    time_constant_scale : float
        ``actuation="rotors"``: every motor time constant times this (> 0; 1 = the model's);
        :meth:`set_time_constant_scale` changes it without rebuilding.

    Attributes
    ----------
    rhs : casadi.Function
        ``x -> dx/dt`` (continuous-time law: the integrals' rates are the errors).
    step : casadi.Function
        ``x_k -> x_{k+1}``: one control period exactly as the simulator runs it.
    aux : casadi.Function
        ``x -> (commands (4+n), demand (2), ddchi (nq), CLIK error e (6))`` of the continuous law.
    """

    def __init__(self, model, gains: Gains | None = None, *, target: Target, dt: float = 1e-3,
                 control_every: int = 1, integrator: str = "rk4", options: ControllerOptions | None = None,
                 m_total: float | None = None, actuation: str = "ideal", time_constant_scale: float = 1.0):
        self.model = model
        self.gains = gains if gains is not None else Gains()
        self.options = options if options is not None else ControllerOptions()
        if self.options.attitude != "paper":  # the closed loop below is eqs. (11)-(15) (law_terms)
            raise ConfigError(None, "controller.attitude", self.options.attitude,
                              'the stability analysis covers "paper" (eqs. 11-15) only')
        self.target = target
        self.dt = float(dt)
        self.control_every = int(control_every)
        if self.control_every < 1:
            raise ValueError(f"control_every must be >= 1, got {control_every!r}")
        self.integrator = get_integrator(integrator)
        self.n = n = int(model.n_joints)
        self.nq = nq = 6 + n
        self.nx = 2 * nq + 4 + n + 4
        self.nx_loop = self.nx  # the controller's and the body's states; the rotors' follow
        if actuation not in ("ideal", "rotors"):
            raise ValueError(f"actuation must be 'ideal' or 'rotors', got {actuation!r}")
        self.actuation = actuation
        self.rotors = model.rotors if actuation == "rotors" else None
        if actuation == "rotors" and self.rotors is None:
            raise ValueError(f"model {model.name!r} has no [[rotor]] tables: actuation 'rotors' needs them")
        #: indices of the rotors with a motor lag (their thrusts are states)
        self.lagged = [] if self.rotors is None else [i for i, t in enumerate(self.rotors.time_constant) if t > 0.0]
        self.nx += len(self.lagged)
        self.m_total = float(model.total_mass if m_total is None else m_total)
        self._fns = {k: _load_casadi(model, k) for k in
                     ("mass_matrix", "bias", "input_matrix", "ee_pose", "jacobians", "gravity", "forward_dynamics")}
        # the parameters: the gains, then 1 / tau_m of each lagged rotor
        self.npar = gains_vector_size(n) + len(self.lagged)
        self.time_constant_scale = 1.0
        self.p0 = gains_vector(self.gains, n)
        self.set_time_constant_scale(time_constant_scale)
        x = ca.SX.sym("x", self.nx)
        p = ca.SX.sym("p", self.npar)
        self._g = _gains_namespace(p, n)
        self._inv_tau = p[gains_vector_size(n):]
        self._sym = (x, p)
        f, aux = self._continuous(x)
        xs = self._discrete(x)
        #: functions of (x, p): p = :func:`gains_vector` of the gains
        self.rhs_p = ca.Function("cl_rhs", [x, p], [f])
        self.aux_p = ca.Function("cl_aux", [x, p], list(aux))
        self.step_p = ca.Function("cl_step", [x, p], [xs])
        self.rhs_jac_p = ca.Function("cl_rhs_jac", [x, p], [ca.jacobian(f, x)])
        self.step_jac_p = ca.Function("cl_step_jac", [x, p], [ca.jacobian(xs, x)])
        self.rhs = _Bound(self.rhs_p, self)
        self.aux = _Bound(self.aux_p, self)
        self.step = _Bound(self.step_p, self)
        self.rhs_jac = _Bound(self.rhs_jac_p, self)
        self.step_jac = _Bound(self.step_jac_p, self)
        #: d(theta*, phi*)/dx and d(e_clik)/dx (the loop coordinates of eq. 22)
        self.loop_coord_jac = _Bound(ca.Function("cl_loop_coord_jac", [x, p],
                                                 [ca.jacobian(aux[1], x), ca.jacobian(aux[3], x)]), self)
        # plant alone: ddchi(chi, dchi, c)
        chi, dchi, c = ca.SX.sym("chi", nq), ca.SX.sym("dchi", nq), ca.SX.sym("c", 4 + n)
        dd = self._fd(chi, dchi, c)
        self.plant_jac = ca.Function("plant_jac", [chi, dchi, c],
                                     [ca.jacobian(dd, chi), ca.jacobian(dd, dchi), ca.jacobian(dd, c)])

    def set_gains(self, gains: Gains) -> "ClosedLoopCasadi":
        """Use other gains (same structure) without rebuilding the expressions; returns self."""
        self.gains = gains
        self.p0 = np.concatenate([gains_vector(gains, self.n), self.p0[gains_vector_size(self.n):]])
        self.__dict__.pop("_family", None)
        return self

    def set_time_constant_scale(self, scale: float) -> "ClosedLoopCasadi":
        """Motor time constants ``scale tau_m`` (``actuation="rotors"``; > 0) without rebuilding; returns self."""
        scale = float(scale)
        if not (scale > 0.0 and math.isfinite(scale)):
            raise ValueError(f"time_constant_scale must be > 0, got {scale!r}")
        self.time_constant_scale = scale
        inv_tau = [] if self.rotors is None else [1.0 / (scale * self.rotors.time_constant[i]) for i in self.lagged]
        self.p0 = np.concatenate([self.p0[:gains_vector_size(self.n)], inv_tau])
        self.__dict__.pop("_family", None)
        return self

    # ---------------------------------------------------------------- helpers
    def _call(self, name, **kw):
        fn, names = self._fns[name]
        extra = {"payload": ca.DM(self.model.payload)}
        if self.model.inertial is not None:
            extra["inertial"] = ca.DM(self.model.inertial)
        args = [kw[nm] if nm in kw else extra[nm] for nm in names]
        out = fn(*args)
        return out

    def _fd(self, chi, dchi, c):
        G = self._call("input_matrix", chi=chi)
        return self._call("forward_dynamics", chi=chi, dchi=dchi, u=ca.mtimes(G, c))

    def _rotor_thrusts(self, f_lag, f_cmd):
        """All rotor thrusts: the lagged ones' states, the others their commands (nr column)."""
        f = [f_cmd[i] for i in range(self.rotors.count)]
        for j, i in enumerate(self.lagged):
            f[i] = f_lag[j]
        return ca.vertcat(*f)

    def _fd_rotors(self, chi, dchi, f, tau_joint):
        """``ddchi`` under rotor thrusts ``f`` (nr) and joint torques: :meth:`Model.rotor_generalized_force`."""
        w = ca.mtimes(ca.DM(self.rotors.wrench_matrix), f)
        G = self._call("input_matrix", chi=chi)
        u = ca.mtimes(G[:, 1:4], w[3:6]) + ca.vertcat(ca.SX.zeros(6), tau_joint)
        psi, theta, roll = chi[3], chi[4], chi[5]
        cs, ss, ct, st, cr, sr = ca.cos(psi), ca.sin(psi), ca.cos(theta), ca.sin(theta), ca.cos(roll), ca.sin(roll)
        R = ca.vertcat(ca.horzcat(cs * ct, cs * st * sr - ss * cr, cs * st * cr + ss * sr),
                       ca.horzcat(ss * ct, ss * st * sr + cs * cr, ss * st * cr - cs * sr),
                       ca.horzcat(-st, ct * sr, ct * cr))  # Rz(psi) Ry(theta) Rx(phi), as laws.rotations
        u = u + ca.vertcat(ca.mtimes(R, w[0:3]), ca.SX.zeros(self.nq - 3))
        return self._call("forward_dynamics", chi=chi, dchi=dchi, u=u)

    def _thrust_commands(self, cmd):
        """``f_c = A [T, tau_x, tau_y, tau_z]``: the allocation within the thrust limits (nr column)."""
        return ca.mtimes(ca.DM(self.rotors.allocation), cmd[0:4])

    def thrusts(self, x):
        """The lagged rotors' thrust states of ``x`` (N; empty with ``actuation="ideal"``)."""
        return x[self.nx_loop:self.nx]

    def split(self, x):
        nq, n = self.nq, self.n
        chi, dchi = x[0:nq], x[nq:2 * nq]
        g = x[2 * nq:2 * nq + 4 + n]
        o = 2 * nq + 4 + n
        return chi, dchi, g, x[o:o + 2], x[o + 2], x[o + 3]

    def errors(self, x):
        """``(e_h (2), e_z, e_yaw)``: the rates of the integrals (:func:`~amv_codegen.laws.hierarchy.tracking_errors`)."""
        chi, _, g, _, _, _ = self.split(x)
        e_h, ez, eyaw = tracking_errors(chi, g)
        return ca.vertcat(*e_h), ez, eyaw

    def _law(self, chi, dchi, g, ixy, iz, iyaw, dg=None):
        """Commands, demands, ddchi of one period (integrals already updated).

        The laws are the controller's own (:func:`~amv_codegen.laws.hierarchy.law_terms`,
        evaluated on symbols); only the ``kdd`` loop is solved here, symbolically and
        without limits, where the controller solves it numerically.
        """
        gn, n = self._g, self.n
        grav = self._call("gravity", chi=chi)[6:] if (self.options.gravity_compensation and n) else None
        grav = None if grav is None else [grav[i] for i in range(n)]
        t = law_terms(chi, dchi, g, tracking_errors(chi, g), ([ixy[0], ixy[1]], iz, iyaw), gains=gn,
                      joint=(gn.joint.kp, gn.joint.kp1, gn.joint.kd), m_total=self.m_total,
                      g=self.model.gravity_accel, gravity_torque=grav,
                      reference_rate=[dg[i] for i in range(4 + n)] if self.options.reference_rates else None,
                      options=self.options)
        kp_rp = gn.roll_pitch.kp
        S = ca.vertcat(ca.horzcat(*t.demand_slope[0]), ca.horzcat(*t.demand_slope[1]))
        c0 = ca.vertcat(t.thrust, t.tau_x + kp_rp * t.phi_d, t.tau_y + kp_rp * t.theta_d, t.tau_z, *t.tau_joint)
        D = ca.SX.zeros(4 + n, 3)
        D[0, :] = ca.horzcat(*t.thrust_slope)
        D[1, :] = kp_rp * S[1, :]
        D[2, :] = kp_rp * S[0, :]
        A = self._call("mass_matrix", chi=chi)
        G = self._call("input_matrix", chi=chi)
        b = self._call("bias", chi=chi, dchi=dchi)
        X = ca.solve(A, ca.horzcat(ca.mtimes(G, c0) - b, ca.mtimes(G, D)))
        a = ca.solve(ca.SX.eye(3) - X[0:3, 1:4], X[0:3, 0])
        ddchi = X[:, 0] + ca.mtimes(X[:, 1:4], a)
        cmd = c0 + ca.mtimes(D, a)
        demand = ca.vertcat(t.theta_d, t.phi_d) + ca.mtimes(S, a)
        return cmd, demand, ddchi

    def _clik(self, chi, dchi, g):
        n = self.n
        chi_r = ca.vertcat(g[0:4], chi[4:6], g[4:4 + n])
        p, R = self._call("ee_pose", chi=chi_r)
        phi = [ca.atan2(R[1, 0], R[0, 0]), ca.asin(-R[2, 0]), ca.atan2(R[2, 1], R[2, 2])]
        xd = np.asarray(self.target.x_ed, dtype=float).tolist()
        k = self._g.clik.k
        e = pose_error([p[0], p[1], p[2]], phi, xd)
        w = [k[i] * e[i] for i in range(6)]
        if self.target.rate is not None:
            w = [w[i] + self.target.rate[i] for i in range(6)]
        tw = ca.vertcat(*T_A_times(phi, w))
        Jg, Js, _, _ = self._call("jacobians", chi=chi_r)
        rows = task_rows(self.options.task)
        if rows is not None:  # the task's rows of J_A = T_A^-1 J_gamma (laws.clik.clik_rate)
            Ja = ca.vertcat(*T_A_inv_times(phi, [Jg[i, :] for i in range(6)]))
            jsd = ca.mtimes(Js, dchi[4:6])
            va = ca.vertcat(*T_A_inv_times(phi, [jsd[i] for i in range(6)]))
            Jg = ca.vertcat(*[Ja[i, :] for i in rows])
            v = ca.vertcat(*[w[i] - va[i] for i in rows])
        else:
            v = tw - ca.mtimes(Js, dchi[4:6])
        m, kk = Jg.shape[0], 4 + n
        if kk == m:
            return ca.solve(Jg, v), ca.vertcat(*e)
        if kk > m:
            return ca.mtimes(Jg.T, ca.solve(ca.mtimes(Jg, Jg.T), v)), ca.vertcat(*e)
        return ca.solve(ca.mtimes(Jg.T, Jg), ca.mtimes(Jg.T, v)), ca.vertcat(*e)

    def _continuous(self, x):
        chi, dchi, g, ixy, iz, iyaw = self.split(x)
        dg, e = self._clik(chi, dchi, g)
        cmd, demand, ddchi = self._law(chi, dchi, g, ixy, iz, iyaw, dg)
        e_h, ez, eyaw = self.errors(x)
        if self.rotors is None:
            return ca.vertcat(dchi, ddchi, dg, e_h, ez, eyaw), (cmd, demand, ddchi, e)
        fc, fl = self._thrust_commands(cmd), self.thrusts(x)
        ddchi = self._fd_rotors(chi, dchi, self._rotor_thrusts(fl, fc), cmd[4:])
        df = ca.vertcat(*[(fc[i] - fl[j]) * self._inv_tau[j] for j, i in enumerate(self.lagged)])
        return ca.vertcat(dchi, ddchi, dg, e_h, ez, eyaw, df), (cmd, demand, ddchi, e)

    def _discrete(self, x, Tc=None, *, integrator=None, control_every=None):
        """One control period ``x_k -> x_{k+1}``; ``Tc`` (float or CasADi symbol) default ``self.dt``,
        the integrator and its steps per period default the closed loop's."""
        chi, dchi, g, ixy, iz, iyaw = self.split(x)
        e_h, ez, eyaw = self.errors(x)
        Tc = self.dt if Tc is None else Tc
        integrator = self.integrator if integrator is None else integrator
        control_every = self.control_every if control_every is None else int(control_every)
        ixy1, iz1, iyaw1 = ixy + Tc * e_h, iz + Tc * ez, iyaw + Tc * eyaw
        dg, _ = self._clik(chi, dchi, g)
        cmd, _, a1 = self._law(chi, dchi, g, ixy1, iz1, iyaw1, dg)
        g1 = g + Tc * dg
        # the plant exactly as the simulator integrates it: control_every steps of the
        # scenario's integrator with the commands held, the controller's ddchi as the first stage
        step = integrator.step
        h = Tc / control_every
        if self.rotors is not None:
            # the thrust commands held over the period; the thrusts ride in the rate vector (their
            # unused integral in the position vector), as the simulator's rotor plant integrates them
            nq, nl, fc = self.nq, len(self.lagged), self._thrust_commands(cmd)

            def accel_r(X, V):
                fl = V[nq:]
                dd = self._fd_rotors(X[:nq], V[:nq], self._rotor_thrusts(fl, fc), cmd[4:])
                return ca.vertcat(dd, *[(fc[i] - fl[j]) * self._inv_tau[j] for j, i in enumerate(self.lagged)])

            state = (ca.vertcat(chi, ca.SX.zeros(nl)), ca.vertcat(dchi, self.thrusts(x)))
            for _ in range(control_every):
                state = step(accel_r, state, h=h)
            return ca.vertcat(state[0][:nq], state[1][:nq], g1, ixy1, iz1, iyaw1, state[1][nq:])

        def accel(c, v):
            return self._fd(c, v, cmd)

        state = step(accel, (chi, dchi), h=h, a0=a1)
        for _ in range(control_every - 1):
            state = step(accel, state, h=h)
        return ca.vertcat(state[0], state[1], g1, ixy1, iz1, iyaw1)

    def period_jac_fn(self, integrator: str | None = None, control_every: int | None = None) -> ca.Function:
        """``(x, p, T) -> d x_{k+1} / d x_k``: the sampled map's Jacobian with the control period ``T`` (s) a variable.

        Built on first use per ``(integrator, control_every)`` (a fraction of a
        second) and kept; the map is :meth:`_discrete` with ``T`` symbolic, so
        :func:`step_bound` can sweep the step without rebuilding the loop.
        """
        integ = self.integrator if integrator is None else get_integrator(integrator)
        ce = self.control_every if control_every is None else int(control_every)
        key = (integ.name, ce)
        cache = self.__dict__.setdefault("_period_jac", {})
        if key not in cache:
            (x, p), T = self._sym, ca.SX.sym("T")  # the symbols the laws' gains (self._g) are written in
            xs = self._discrete(x, T, integrator=integ, control_every=ce)
            cache[key] = ca.Function(f"cl_period_jac_{integ.name}_{ce}", [x, p, T], [ca.jacobian(xs, x)])
        return cache[key]

    def spectral_radius(self, x, period: float, *, integrator: str | None = None,
                        control_every: int | None = None) -> float:
        """Spectral radius of the sampled map at ``x`` for a control period ``period`` s (see :meth:`period_jac_fn`),
        without the eigenvalues 1 of the equilibrium family (:meth:`equilibrium_family`)."""
        J = np.asarray(self.period_jac_fn(integrator, control_every)(x, self.p0, float(period)))
        return float(np.max(np.abs(np.linalg.eigvals(off_family(J, self.equilibrium_family(x))))))

    def equilibrium_family(self, x_eq) -> np.ndarray:
        """An orthonormal basis ``N`` (nx, r) of the directions along which ``x_eq`` is one of a family of equilibria.

        With a ``[controller] task`` of fewer coordinates than ``gamma`` (``r = 4 + n - rank`` of the task's
        rows of ``J_A``, :func:`amv_codegen.laws.clik.clik_rate`), the CLIK's minimum-norm rate leaves
        ``gamma_r`` free in the Jacobian's null space: every nearby point of that ``r``-dimensional family
        is an equilibrium too (of the flow and of the sampled map), so the linearisation has ``r``
        eigenvalues 0 (map: 1) that say nothing about stability.  ``N`` spans the kernel of the flow's
        Jacobian there; ``r = 0`` (the paper's square task) gives an empty basis.
        """
        x_eq = np.asarray(x_eq, float)
        key = x_eq.tobytes()
        cache = self.__dict__.setdefault("_family", {})
        if key not in cache:
            r = 0
            rows = task_rows(self.options.task)
            if rows is not None:
                chi, g = x_eq[:self.nq], x_eq[2 * self.nq:2 * self.nq + 4 + self.n]
                chi_r = np.concatenate([g[:4], chi[4:6], g[4:]])
                Jg, _ = self.model.jacobians(chi_r)
                phi = matrix_to_euler_zyx(self.model.ee_pose(chi_r)[1])
                Ja = np.array(T_A_inv_times(list(phi), Jg)).reshape(6, -1)[list(rows)]
                r = Ja.shape[1] - int(np.linalg.matrix_rank(Ja))
            if r:
                _, _, Vt = np.linalg.svd(self.jac(x_eq))
                cache[key] = Vt[-r:].T.copy()
            else:
                cache[key] = np.zeros((self.nx, 0))
        return cache[key]

    # ---------------------------------------------------------------- numeric
    def state_names(self) -> list[str]:
        n = self.n
        q = [f"q{i + 1}" for i in range(n)]
        chi = ["x", "y", "z", "psi", "theta", "phi"] + q
        return (chi + ["d" + s for s in chi] + [s + "*" for s in ["x", "y", "z", "psi"] + q]
                + ["int_x", "int_y", "int_z", "int_yaw"] + [f"f{i + 1}" for i in self.lagged])

    def pack(self, chi, dchi, gamma_r, int_xy, int_z, int_yaw, thrust=None) -> np.ndarray:
        """The state vector; ``thrust`` (nr, N) the rotor thrusts (``actuation="rotors"``; default the
        allocation of the hover thrust ``m_total g``)."""
        x = [np.asarray(chi, float), np.asarray(dchi, float), np.asarray(gamma_r, float),
             np.asarray(int_xy, float), [float(int_z), float(int_yaw)]]
        if self.rotors is not None:
            if thrust is None:
                thrust = self.rotors.allocation[:, 0] * self.m_total * self.model.gravity_accel
            x.append(np.asarray(thrust, float)[self.lagged])
        return np.concatenate(x)

    def f(self, x) -> np.ndarray:
        return np.asarray(self.rhs(x)).ravel()

    def jac(self, x) -> np.ndarray:
        return np.asarray(self.rhs_jac(x))


def python_rhs(model, gains: Gains, x, *, target: Target, dt: float = 1e-3,
               options: ControllerOptions | None = None) -> np.ndarray:
    """The continuous closed-loop right-hand side from the *Python* controller (independent reference).

    The integrals are pre-compensated by ``- error * dt`` so that the law
    uses exactly the given integrals; ``dgamma_r`` is the CLIK rate (forward
    Euler step divided by ``dt``).
    """
    n = int(model.n_joints)
    nq = 6 + n
    x = np.asarray(x, dtype=float)
    chi, dchi = x[:nq], x[nq:2 * nq]
    g = x[2 * nq:2 * nq + 4 + n]
    o = 2 * nq + 4 + n
    ixy, iz, iyaw = x[o:o + 2], x[o + 2], x[o + 3]
    e_h, ez, eyaw = tracking_errors(chi.tolist(), g.tolist())
    e_h = np.array(e_h)
    # limits off: this is the right-hand side of the unlimited laws ("Limits are not modelled here")
    ctrl = HierarchicalController(model, gains, dt=dt, options=options, limits=Limits())
    ctrl.state = ControllerState(gamma_r=g.copy(), int_xy=ixy - e_h * dt, int_z=iz - ez * dt, int_yaw=iyaw - eyaw * dt)
    out = ctrl.step(chi, dchi, target=target)
    dg = (ctrl.state.gamma_r - g) / dt
    return np.concatenate([dchi, out.ddchi, dg, e_h, [ez, eyaw]])


def off_family(A: np.ndarray, N: np.ndarray) -> np.ndarray:
    """``A`` restricted to the complement of the equilibrium family ``N`` (:meth:`ClosedLoopCasadi.equilibrium_family`).

    ``A N = 0`` (flow) or ``A N = N`` (sampled map), so in the orthonormal basis ``[N W]`` the matrix is
    block upper triangular and its eigenvalues are those of the family (0 or 1) and of ``W^T A W``,
    which this returns, (nx - r, nx - r).  ``A`` itself when ``N`` is empty.
    """
    if N.shape[1] == 0:
        return A
    Q, _ = np.linalg.qr(np.hstack([N, np.eye(A.shape[0])]))
    W = Q[:, N.shape[1]:A.shape[0]]
    return W.T @ A @ W


def find_equilibrium(cl: ClosedLoopCasadi, x0, *, tol: float = 1e-12, max_iter: int = 50) -> np.ndarray:
    """Newton on ``rhs(x) = 0`` from ``x0`` with the CasADi Jacobian.

    Raises
    ------
    RuntimeError
        No convergence.
    """
    x = np.asarray(x0, dtype=float).copy()
    for _ in range(max_iter):
        fx = cl.f(x)
        if np.max(np.abs(fx)) < tol:
            return x
        dx = np.linalg.lstsq(cl.jac(x), -fx, rcond=None)[0]
        x = x + dx
    if np.max(np.abs(cl.f(x))) < 1e-9:
        return x
    raise RuntimeError(f"equilibrium not found (|rhs| = {np.max(np.abs(cl.f(x))):.3g})")


# --------------------------------------------------------------------------- Lyapunov


def _solve_lyapunov(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``P`` with ``A^T P + P A = -Q``, by the Kronecker form ``(A^T (x) I + I (x) A^T) vec(P) = -vec(Q)``.

    The loops of eq. (16) have at most six states (a 36 x 36 system), so the
    dense solve is accurate to rounding and keeps SciPy out of the runtime
    install.  ``A`` Hurwitz makes the system non-singular (no two
    eigenvalues of ``A`` sum to zero).

    Parameters
    ----------
    A, Q : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
    """
    n = A.shape[0]
    eye = np.eye(n)
    K = np.kron(A.T, eye) + np.kron(eye, A.T)  # row-major vec: vec(X P Y) = (X (x) Y^T) vec(P)
    return np.linalg.solve(K, -Q.reshape(n * n)).reshape(n, n)


def _block_diag(blocks) -> np.ndarray:
    """The block-diagonal matrix of square ``blocks`` (shapes (m_i, m_i)), shape (sum m_i, sum m_i)."""
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    k = 0
    for b in blocks:
        m = b.shape[0]
        out[k:k + m, k:k + m] = b
        k += m
    return out


def lyapunov(A, Q=None) -> dict:
    """``P`` of ``A^T P + P A = -Q`` and the quantities of eqs. (17)-(21).

    Returns
    -------
    dict
        ``P``, ``Q``, ``residual`` (max abs of ``A^T P + P A + Q``), ``relative_residual``
        (that over ``2 n max|A| max|P| + max|Q|``),
        ``lambda_max_P``, ``lambda_min_P``, ``lambda_min_Q``, ``P_positive_definite``,
        ``gain`` = ``2 lambda_max(P) / lambda_min(Q)`` (bound: ``||x|| >= gain ||U||``).
    """
    A = np.asarray(A, dtype=float)
    Q = np.eye(A.shape[0]) if Q is None else np.asarray(Q, dtype=float)
    P = _solve_lyapunov(A, Q)
    P = 0.5 * (P + P.T)
    ev = np.linalg.eigvalsh(P)
    lq = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
    return {
        "P": P,
        "Q": Q,
        "residual": float(np.max(np.abs(A.T @ P + P @ A + Q))),
        "relative_residual": float(np.max(np.abs(A.T @ P + P @ A + Q))
                                   / (2.0 * np.max(np.abs(A)) * np.max(np.abs(P)) * A.shape[0] + np.max(np.abs(Q)))),
        "lambda_max_P": float(ev.max()),
        "lambda_min_P": float(ev.min()),
        "lambda_min_Q": lq,
        "P_positive_definite": bool(ev.min() > 0.0),
        "gain": float(2.0 * ev.max() / lq),
    }


# --------------------------------------------------------------------------- per-loop systems


@dataclass
class LoopSystem:
    """One loop in the form of eq. (16): ``dx = A x + U``."""

    name: str
    states: list
    A: np.ndarray
    equation: str


def loop_systems(cl: ClosedLoopCasadi, x_eq) -> list[LoopSystem]:
    """The loops' ``A`` matrices from the generated model linearised at ``x_eq`` (see the module docstring)."""
    gn, n, nq = cl.gains, cl.n, cl.nq
    x_eq = np.asarray(x_eq, dtype=float)
    chi, dchi = x_eq[:nq], x_eq[nq:2 * nq]
    cmd = np.asarray(cl.aux(x_eq)[0]).ravel()
    Ac, Av, Bc = (np.asarray(M) for M in cl.plant_jac(chi, dchi, cmd))
    out = []
    # roll/pitch: x = [eth, eph, dth, dph]; tau_x = -kp(eph + kd dph), tau_y = -kp(eth + kd dth)
    kp, kd = gn.roll_pitch.kp, gn.roll_pitch.kd
    sig = [4, 5]
    K = np.zeros((4 + n, 4))  # d c / d x
    K[2, 0], K[2, 2] = -kp, -kp * kd
    K[1, 1], K[1, 3] = -kp, -kp * kd
    A = np.zeros((4, 4))
    A[0:2, 2:4] = np.eye(2)
    A[2:4, 0:2] = Ac[np.ix_(sig, sig)]
    A[2:4, 2:4] = Av[np.ix_(sig, sig)]
    A[2:4] += Bc[sig] @ K
    out.append(LoopSystem("roll_pitch", ["theta-theta*", "phi-phi*", "dtheta", "dphi"], A,
                          "eq. (11): tau_y = kp(theta* - theta - kd dtheta), tau_x likewise; demands' motion in U"))
    # yaw: x = [I, psi - psi*, dpsi]; tau_z = -kp(-e2 + ki I - kd dpsi)
    y = gn.yaw
    K = np.zeros((4 + n, 3))
    K[3] = [-y.kp * y.ki, y.kp, y.kp * y.kd]
    A = np.zeros((3, 3))
    A[0, 1] = -1.0
    A[1, 2] = 1.0
    A[2, 1], A[2, 2] = Ac[3, 3], Av[3, 3]
    A[2] += Bc[3] @ K
    out.append(LoopSystem("yaw", ["int_e_yaw", "psi-psi*", "dpsi"], A, "eq. (12), tau_z = -U_yaw; psi* motion in U"))
    # x-y with perfect attitude tracking: sigma = sigma*(e, I, v, a), a = ddp_xy, implicit kdd loop
    xy = gn.xy
    Kp, Ki, Kd, Kdd = (np.diag(np.asarray(v, dtype=float)) for v in (xy.kp, xy.ki, xy.kd, xy.kdd))
    # sigma*_pitch from x channel, sigma*_roll from y channel: [theta*, phi*] = Kp(e + Ki I - Kd v - Kdd a)
    Gam = Ac[np.ix_([0, 1], sig)]          # d a_xy / d [theta, phi]
    Cpp, Vpp = Ac[np.ix_([0, 1], [0, 1])], Av[np.ix_([0, 1], [0, 1])]
    M = np.linalg.inv(np.eye(2) + Gam @ Kp @ Kdd)
    # x = [I (2), p - p* (2), v (2)]; e = -(p - p*)
    a_I = M @ Gam @ Kp @ Ki
    a_p = M @ (-Gam @ Kp + Cpp)
    a_v = M @ (-Gam @ Kp @ Kd + Vpp)
    A = np.zeros((6, 6))
    A[0:2, 2:4] = -np.eye(2)
    A[2:4, 4:6] = np.eye(2)
    A[4:6] = np.hstack([a_I, a_p, a_v])
    out.append(LoopSystem("xy", ["int_e_x", "int_e_y", "x-x*", "y-y*", "dx", "dy"], A,
                          "eq. (13) with theta = theta*, phi = phi* (inner loops tracking); attitude error in U"))
    # z: x = [I, z - z*, dz]; T = m g + kp(e + ki I - kd vz - kdd az)
    z = gn.z
    b = Bc[2, 0]
    m = 1.0 / (1.0 + b * z.kp * z.kdd)
    A = np.zeros((3, 3))
    A[0, 1] = -1.0
    A[1, 2] = 1.0
    A[2] = m * np.array([b * z.kp * z.ki, -b * z.kp + Ac[2, 2], -b * z.kp * z.kd + Av[2, 2]])
    out.append(LoopSystem("z", ["int_e_z", "z-z*", "dz"], A, "eq. (14), gravity feed-forward, kdd loop solved"))
    # joints
    jk, jk1, jkd = (per_joint(v, n, f"gains.joint.{k}") for v, k in
                    ((gn.joint.kp, "kp"), (gn.joint.kp1, "kp1"), (gn.joint.kd, "kd")))
    for i in range(n):
        j = 6 + i
        bj = Bc[j, 4 + i]
        A = np.array([[0.0, 1.0], [Ac[j, j] - bj * jk[i] * jk1[i], Av[j, j] - bj * jk[i] * jkd[i]]])
        out.append(LoopSystem(f"joint_{i + 1}", [f"q{i + 1}-q{i + 1}*", f"dq{i + 1}"], A,
                              "eq. (15): tau = kp(kp1(q* - q) - kd dq); q* motion and coupling in U"))
    # CLIK: de/dt = -T_A^-1 J J^+ T_A K e
    g = x_eq[2 * nq:2 * nq + 4 + n]
    chi_r = np.concatenate([g[:4], chi[4:6], g[4:]])
    Jg, _ = cl.model.jacobians(chi_r)
    from amv_codegen.laws.rotations import T_A, matrix_to_euler_zyx

    TA = T_A(matrix_to_euler_zyx(cl.model.ee_pose(chi_r)[1]))
    rows = task_rows(cl.options.task)
    if rows is None:
        A = -np.linalg.solve(TA, Jg @ np.linalg.pinv(Jg) @ TA @ np.diag(gn.clik.k))
        out.append(LoopSystem("clik", ["e_x", "e_y", "e_z", "e_yaw", "e_pitch", "e_roll"], A,
                              "eq. (10): de/dt = -K e for a square J_gamma; discretisation and wrap in U"))
    else:  # the task's rows S of J_A = T_A^-1 J_gamma: de_S/dt = -S J_A (S J_A)^+ K_S e_S (= -K_S, full rank)
        Js = np.linalg.solve(TA, Jg)[list(rows)]
        A = -Js @ np.linalg.pinv(Js) @ np.diag(np.asarray(gn.clik.k, float)[list(rows)])
        names = ["e_x", "e_y", "e_z", "e_yaw", "e_pitch", "e_roll"]
        out.append(LoopSystem("clik", [names[i] for i in rows], A,
                              "eq. (10) on the task's rows: de/dt = -K e for full-rank rows; discretisation and wrap in U"))
    return out


# --------------------------------------------------------------------------- along a run


def _run_states(res, stride: int = 1, lagged=None):
    """Full closed-loop states at the logged rows (with the logged integrals; ``lagged``: the rotors whose
    logged thrusts are states too) and the integrals' rates."""
    chi, dchi, gamma_r = res.chi, res.dchi, res.gamma_r
    psi = chi[:, 3]
    ex, ey = gamma_r[:, 0] - chi[:, 0], gamma_r[:, 1] - chi[:, 1]
    eh = np.stack([np.cos(psi) * ex + np.sin(psi) * ey, -np.sin(psi) * ex + np.cos(psi) * ey], axis=1)
    ez = gamma_r[:, 2] - chi[:, 2]
    eyaw = np.arctan2(np.sin(gamma_r[:, 3] - psi), np.cos(gamma_r[:, 3] - psi))
    E = np.column_stack([eh, ez, eyaw])
    X = np.hstack([chi, dchi, gamma_r, res.integrals] + ([res.rotor_thrust[:, lagged]] if lagged else []))
    sl = slice(None, None, stride)
    return res.t[sl], X[sl], E[sl]


def disturbance_along_run(cl: ClosedLoopCasadi, loops, x_eq, res, *, stride: int = 1) -> dict:
    """``x(t)``, ``U(t) = dx/dt - A x`` per loop along a simulated run (rows every ``stride`` periods).

    ``dx/dt`` is exact where the model gives it (rates, accelerations from the
    forward dynamics under the logged commands, integral rates = errors,
    CLIK reference rates from the forward-Euler log) and a central
    difference for the demands' and the CLIK error's rates.
    """
    nq, n, model = cl.nq, cl.n, cl.model
    t, X, E = _run_states(res, stride, cl.lagged if cl.rotors is not None else None)
    rows = t.size
    cmd = np.hstack([res.thrust[:, None], res.body_moment, res.joint_torque])[::stride]
    dd = np.empty((rows, nq))
    for k in range(rows):
        dd[k] = model.forward_dynamics(X[k, :nq], X[k, nq:2 * nq], model.input_matrix(X[k, :nq]) @ cmd[k])
    g_all = res.gamma_r
    dt = float(res.scenario.control_period)
    dg_all = np.vstack([np.diff(g_all, axis=0) / dt, np.zeros((1, g_all.shape[1]))])
    if g_all.shape[0] > 1:
        dg_all[-1] = dg_all[-2]
    dg = dg_all[::stride]
    chi, dchi, g = X[:, :nq], X[:, nq:2 * nq], X[:, 2 * nq:2 * nq + 4 + n]
    I = X[:, 2 * nq + 4 + n:]
    xe = x_eq
    chi_e, g_e = xe[:nq], xe[2 * nq:2 * nq + 4 + n]
    I_e = xe[2 * nq + 4 + n:]
    # demands (continuous law with the exact acceleration)
    gn = cl.gains
    xy = gn.xy
    psi = chi[:, 3]
    c, s = np.cos(psi), np.sin(psi)
    vh = np.stack([c * dchi[:, 0] + s * dchi[:, 1], -s * dchi[:, 0] + c * dchi[:, 1]], axis=1)
    ah = np.stack([c * dd[:, 0] + s * dd[:, 1], -s * dd[:, 0] + c * dd[:, 1]], axis=1)
    dem = np.stack([xy.kp[i] * (E[:, i] + xy.ki[i] * I[:, i] - xy.kd[i] * vh[:, i] - xy.kdd[i] * ah[:, i])
                    for i in range(2)], axis=1)
    dem_e = np.asarray(cl.aux(xe)[1]).ravel()
    ddem = np.gradient(dem, t, axis=0) if rows > 2 else np.zeros_like(dem)
    out = {}
    for L in loops:
        if L.name == "roll_pitch":
            x = np.column_stack([chi[:, 4] - dem[:, 0] - (chi_e[4] - dem_e[0]), chi[:, 5] - dem[:, 1] - (chi_e[5] - dem_e[1]),
                                 dchi[:, 4], dchi[:, 5]])
            xd = np.column_stack([dchi[:, 4] - ddem[:, 0], dchi[:, 5] - ddem[:, 1], dd[:, 4], dd[:, 5]])
        elif L.name == "yaw":
            x = np.column_stack([I[:, 3] - I_e[3], chi[:, 3] - g[:, 3] - (chi_e[3] - g_e[3]), dchi[:, 3]])
            xd = np.column_stack([E[:, 3], dchi[:, 3] - dg[:, 3], dd[:, 3]])
        elif L.name == "xy":
            x = np.column_stack([I[:, 0:2] - I_e[0:2], chi[:, 0:2] - g[:, 0:2] - (chi_e[0:2] - g_e[0:2]), dchi[:, 0:2]])
            xd = np.column_stack([E[:, 0:2], dchi[:, 0:2] - dg[:, 0:2], dd[:, 0:2]])
        elif L.name == "z":
            x = np.column_stack([I[:, 2] - I_e[2], chi[:, 2] - g[:, 2] - (chi_e[2] - g_e[2]), dchi[:, 2]])
            xd = np.column_stack([E[:, 2], dchi[:, 2] - dg[:, 2], dd[:, 2]])
        elif L.name.startswith("joint_"):
            i = int(L.name.split("_")[1]) - 1
            j = 6 + i
            x = np.column_stack([chi[:, j] - g[:, 4 + i] - (chi_e[j] - g_e[4 + i]), dchi[:, j]])
            xd = np.column_stack([dchi[:, j] - dg[:, 4 + i], dd[:, j]])
        elif L.name == "clik":
            xed = res.target
            e = np.empty((rows, 6))
            from amv_codegen.laws.rotations import matrix_to_euler_zyx

            for k in range(rows):
                chi_r = np.concatenate([g[k, :4], chi[k, 4:6], g[k, 4:]])
                p, R = model.ee_pose(chi_r)
                ph = matrix_to_euler_zyx(R)
                e[k, :3] = xed[:3] - p
                d = xed[3:] - ph
                e[k, 3:] = np.arctan2(np.sin(d), np.cos(d))
            sel = task_rows(cl.options.task)
            x = e if sel is None else e[:, list(sel)]
            xd = np.gradient(x, t, axis=0) if rows > 2 else np.zeros_like(x)
        else:  # pragma: no cover
            continue
        U = xd - x @ L.A.T
        out[L.name] = {"t": t, "x": x, "U": U}
    return out


def _intervals(t, mask) -> list:
    """``[[t_start, t_end], ...]`` of the runs where ``mask`` is True."""
    if t.size == 0:
        return []
    m = np.concatenate([[False], mask, [False]]).astype(int)
    d = np.diff(m)
    starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1
    return [[float(t[a]), float(t[b])] for a, b in zip(starts, ends)]


@dataclass
class LoopReport:
    """Eq. (16)-(21) for one loop."""

    name: str
    states: list
    A: np.ndarray
    equation: str
    eigenvalues: np.ndarray
    hurwitz: bool
    lyap: dict | None
    condition: dict | None = None

    def as_dict(self) -> dict:
        d = {
            "name": self.name,
            "states": self.states,
            "equation": self.equation,
            "A": self.A.tolist(),
            "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
            "hurwitz": self.hurwitz,
            "max_real_part": float(np.max(self.eigenvalues.real)),
        }
        if self.lyap is not None:
            d.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.lyap.items()})
        if self.condition is not None:
            d["condition"] = self.condition
        return d


def loop_report(L: LoopSystem, Q=None, along=None) -> LoopReport:
    ev = np.linalg.eigvals(L.A)
    hurwitz = bool(np.max(ev.real) < 0.0)
    ly = lyapunov(L.A, Q) if hurwitz else None
    cond = None
    if ly is not None and along is not None:
        t, x, U = along["t"], along["x"], along["U"]
        nx, nU = np.linalg.norm(x, axis=1), np.linalg.norm(U, axis=1)
        bound = ly["gain"] * nU
        holds = nx >= bound
        fails = ~holds
        # why the bound fails where it does: it needs ||x|| / ||U|| >= gain, while a loop driven by U
        # (not decaying from an error of its own) sits near its quasi-static response x ~ -A^-1 U
        driven = nU > 0
        ratio = nx[driven] / nU[driven] if driven.any() else np.zeros(0)
        cond = {
            "bound": "||x|| >= 2 lambda_max(P) ||U|| / lambda_min(Q)",
            "paper_eq21": "||U|| <= lambda_min(Q) ||x|| / (2 lambda_max(P))  (eq. 21 is Q = I)",
            "rows": int(t.size),
            "fraction_holds": float(holds.mean()) if t.size else None,
            "holds_everywhere": bool(holds.all()),
            "first_failure_s": float(t[fails][0]) if fails.any() else None,
            "last_failure_s": float(t[fails][-1]) if fails.any() else None,
            "failure_intervals_s": _intervals(t, fails)[:20],
            "n_failure_intervals": len(_intervals(t, fails)),
            "max_norm_U": float(nU.max()) if t.size else None,
            "max_norm_x": float(nx.max()) if t.size else None,
            "max_ultimate_bound": float(bound.max()) if t.size else None,
            "final_norm_x": float(nx[-1]) if t.size else None,
            "final_ultimate_bound": float(bound[-1]) if t.size else None,
            "initial_norm_x": float(nx[0]) if t.size else None,
            "required_ratio_x_over_U": float(ly["gain"]),
            "max_ratio_x_over_U": float(ratio.max()) if ratio.size else None,
            "median_ratio_x_over_U": float(np.median(ratio)) if ratio.size else None,
            "quasi_static_ratio": float(np.linalg.norm(np.linalg.inv(L.A), 2)),
        }
    return LoopReport(L.name, L.states, L.A, L.equation, ev, hurwitz, ly, cond)


# --------------------------------------------------------------------------- whole loop


def fit_envelope_rate(t, err, *, lo: float | None = None, hi: float | None = None, offset: float = 0.0) -> dict:
    """Exponential decay rate of ``err(t)`` (``>= 0``) from its envelope.

    The envelope is the running maximum of ``|err - offset|`` taken backwards
    in time (the smallest non-increasing curve above the signal); a line is
    fitted to its logarithm where the envelope lies between ``lo`` and ``hi``
    (default 0.1 % and 10 % of its initial value: past the initial
    transient, above the numerical floor).

    Returns
    -------
    dict
        ``rate`` (1/s), ``time_constant_s``, ``t_start``, ``t_end``, ``r2``.
    """
    t = np.asarray(t, float)
    y = np.abs(np.asarray(err, float) - offset)
    env = np.maximum.accumulate(y[::-1])[::-1]
    e0 = env[0]
    hi = 0.1 * e0 if hi is None else hi
    lo = 1e-3 * e0 if lo is None else lo
    m = (env <= hi) & (env >= lo) & (env > 0)
    if m.sum() < 10:
        return {"rate": None, "time_constant_s": None, "t_start": None, "t_end": None, "r2": None}
    tt, ly = t[m], np.log(env[m])
    p = np.polyfit(tt, ly, 1)
    fit = np.polyval(p, tt)
    r2 = 1.0 - np.sum((ly - fit) ** 2) / max(np.sum((ly - ly.mean()) ** 2), 1e-300)
    rate = -float(p[0])
    return {"rate": rate, "time_constant_s": (1.0 / rate) if rate > 0 else None, "t_start": float(tt[0]),
            "t_end": float(tt[-1]), "r2": float(r2)}


#: The integral states and the gain ``ki`` (section, key, channel) of the law they belong to.
_INTEGRAL_GAINS = {"int_x": ("xy", "ki", 0), "int_y": ("xy", "ki", 1), "int_z": ("z", "ki", None),
                   "int_yaw": ("yaw", "ki", None)}


def _integral_gain_of(cl: ClosedLoopCasadi, lam, v, names) -> str | None:
    """``"yaw.ki = 0.001"`` when a real mode lives in one integral state and sits at ``-ki`` of its law (10 %).

    A PID ``kp (e + ki int e) - ...`` whose PD part is fast compared with ``ki``
    has a closed-loop pole near the zero at ``s = -ki``: its time constant is ``1/ki``,
    set by the integral gain alone, and the pole nearly cancels that zero.
    """
    if abs(lam.imag) > 1e-9 or lam.real >= 0:
        return None
    state = names[int(np.argmax(np.abs(v)))]
    if state not in _INTEGRAL_GAINS:
        return None
    section, key, ch = _INTEGRAL_GAINS[state]
    ki = getattr(getattr(cl.gains, section), key)
    ki = float(np.atleast_1d(ki)[0 if ch is None else ch])
    if ki > 0 and abs(-lam.real - ki) <= 0.1 * ki:
        return f"{section}.{key} = {ki:g}"
    return None


def whole_loop(cl: ClosedLoopCasadi, x_eq, x0=None) -> dict:
    """Eigen-analysis of the complete closed loop at ``x_eq`` (continuous and sampled)."""
    Ac = cl.jac(x_eq)
    Ad = np.asarray(cl.step_jac(x_eq))
    N = cl.equilibrium_family(x_eq)
    ev, V = np.linalg.eig(Ac)
    if N.shape[1]:  # drop the family's eigenvalues 0 (the r closest to 0: off_family's spectrum is the rest)
        keep = np.sort(np.argsort(np.abs(ev))[N.shape[1]:])
        ev, V = ev[keep], V[:, keep]
    evd = np.linalg.eigvals(off_family(Ad, N))
    max_re = float(np.max(ev.real))
    rho = float(np.max(np.abs(evd)))
    order = np.argsort(-ev.real)
    # the modes the EE position error shows: C = d p_e / d chi at the equilibrium (finite differences)
    nq = cl.nq
    chi_e = x_eq[:nq]
    C = np.zeros((3, cl.nx))
    h = 1e-7
    for j in range(nq):
        dp = np.zeros(nq)
        dp[j] = h
        C[:, j] = (cl.model.ee_pose(chi_e + dp)[0] - cl.model.ee_pose(chi_e - dp)[0]) / (2 * h)
    modes = []
    if x0 is not None:
        coeff = np.linalg.lstsq(V, np.asarray(x0, float) - x_eq, rcond=None)[0] if N.shape[1] else \
            np.linalg.inv(V) @ (np.asarray(x0, float) - x_eq)
    else:
        coeff = np.ones(V.shape[1])
    names = cl.state_names()
    for i in order:
        lam = ev[i]
        contrib = float(np.linalg.norm(C @ V[:, i]) * abs(coeff[i]))
        modes.append({"eigenvalue": [float(lam.real), float(lam.imag)],
                      "time_constant_s": float(-1.0 / lam.real) if lam.real < 0 else None,
                      "damping": float(-lam.real / abs(lam)) if abs(lam) > 0 else None,
                      "ee_contribution_m": contrib,
                      "state": names[int(np.argmax(np.abs(V[:, i])))],
                      "set_by": _integral_gain_of(cl, lam, V[:, i], names)})
    total = sum(m["ee_contribution_m"] for m in modes) or 1.0
    thr = 0.01 * total
    visible = [m for m in modes if m["ee_contribution_m"] >= thr]
    dom_vis = visible[0] if visible else None
    return {
        "n_states": cl.nx,
        "equilibrium_family_dim": int(N.shape[1]),
        "state_names": names,
        "eigenvalues": [[float(z.real), float(z.imag)] for z in ev[order]],
        "max_real_part": max_re,
        "locally_asymptotically_stable": bool(max_re < 0.0),
        "dominant_time_constant_s": float(-1.0 / max_re) if max_re < 0 else None,
        "dominant_eigenvalue": [float(ev[order[0]].real), float(ev[order[0]].imag)],
        "dominant_mode": modes[0],
        "sampled": {
            "period_s": cl.dt,
            "integrator": cl.integrator.name,
            "control_every": cl.control_every,
            "eigenvalues": [[float(z.real), float(z.imag)] for z in evd[np.argsort(-np.abs(evd))]],
            "spectral_radius": rho,
            "stable": bool(rho < 1.0),
            "equivalent_max_real_part": float(math.log(rho) / cl.dt) if rho > 0 else None,
        },
        "modes": modes,
        "ee_visible_dominant": dom_vis,
        "_Ac": Ac,
        "_Ad": Ad,
    }


# --------------------------------------------------------------------------- motor lag


def lag_margin(cl: ClosedLoopCasadi, x_eq, *, scale_min: float | None = None, scale_max: float = 100.0,
               rtol: float = 1e-3) -> dict:
    """How much motor lag the sampled loop tolerates: the largest time-constant scale with spectral radius < 1.

    The loop's thrust commands are held over the period and each thrust lags its command with
    ``scale tau_m`` (:meth:`ClosedLoopCasadi.set_time_constant_scale`); the equilibrium does not
    depend on ``tau_m`` (there ``f = A c``), so only the Jacobian is re-evaluated.  The spectral
    radius grows with the lag on the usual vehicle (its phase lag eats the attitude loops' damping),
    so a bisection in the scale finds the boundary; the scale is restored afterwards.

    Parameters
    ----------
    cl : ClosedLoopCasadi
        With ``actuation="rotors"``.
    x_eq : array_like, shape (nx,)
    scale_min, scale_max : float
        Scanned scales of the model's time constants; ``scale_min`` defaults to the one that makes the
        shortest lag one integration step (a shorter lag is stiff for the explicit integrators: the
        sampled map, like the simulator, then diverges through the integration of the lag itself).
    rtol : float
        Relative width of the final bracket.

    Returns
    -------
    dict
        ``scale_max_stable`` (None: unstable at ``scale_min``; ``scale_max`` when stable over the scan),
        ``time_constant_max_s`` (the largest lag of the model's rotors times that scale),
        ``time_constant_s`` (the model's largest), ``rho`` (spectral radius at the model's lag),
        ``growth_rate_1_s`` (``ln(rho) / T``: > 0 unstable).
    """
    if cl.rotors is None or not cl.lagged:
        raise ValueError("lag_margin needs a closed loop with actuation='rotors' and lagged rotors")
    x_eq = np.asarray(x_eq, float)
    keep = cl.time_constant_scale
    tau = float(np.max(cl.rotors.time_constant))
    if scale_min is None:
        scale_min = min(1.0, (cl.dt / cl.control_every) / float(np.min(cl.rotors.time_constant[cl.lagged])))

    def rho(scale):
        cl.set_time_constant_scale(scale)
        return float(np.max(np.abs(np.linalg.eigvals(off_family(np.asarray(cl.step_jac(x_eq)),
                                                                  cl.equilibrium_family(x_eq))))))

    try:
        r1 = rho(1.0)
        if not rho(scale_min) < 1.0:
            best = None
        elif rho(scale_max) < 1.0:
            best = scale_max
        else:
            a, b = scale_min, scale_max
            while b - a > rtol * a:
                m = math.sqrt(a * b)
                a, b = (m, b) if rho(m) < 1.0 else (a, m)
            best = a
    finally:
        cl.set_time_constant_scale(keep)
    return {"scale_max_stable": best, "time_constant_max_s": None if best is None else best * tau,
            "time_constant_s": tau, "rho": r1, "growth_rate_1_s": math.log(r1) / cl.dt,
            "scanned_scales": [scale_min, scale_max]}


# --------------------------------------------------------------------------- stable step


#: RK4 steps per control period of the reference sampled-data loop of :func:`step_bounds` (the controller
#: at its period, the plant integrated almost exactly).  On the benchmark the bound is the same to 1e-4
#: with 1, 2, 4, 8 and 16 steps (1.600 ms): the ZOH period limits it, not the integration.
EXACT_SUBSTEPS = 4


def step_bound(cl: ClosedLoopCasadi, x_eq, *, integrator: str | None = None, control_every: int | None = None,
               substeps: int | None = None, dt_min: float = 1e-5, dt_max: float = 0.1, rtol: float = 1e-4) -> dict:
    """Largest integration step ``dt`` for which the sampled closed loop at ``x_eq`` is stable.

    The sampled map is one control period ``T = control_every dt`` (controller
    update, ZOH, ``substeps`` steps of ``integrator``, default ``control_every``
    steps of ``dt``), linearised at the equilibrium; its spectral radius
    ``rho(dt)`` is scanned from ``dt_min`` upward (factor 1.25) and the first
    crossing of 1 is bisected (relative width ``rtol``).  Every step below the
    bound is stable (it is the *first* crossing); the map's eigenvalues move
    continuously with ``dt``, and ``rho -> 1-`` as ``dt -> 0`` for a Hurwitz
    continuous loop.

    Parameters
    ----------
    cl : ClosedLoopCasadi
        Its gains, target and model; its own ``dt`` is not used.
    x_eq : array_like, shape (nx,)
        The equilibrium (:func:`find_equilibrium`; also a fixed point of the sampled map).
    integrator, control_every : optional
        Default the closed loop's (the scenario's).
    substeps : int, optional
        Plant steps per control period (default ``control_every``): :data:`EXACT_SUBSTEPS`
        RK4 steps give the sampled-data loop with the plant integrated almost exactly.

    Returns
    -------
    dict
        ``integrator``, ``control_every``, ``substeps``; ``dt_max_s``: the bound on
        ``dt`` (s; None when stable over the whole scan, 0.0 when unstable at ``dt_min``);
        ``control_period_max_s`` (``control_every dt_max_s``); ``rho_below``/``rho_above``:
        the spectral radius at the bisection's last stable and first unstable step;
        ``scanned_s``: ``[dt_min, dt_max]``.
    """
    integ = cl.integrator.name if integrator is None else get_integrator(integrator).name
    ce = cl.control_every if control_every is None else int(control_every)
    sub = ce if substeps is None else int(substeps)
    x_eq = np.asarray(x_eq, float)

    def rho(dt):
        return cl.spectral_radius(x_eq, ce * dt, integrator=integ, control_every=sub)

    out = {"integrator": integ, "control_every": ce, "substeps": sub, "scanned_s": [dt_min, dt_max]}
    a, ra = dt_min, rho(dt_min)
    if not ra < 1.0:
        return {**out, "dt_max_s": 0.0, "control_period_max_s": 0.0, "rho_below": None, "rho_above": ra}
    b = rb = None
    while a < dt_max:
        d = min(1.25 * a, dt_max)
        r = rho(d)
        if not r < 1.0:
            b, rb = d, r
            break
        a, ra = d, r
    if b is None:
        return {**out, "dt_max_s": None, "control_period_max_s": None, "rho_below": ra, "rho_above": None}
    while (b - a) > rtol * a:
        m = math.sqrt(a * b)
        r = rho(m)
        if r < 1.0:
            a, ra = m, r
        else:
            b, rb = m, r
    return {**out, "dt_max_s": a, "control_period_max_s": ce * a, "rho_below": ra, "rho_above": rb}


def step_bounds(cl: ClosedLoopCasadi, x_eq, *, integrators=None, **kw) -> dict:
    """:func:`step_bound` for the integrators (default every one of the registry) at the loop's ``control_every``, and for the reference.

    Returns
    -------
    dict
        ``by_integrator``: ``{name: step_bound(...)}``; ``sampled_data``: the
        controller at its period with the plant integrated almost exactly (RK4,
        :data:`EXACT_SUBSTEPS` steps per period), its ``dt_max_s`` expressed as the
        scenario's step (``control_period_max_s / control_every``): a run whose
        ``dt`` is above it but below its own integrator's bound stays bounded
        only through that integrator's error (an artefact of the integration).
    """
    from amv_codegen.spec.integrators import NAMES

    by = {name: step_bound(cl, x_eq, integrator=name, **kw) for name in (NAMES if integrators is None else integrators)}
    ref = step_bound(cl, x_eq, integrator="rk4", substeps=EXACT_SUBSTEPS, **kw)
    return {"control_every": cl.control_every, "by_integrator": by, "sampled_data": ref}


def step_warning(bounds: dict, dt: float, integrator: str) -> str | None:
    """The warning for a run at step ``dt`` with ``integrator`` (None when ``dt`` is below both bounds).

    Parameters
    ----------
    bounds : dict
        :func:`step_bounds` of the run's closed loop (gains, target, ``control_every``).
    dt : float
        Integration step, s.
    integrator : str
    """
    own = bounds["by_integrator"][integrator]["dt_max_s"]
    ref = bounds["sampled_data"]["dt_max_s"]
    ms = lambda v: f"{1e3 * v:.3g} ms"  # noqa: E731
    if own == 0.0:
        return (f"the sampled closed loop with {integrator} is unstable at every step down to "
                f"{ms(bounds['by_integrator'][integrator]['scanned_s'][0])} (linearisation at the target): "
                "expect the run to diverge")
    if own is not None and dt > own:
        return (f"dt = {ms(dt)} is above the stable step of the sampled closed loop with {integrator} "
                f"({ms(own)}, linearisation at the target): expect the run to diverge (how soon depends on "
                "how far above)")
    if ref is not None and dt > ref:
        return (f"dt = {ms(dt)} is above the stable step of the sampled-data loop ({ms(ref)}: the controller at "
                f"this period with the plant integrated exactly diverges); the {integrator} run stays bounded only "
                f"through the integrator's error, so its result is an artefact of the integration")
    return None


def check_step(model, gains: Gains, scenario, *, options: ControllerOptions | None = None) -> dict:
    """The stable step of a run's closed loop and the warning for its ``dt`` (:func:`step_warning`).

    Builds the loop of the run (gains, target, ``control_every``), finds the
    target equilibrium from the initial hover and bounds the step for the
    run's integrator and for the sampled-data reference.  More than a second
    (the CasADi expressions are built): callers run it only when needed.

    Returns
    -------
    dict
        ``bounds`` (:func:`step_bounds`, or None when the equilibrium is not
        found), ``warning`` (str or None), ``why`` (why there are no bounds).
    """
    target = Target(scenario.ee_position_desired, scenario.ee_euler_desired)
    cl = ClosedLoopCasadi(model, gains, target=target, dt=scenario.control_period, control_every=scenario.control_every,
                          integrator=scenario.integrator, options=options)
    x0 = _initial_state(cl, scenario)
    try:
        x_eq = find_equilibrium(cl, x0)
    except RuntimeError as exc:
        return {"bounds": None, "warning": None, "why": str(exc)}
    b = step_bounds(cl, x_eq, integrators=(cl.integrator.name,))
    return {"bounds": b, "warning": step_warning(b, scenario.dt, cl.integrator.name), "why": None}


def _initial_state(cl: ClosedLoopCasadi, scn) -> np.ndarray:
    """The closed-loop state at the scenario's start (references at the start pose, integrals zero)."""
    n = cl.n
    chi0 = np.concatenate([scn.base_position0, scn.base_euler0, np.zeros(n) if scn.q0 is None else scn.q0])
    dchi0 = np.zeros(cl.nq) if scn.dchi0 is None else np.asarray(scn.dchi0, float)
    return cl.pack(chi0, dchi0, np.concatenate([chi0[:4], chi0[6:]]), [0, 0], 0, 0)


# --------------------------------------------------------------------------- eq. (22)


def composite_check(cl: ClosedLoopCasadi, x_eq, reports) -> dict:
    """Eq. (22) on the linearisation: is ``V_cl = sum_i x_i^T P_i x_i`` a Lyapunov function of the whole loop?

    The loops' states are linear functions of the full state near ``x_eq``,
    ``z = T dx`` (``T`` from the definitions of :func:`loop_systems`, with the
    CasADi Jacobians of the demands and of the CLIK error).  When ``T`` is
    square and invertible, ``dz = T A_cl T^-1 z`` and ``dV_cl/dt =
    z^T (A_z^T P + P A_z) z`` with ``P = blockdiag(P_i)``: eq. (22) holds
    locally iff that symmetric matrix is negative definite.
    """
    nq, n, nx = cl.nq, cl.n, cl.nx
    x_eq = np.asarray(x_eq, float)
    if any(r.lyap is None for r in reports):
        return {"applicable": False, "why": "a loop is not Hurwitz (no P_i)"}
    Dd, De = (np.asarray(M) for M in cl.loop_coord_jac(x_eq))
    o = 2 * nq + 4 + n
    iI = {"x": o, "y": o + 1, "z": o + 2, "yaw": o + 3}
    iv = lambda j: nq + j  # noqa: E731
    ig = lambda j: 2 * nq + j  # noqa: E731

    def unit(j):
        r = np.zeros(nx)
        r[j] = 1.0
        return r

    rows = {}
    rows["roll_pitch"] = [unit(4) - Dd[0], unit(5) - Dd[1], unit(iv(4)), unit(iv(5))]
    rows["yaw"] = [unit(iI["yaw"]), unit(3) - unit(ig(3)), unit(iv(3))]
    rows["xy"] = [unit(iI["x"]), unit(iI["y"]), unit(0) - unit(ig(0)), unit(1) - unit(ig(1)), unit(iv(0)), unit(iv(1))]
    rows["z"] = [unit(iI["z"]), unit(2) - unit(ig(2)), unit(iv(2))]
    for i in range(n):
        rows[f"joint_{i + 1}"] = [unit(6 + i) - unit(ig(4 + i)), unit(iv(6 + i))]
    sel = task_rows(cl.options.task)
    rows["clik"] = list(De) if sel is None else [De[i] for i in sel]
    T = np.vstack([np.vstack(rows[r.name]) for r in reports])
    if T.shape[0] != nx:
        return {"applicable": False, "why": f"the loops have {T.shape[0]} states, the closed loop {nx}: no change of coordinates"}
    cond = float(np.linalg.cond(T))
    if not np.isfinite(cond) or cond > 1e12:
        return {"applicable": False, "why": f"loop coordinates not independent (cond {cond:.3g})"}
    Az = T @ cl.jac(x_eq) @ np.linalg.inv(T)
    P = _block_diag([r.lyap["P"] for r in reports])
    M = Az.T @ P + P @ Az
    M = 0.5 * (M + M.T)
    ev = np.linalg.eigvalsh(M)
    off = Az.copy()
    k = 0
    for r in reports:
        m = r.A.shape[0]
        off[k:k + m, k:k + m] = 0.0
        k += m
    return {
        "applicable": True,
        "coordinates_condition_number": cond,
        "max_eigenvalue_dVdt_matrix": float(ev.max()),
        "min_eigenvalue_dVdt_matrix": float(ev.min()),
        "negative_definite": bool(ev.max() < 0.0),
        "coupling_norm": float(np.linalg.norm(off, 2)),
        "note": "dV_cl/dt = z^T (A_z^T P + P A_z) z, P = blockdiag(P_i) of the loops (Q = I each)",
    }


# --------------------------------------------------------------------------- driver


def analyse(model=None, gains: Gains | None = None, *, scenario=None, Q=None, stride: int = 1, run=True,
            options: ControllerOptions | None = None, with_step_bounds: bool = True, actuation: str | None = None,
            time_constant_scale: float = 1.0) -> dict:
    """Everything: equilibrium, per-loop reports, whole-loop eigen-analysis, run-based checks.

    Parameters
    ----------
    model : Model, optional
        Default the bundled benchmark.
    gains : Gains, optional
        Default the model file's (the paper's).
    scenario : Scenario, optional
        Default the model's ``[scenario]``.
    Q : array_like or None
        ``Q`` of the Lyapunov equations (same size for every loop only if given
        as a scalar multiple of identity: pass a float); default ``I``.
    stride : int
        Rows of the run used for ``U(t)``.
    run : bool
        Simulate the scenario (C backend) for ``U(t)`` and the envelope fit.
    with_step_bounds : bool
        Bound the stable integration step (:func:`step_bounds`: every integrator and the
        sampled-data reference at the scenario's ``control_every``; about 2 s).
    actuation : {"ideal", "rotors"}, optional
        The plant of the linearised loop (:class:`ClosedLoopCasadi`) and of the run.  Default: the
        ideal wrench in the linearisation, the simulator's default in the run (rotors when the model
        has them).
    time_constant_scale : float
        Motor time constants times this, in the linearisation (``actuation="rotors"``).

    Returns
    -------
    dict
        ``equilibrium``, ``loops`` (list of LoopReport), ``whole`` (dict), ``composite`` (eq. 22, dict),
        ``run`` (Result or None), ``envelope`` (dict), ``cl`` (ClosedLoopCasadi),
        ``step_bounds`` (dict or None), ``lag_margin`` (:func:`lag_margin`, with lagged rotors; else None).
    """
    from amv_codegen.runtime.model import load_model
    from amv_codegen.spec.config import config_from_spec
    from amv_codegen.sim.core import run as sim_run

    model = load_model() if model is None else model
    cfg = config_from_spec(model.spec)
    gains = cfg.gains if gains is None else gains
    scn = cfg.scenario if scenario is None else scenario
    options = cfg.options if options is None else options
    target = Target(scn.ee_position_desired, scn.ee_euler_desired)
    cl = ClosedLoopCasadi(model, gains, target=target, dt=scn.control_period, control_every=scn.control_every,
                          integrator=scn.integrator, options=options, actuation=actuation or "ideal",
                          time_constant_scale=time_constant_scale)
    res = None
    x0 = _initial_state(cl, scn)
    if run:
        res = sim_run(scn, model=model, gains=gains, options=options, actuation=actuation)
        fs = res.final_state
        thrust = res.rotor_thrust[-1] if cl.rotors is not None and res.rotor_thrust is not None else None
        guess = cl.pack(res.chi[-1], res.dchi[-1], fs.gamma_r, fs.int_xy, fs.int_z, fs.int_yaw, thrust)
        if res.status != "ok" or not np.all(np.isfinite(guess)):
            guess = None
    else:
        guess = None
    if guess is None:  # no (good) run: Newton from the initial hover state (it converges from there on the benchmark)
        guess = x0
    x_eq = find_equilibrium(cl, guess)
    loops = loop_systems(cl, x_eq)
    along = disturbance_along_run(cl, loops, x_eq, res, stride=stride) if (res is not None and res.status == "ok") else {}
    if Q is not None and np.ndim(Q) == 0:
        Qf = lambda k: float(Q) * np.eye(k)  # noqa: E731
    else:
        Qf = lambda k: None  # noqa: E731
    reports = [loop_report(L, Qf(L.A.shape[0]), along.get(L.name)) for L in loops]
    whole = whole_loop(cl, x_eq, x0)
    try:
        composite = composite_check(cl, x_eq, reports)
    except np.linalg.LinAlgError as exc:  # pragma: no cover
        composite = {"applicable": False, "why": str(exc)}
    steps = step_bounds(cl, x_eq) if with_step_bounds else None
    lag = lag_margin(cl, x_eq) if cl.lagged else None
    env = None
    if res is not None and res.t.size > 10:
        # the EE error settles on the arm-sag offset (no gravity compensation): fit |e - e_inf|
        p_eq = model.ee_pose(x_eq[:cl.nq])[0]
        e_inf = np.asarray(target.x_ed[:3]) - p_eq
        dev = np.linalg.norm(res.ee_pos_err - e_inf, axis=1)
        env = fit_envelope_rate(res.t, dev)
        env["steady_ee_error_m"] = float(np.linalg.norm(e_inf))
    return {"equilibrium": x_eq, "x0": x0, "loops": reports, "whole": whole, "composite": composite, "run": res,
            "envelope": env, "cl": cl, "step_bounds": steps, "lag_margin": lag,
            "gains": gains, "scenario": scn}
