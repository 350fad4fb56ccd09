"""The hierarchical controller of Figure 3, in discrete time.

One control period (``dt``, commands held over it) does, in this order
(CONVENTIONS.md, "Discrete-time details"):

1. The inner loops take their references from ``gamma_r`` at the *start* of
   the period: ``p_b* = gamma_r[0:3]``, ``psi* = gamma_r[3]``, ``q* = gamma_r[4:]``.
2. Every integral adds ``error * dt``; the law of this period already uses
   the updated integral.
3. x-y PID (13) in the heading frame -> ``theta*, phi*``; z PID (14) ->
   thrust; yaw PID (12) -> ``tau_z = -U_yaw``; roll/pitch PD (11) ->
   ``tau_x, tau_y``; joint PD (15) (+ optional gravity compensation) -> ``tau``.
4. The ``kdd`` terms use the *current* base acceleration ``a = ddchi[0:3]``.
   The commands are affine in ``a``, ``c = c0 + D a``, and the forward
   dynamics are affine in the commands, ``ddchi = A^-1 (G c - b)``, so ``a``
   solves the 3x3 system ``(I - S A^-1 G D) a = S A^-1 (G c0 - b)``
   (``S`` selects rows 0:3).  The algebraic loop is solved exactly, not
   by a delayed finite difference.
5. CLIK (10) with the measured ``sigma_b, dsigma_b``: forward Euler,
   ``gamma_r <- gamma_r + dt * dgamma_r``, used by the next period.

Optional limits (:class:`amv_codegen.spec.config.Limits`) clip the tilt demands,
the thrust and the moments inside the loop solve (an active-set iteration,
so the solved acceleration is the one the clipped commands produce), clip
the joint torques, and clip the joint references ``q*``; the period is then
flagged ``saturated``.

Command vector ``c = [thrust, tau_x, tau_y, tau_z, tau_1..tau_n]`` (N, N m in
B, N m), as in ``model.input_matrix``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from amv_codegen.spec.config import ControllerOptions, Gains, Limits, default_limits, per_joint
from amv_codegen.contract.constants import (CRAMER_DET_THRESHOLD, MAX_ACTIVE_SET_ITERATIONS, MAX_MEASURED_COORDINATE,
                                            MAX_MEASURED_RATE, MAX_TARGET_PITCH, MIN_MEASURED_COS_TILT)
from amv_codegen.contract.layouts import CTRL_STATUS
from amv_codegen.laws.attitude import (body_rate, body_yaw_rate, desired_attitude, desired_force, geometric_gains,
                                      geometric_moment, geometric_thrust, roll_pitch_pd, yaw_moment, yaw_pid,
                                      zyx_rotation)
from amv_codegen.laws.clik import clik_rate, gamma_from_chi, task_rows
from amv_codegen.laws.joint import joint_pd
from amv_codegen.laws.ops import saturate, wrap_to_pi
from amv_codegen.laws.position import to_heading_frame, xy_accel_sensitivity, xy_pid, z_accel_sensitivity, z_pid

__all__ = ["Target", "ControllerState", "ControlOutput", "HierarchicalController", "LawTerms", "law_terms", "tracking_errors",
           "STATUS", "input_status"]

#: Status name -> code of one period (:data:`amv_codegen.contract.layouts.CTRL_STATUS`; the C's ``AMV_<MODEL>_STATUS_*``).
STATUS = {name: code for name, code, _ in CTRL_STATUS}


@dataclass(frozen=True)
class Target:
    """Desired EE pose ``x_ed = [p_ed; phi_ed]`` and optional rate.

    Attributes
    ----------
    position : tuple of 3 floats
        ``p_ed``, m, world frame.
    euler : tuple of 3 floats
        ``phi_ed`` = ZYX ``[yaw, pitch, roll]``, rad.
    rate : tuple of 6 floats or None
        ``dx_ed = [dp_ed; dphi_ed]`` (m/s, rad/s); ``None`` for a set point.
    """

    position: tuple = (0.0, 0.0, 0.0)
    euler: tuple = (0.0, 0.0, 0.0)
    rate: tuple | None = None

    def __post_init__(self):
        object.__setattr__(self, "position", tuple(float(v) for v in np.asarray(self.position, dtype=float).reshape(3)))
        object.__setattr__(self, "euler", tuple(float(v) for v in np.asarray(self.euler, dtype=float).reshape(3)))
        if self.rate is not None:
            object.__setattr__(self, "rate", tuple(float(v) for v in np.asarray(self.rate, dtype=float).reshape(6)))
        object.__setattr__(self, "_x_ed", np.array(self.position + self.euler))
        self._x_ed.setflags(write=False)

    @property
    def x_ed(self) -> np.ndarray:
        """``[p_ed; phi_ed]``, shape (6,) (read-only)."""
        return self._x_ed


@dataclass
class ControllerState:
    """The controller's memory; everything it needs to continue a run.

    Attributes
    ----------
    gamma_r : numpy.ndarray, shape (4 + n,)
        CLIK references ``[p_b*; psi*; q*]`` for the next period.
    int_xy : numpy.ndarray, shape (2,)
        Integral of the heading-frame x-y error, m s.
    int_z : float
        Integral of the z error, m s.
    int_yaw : float
        Integral of the yaw error, rad s.
    steps : int
        Control periods done since the last reset.
    """

    gamma_r: np.ndarray
    int_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    int_z: float = 0.0
    int_yaw: float = 0.0
    steps: int = 0

    def copy(self) -> "ControllerState":
        """An independent copy."""
        return ControllerState(self.gamma_r.copy(), self.int_xy.copy(), self.int_z, self.int_yaw, self.steps)


@dataclass
class ControlOutput:
    """What one control period computed.

    Attributes
    ----------
    commands : numpy.ndarray, shape (4 + n,)
        ``[thrust, tau_x, tau_y, tau_z, tau_1..tau_n]`` to hold over the period.
    gamma_r : numpy.ndarray, shape (4 + n,)
        References used by this period (value at its start).
    demand : tuple of 2 floats
        ``(theta*, phi*)`` of eq. (13), rad.
    base_accel : numpy.ndarray, shape (3,)
        The solved base acceleration of the ``kdd`` terms, m/s^2 (world).
    ddchi : numpy.ndarray, shape (6 + n,)
        Forward dynamics at the current state under ``commands``.
    dls_active : bool
        CLIK used damped least squares.
    sigma_min : float
        Smallest singular value of ``J_gamma`` at ``(sigma_b, gamma_r)``.
    saturated : bool
        A limit clipped something this period.
    saturation : tuple of str
        Names of what was clipped (``"tilt_pitch"``, ``"thrust"``, ``"tau_x"``, ``"tau_1"``, ``"q*_1"``, ...).
    status : int
        :data:`STATUS` code: 0 (``ok``), or 1 (``bad_measurement``) / 2 (``bad_target``): the input was
        refused (:func:`input_status`), or 3 (``no_thrust_direction``): the geometric attitude law had no
        thrust axis or heading; the outputs are then the safe command and the state did not change.
    """

    commands: np.ndarray
    gamma_r: np.ndarray
    demand: tuple
    base_accel: np.ndarray
    ddchi: np.ndarray
    dls_active: bool
    sigma_min: float
    saturated: bool
    saturation: tuple
    status: int = 0

    @property
    def thrust(self) -> float:
        """N."""
        return float(self.commands[0])

    @property
    def body_moment(self) -> np.ndarray:
        """``[tau_x, tau_y, tau_z]``, N m, body frame."""
        return self.commands[1:4]

    @property
    def joint_torque(self) -> np.ndarray:
        """``tau``, shape (n,)."""
        return self.commands[4:]


_I3 = np.eye(3)


def _solve3(M, r) -> np.ndarray:
    """Solve the 3x3 system ``M a = r`` (Cramer's rule; falls back to LAPACK when ill-conditioned)."""
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    r0, r1, r2 = float(r[0]), float(r[1]), float(r[2])
    A0, A1, A2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A0 + b * A1 + c * A2
    scale = abs(a) + abs(b) + abs(c) + abs(d) + abs(e) + abs(f) + abs(g) + abs(h) + abs(i)
    if not abs(det) > CRAMER_DET_THRESHOLD * scale**3:
        return np.linalg.solve(M, np.array([r0, r1, r2]))
    x0 = (r0 * A0 + r1 * (c * h - b * i) + r2 * (b * f - c * e)) / det
    x1 = (r0 * A1 + r1 * (a * i - c * g) + r2 * (c * d - a * f)) / det
    x2 = (r0 * A2 + r1 * (b * g - a * h) + r2 * (a * e - b * d)) / det
    return np.array([x0, x1, x2])


class LawTerms(NamedTuple):
    """The laws of eq. (11)-(15) at zero base acceleration, and the slope of the demands in it.

    Every command that depends on the base acceleration ``a`` (world, m/s^2)
    is affine in it through the ``kdd`` terms; the caller solves the algebraic
    loop for ``a`` (exactly, :meth:`HierarchicalController.step`, or
    symbolically, :mod:`amv_codegen.analysis.stability`).

    Attributes
    ----------
    thrust : float
        ``T`` of eq. (14) at ``a = 0``, N (slope in ``a``: ``thrust_slope``).
    tau_x, tau_y : float
        Eq. (11) at zero demand, N m; the full moment adds ``kp_rp * (phi*, theta*)``.
    tau_z : float
        ``-U_yaw`` of eq. (12), N m (independent of ``a``).
    theta_d, phi_d : float
        Demands ``(theta*, phi*)`` of eq. (13) at ``a = 0``, rad.
    demand_slope : list of 2 lists of 3
        ``d(theta*, phi*)/da``, rad / (m/s^2).
    thrust_slope : list of 3
        ``dT/da``, N / (m/s^2).
    tau_joint : numpy.ndarray or list, shape (n,)
        Eq. (15), N m (N prismatic), gravity compensation included when given.
    """

    thrust: object
    tau_x: object
    tau_y: object
    tau_z: object
    theta_d: object
    phi_d: object
    demand_slope: list
    thrust_slope: list
    tau_joint: object


def input_status(chi, dchi, target: Target, *, any_tilt: bool = False) -> int:
    """The status a period gives this input before it touches the state: 0, or the code of what is refused.

    ``any_tilt`` (``[controller] attitude = "geometric"``, whose law is defined at every attitude) drops
    the tilt bound of the measurement.

    The measurement (``bad_measurement``): every ``|chi_i| <= MAX_MEASURED_COORDINATE``, every
    ``|dchi_i| <= MAX_MEASURED_RATE`` and ``cos(theta) cos(phi) > MIN_MEASURED_COS_TILT``; then the target
    (``bad_target``): every ``|x_ed_i| <= MAX_MEASURED_COORDINATE``, ``|pitch_ed| < MAX_TARGET_PITCH`` and, with a
    rate, every ``|dx_ed_i| <= MAX_MEASURED_RATE`` (:mod:`amv_codegen.contract.constants`).  NaN and inf fail
    every bound.  The same tests as the C's ``input_status``.
    """
    cl = np.asarray(chi, dtype=float).tolist()
    dl = np.asarray(dchi, dtype=float).tolist()
    ok = (all(abs(v) <= MAX_MEASURED_COORDINATE for v in cl) and all(abs(v) <= MAX_MEASURED_RATE for v in dl)
          and (any_tilt or math.cos(cl[4]) * math.cos(cl[5]) > MIN_MEASURED_COS_TILT))  # cos only of finite angles
    if not ok:
        return STATUS["bad_measurement"]
    x = target.x_ed.tolist()
    ok = all(abs(v) <= MAX_MEASURED_COORDINATE for v in x) and abs(x[4]) < MAX_TARGET_PITCH
    if target.rate is not None:
        ok = ok and all(abs(v) <= MAX_MEASURED_RATE for v in target.rate)
    return STATUS["ok"] if ok else STATUS["bad_target"]


def tracking_errors(chi, gamma_r):
    """The errors the position and yaw loops integrate: ``(e_h (2), e_z, e_yaw)``.

    ``e_h`` is the x-y error ``p* - p`` in the heading frame (m), ``e_z = z* - z``
    (m), ``e_yaw = psi* - psi`` wrapped to (-pi, pi] (rad).  ``chi`` and
    ``gamma_r`` are sequences of floats or CasADi columns (:mod:`.ops`).
    """
    psi = chi[3]
    e_h = to_heading_frame(psi, (gamma_r[0] - chi[0], gamma_r[1] - chi[1]))
    return e_h, gamma_r[2] - chi[2], wrap_to_pi(gamma_r[3] - psi)


def law_terms(chi, dchi, gamma_r, errors, integrals, *, gains, joint, m_total, g, gravity_torque=None,
              reference_rate=None, options=None) -> LawTerms:
    """Eq. (11)-(15) of one period, written once for the controller and the stability analysis.

    Parameters
    ----------
    chi, dchi : sequence, shape (6 + n,)
        Measured state (floats, or CasADi symbols).
    gamma_r : sequence, shape (4 + n,)
        CLIK references of this period.
    errors : tuple
        :func:`tracking_errors` of ``chi, gamma_r``.
    integrals : tuple
        ``(int_xy (2), int_z, int_yaw)`` already including this period (m s, m s, rad s).
    gains : Gains or a namespace of the same shape
        Only ``roll_pitch``, ``yaw``, ``xy``, ``z`` are read.
    joint : tuple of 3 sequences, each shape (n,)
        Per-joint ``(kp, kp1, kd)`` of eq. (15).
    m_total : float
        kg, thrust feed-forward.
    g : float
        Gravity, m/s^2.
    gravity_torque : sequence, shape (n,), optional
        Arm rows of ``g(chi)`` added to eq. (15) (gravity compensation).
    reference_rate : sequence, shape (4 + n,), optional
        ``d(gamma_r)/dt`` of the period (``[controller] reference_rates``, beyond the paper): the
        derivative terms of the x-y, z, yaw and joint loops then act on ``d(gamma)/dt - d(gamma_r)/dt``
        (the roll/pitch PD (11) keeps the measured rates: its reference is the demand).
    options : ControllerOptions, optional
        The ``[controller]`` options, for a law variant that reads one here (both callers, the
        controller and the stability analysis, pass theirs, so a variant needs no new argument).

    Returns
    -------
    LawTerms
    """
    if reference_rate is not None:
        r, nj = reference_rate, len(joint[0])  # len() of the per-joint gains: gamma_r may be a CasADi column
        dchi = [dchi[0] - r[0], dchi[1] - r[1], dchi[2] - r[2], dchi[3] - r[3], dchi[4], dchi[5]] \
            + [dchi[6 + i] - r[4 + i] for i in range(nj)]
    e_h, ez, e_yaw = errors
    ixy, iz, iyaw = integrals
    psi, theta, roll = chi[3], chi[4], chi[5]
    v_h = to_heading_frame(psi, dchi)
    xy = gains.xy
    th0, ph0 = xy_pid(e_h, ixy, velocity_h=v_h, accel_h=(0.0, 0.0), kp=xy.kp, ki=xy.ki, kd=xy.kd, kdd=xy.kdd)
    S_dem = xy_accel_sensitivity(psi, kp=xy.kp, kdd=xy.kdd)  # (2, 3): d(theta*, phi*)/da
    zg = gains.z
    T0 = z_pid(ez, iz, velocity=dchi[2], accel=0.0, kp=zg.kp, ki=zg.ki, kd=zg.kd, kdd=zg.kdd, m_total=m_total, g=g)
    yg = gains.yaw
    u_yaw = yaw_pid(e_yaw, iyaw, body_rate=body_yaw_rate(chi[3:6], dchi[3:6]), kp=yg.kp, ki=yg.ki, kd=yg.kd)
    rp = gains.roll_pitch
    # roll/pitch PD (11) evaluated at zero demand; affine in the demand with slope kp
    tx0 = roll_pitch_pd(0.0, roll, rate=dchi[5], kp=rp.kp, kd=rp.kd)
    ty0 = roll_pitch_pd(0.0, theta, rate=dchi[4], kp=rp.kp, kd=rp.kd)
    kp, kp1, kd = joint
    tau_q = joint_pd(gamma_r[4:], chi[6:], dq=dchi[6:], kp=kp, kp1=kp1, kd=kd, gravity=gravity_torque)
    return LawTerms(T0, tx0, ty0, yaw_moment(u_yaw), th0, ph0, S_dem, z_accel_sensitivity(kp=zg.kp, kdd=zg.kdd), tau_q)


class HierarchicalController:
    """Figure 3: CLIK -> position/attitude loops -> thrust and moments; joint PD for the arm.

    Parameters
    ----------
    model : Model
        Runtime model (``amv_codegen.load_model()``).
    gains : Gains, optional
        The paper's gains when omitted.
    dt : float
        Control period, s (keyword).
    limits : Limits, optional
        The model's default limits when omitted (:func:`~amv_codegen.spec.limits.default_limits` of
        its base + arm mass and gravity); ``Limits()`` turns every limit off.
    options : ControllerOptions, optional
        Defaults when omitted (no gravity compensation).

    Raises
    ------
    ValueError
        Per-joint gains or limits whose length does not match the model.
    """

    def __init__(self, model, gains: Gains | None = None, *, dt: float, limits: Limits | None = None,
                 options: ControllerOptions | None = None):
        self.model = model
        self.gains = gains if gains is not None else Gains()
        self.limits = limits if limits is not None else default_limits(model.spec.total_mass, model.spec.gravity)
        self.options = options if options is not None else ControllerOptions()
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.dt = float(dt)
        n = int(model.n_joints)
        self.n = n
        self.nq = 6 + n
        gains = self.gains
        self._jkp = per_joint(gains.joint.kp, n, "gains.joint.kp")
        self._jkp1 = per_joint(gains.joint.kp1, n, "gains.joint.kp1")
        self._jkd = per_joint(gains.joint.kd, n, "gains.joint.kd")
        self._clik_k = np.asarray(gains.clik.k, dtype=float)
        self._task_rows = task_rows(self.options.task)  # None: all six, eq. (10) as the paper's
        self._m_total = float(model.total_mass)
        self._g = float(model.gravity_accel)  # gravity, m/s^2
        self._zsens = z_accel_sensitivity(kp=gains.z.kp, kdd=gains.z.kdd)
        self._prepare_limits()
        self._geometric = self.options.attitude == "geometric"
        if self._geometric:
            self._k_R, self._k_Omega = geometric_gains(gains, self._g)
            ixx, iyy, izz, ixy, ixz, iyz = (float(v) for v in model.spec.base.inertia)
            self._J = [ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz]  # [base] inertia about its CoM, in B
        self.state: ControllerState | None = None

    # ------------------------------------------------------------------ limits
    def _prepare_limits(self) -> None:
        lim, n = self.limits, self.n
        self._has_limits = lim.any
        actuator = self.model.actuator
        self._cmd_lo, self._cmd_hi = actuator.command_bounds(lim, n)
        self._tilt = lim.tilt
        self._qlim = lim.joint_position_bounds(n)
        self._cmd_names = actuator.command_names(n)

    def _clip_q_ref(self, gamma_r: np.ndarray) -> list:
        if self._qlim is None:
            return []
        q = gamma_r[4:]
        clipped = np.clip(q, self._qlim[0], self._qlim[1])
        names = [f"q*_{i + 1}" for i in np.nonzero(clipped != q)[0]]
        gamma_r[4:] = clipped
        return names

    # ------------------------------------------------------------------ state
    def reset(self, chi0) -> ControllerState:
        """Start a run at ``chi0``: ``gamma_r = gamma(chi0)`` (CLIK initial condition), integrals zero.

        Parameters
        ----------
        chi0 : array_like, shape (6 + n,)

        Returns
        -------
        ControllerState
            The new state (also ``self.state``).
        """
        chi0 = np.asarray(chi0, dtype=float)
        if chi0.shape != (self.nq,):
            raise ValueError(f"chi0 must have shape ({self.nq},), got {chi0.shape}")
        gamma_r = gamma_from_chi(chi0)
        self._clip_q_ref(gamma_r)
        self.state = ControllerState(gamma_r=gamma_r)
        return self.state

    # ------------------------------------------------------------------ one period
    def step(self, chi, dchi, *, target: Target) -> ControlOutput:
        """One control period at the measured state; advances the state.

        Parameters
        ----------
        chi : array_like, shape (6 + n,)
            Measured generalized coordinates.
        dchi : array_like, shape (6 + n,)
            Their rates.
        target : Target
            Desired EE pose (keyword).

        Returns
        -------
        ControlOutput
            With ``status`` 0; or, for an input :func:`input_status` refuses, the safe command
            (:meth:`safe_output`) with its status, and the state unchanged (not even started by the
            automatic reset of a first step).
        """
        chi = np.asarray(chi, dtype=float)
        dchi = np.asarray(dchi, dtype=float)
        status = input_status(chi, dchi, target, any_tilt=self._geometric)
        if status:
            if self.state is None:  # what the reset would give, without starting the run
                gamma_r = gamma_from_chi(chi)
                self._clip_q_ref(gamma_r)
            else:
                gamma_r = self.state.gamma_r
            return self.safe_output(gamma_r, status)
        if self.state is None:
            self.reset(chi)
        st = self.state
        model, gains, dt, n = self.model, self.gains, self.dt, self.n
        cl, dl = chi.tolist(), dchi.tolist()

        gamma_r = st.gamma_r.copy()  # references of this period (start value)
        gl = gamma_r.tolist()
        before = st.copy() if self._geometric else None  # a refusal of the geometric law keeps the state

        # --- errors, heading frame, integrals (updated first, used this period)
        e_h, ez, e_yaw = tracking_errors(cl, gl)
        ixy = st.int_xy
        ixy[0] += e_h[0] * dt
        ixy[1] += e_h[1] * dt
        st.int_z += ez * dt
        st.int_yaw += e_yaw * dt

        # --- CLIK (10) of this period (its rate integrates gamma_r for the next one, below)
        ck = clik_rate(model, gamma_r, sigma_b=chi[4:6], dsigma_b=dchi[4:6], x_ed=target.x_ed, dx_ed=target.rate,
                       k=self._clik_k, threshold=self.options.dls_threshold, damping=self.options.dls_damping,
                       rows=self._task_rows)

        grav = model.gravity(chi)[6:] if (self.options.gravity_compensation and n) else None
        if self._geometric:
            return self._step_geometric(chi, dchi, gamma_r, (e_h, ez), ck, grav, before)

        # --- the laws at zero base acceleration and their slopes in it
        t = law_terms(cl, dl, gl, (e_h, ez, e_yaw), (ixy.tolist(), st.int_z, st.int_yaw), gains=gains,
                      joint=(self._jkp, self._jkp1, self._jkd), m_total=self._m_total, g=self._g,
                      gravity_torque=grav,
                      reference_rate=ck.dgamma_r.tolist() if self.options.reference_rates else None,
                      options=self.options)
        T0, tx0, ty0, th0, ph0, S_dem = t.thrust, t.tau_x, t.tau_y, t.theta_d, t.phi_d, t.demand_slope
        tau_q = t.tau_joint
        self._zsens = t.thrust_slope  # the law's slope of this period (a law variant may scale it)

        # --- dynamics at the current state
        A = model.mass_matrix(chi)
        G = model.input_matrix(chi)
        b = model.bias(chi, dchi)

        c_const = [0.0, 0.0, 0.0, t.tau_z] + tau_q.tolist()
        saturation: list = []
        if not self._has_limits:
            c0, D = self._affine(c_const, T0, tx0, ty0, th0, ph0, S_dem, {}, {})
            a, ddchi = self._solve_loop(A, G, b, c0, D)
            commands = c0 + D @ a
            al = a.tolist()
            demand = (th0 + S_dem[0][0] * al[0] + S_dem[0][1] * al[1], ph0 + S_dem[1][0] * al[0] + S_dem[1][1] * al[1])
        else:
            commands, a, ddchi, demand, saturation = self._solve_with_limits(
                A, G, b, c_const, T0, tx0, ty0, th0, ph0, S_dem
            )

        # --- CLIK (10): forward Euler, for the next period
        new_gamma = gamma_r + dt * ck.dgamma_r
        if self._qlim is not None:
            saturation += self._clip_q_ref(new_gamma)
        st.gamma_r = new_gamma
        st.steps += 1
        return ControlOutput(
            commands=commands,
            gamma_r=gamma_r,
            demand=(float(demand[0]), float(demand[1])),
            base_accel=a,
            ddchi=ddchi,
            dls_active=bool(ck.dls_active),
            sigma_min=float(ck.sigma_min),
            saturated=bool(saturation),
            saturation=tuple(saturation),
        )

    def _step_geometric(self, chi, dchi, gamma_r, errors, ck, grav, before) -> ControlOutput:
        """The rest of a period with ``attitude = "geometric"`` (docs/geometric.md).

        The position loops (13)-(14) as the desired force ``F_d`` (:func:`~amv_codegen.laws.attitude.desired_force`),
        Lee et al.'s ``R_d``, thrust and moment, the joint PD (15); no algebraic loop (the acceleration
        terms are closed inside ``F_d``), so ``ddchi`` is the model's response to the commands.
        """
        st, dt, n = self.state, self.dt, self.n
        cl, dl, gl = chi.tolist(), dchi.tolist(), gamma_r.tolist()
        e_h, ez = errors
        dv = dl
        if self.options.reference_rates:  # the derivative terms on the rate error, as law_terms
            r = ck.dgamma_r.tolist()
            dv = [dl[0] - r[0], dl[1] - r[1], dl[2] - r[2], dl[3] - r[3], dl[4], dl[5]] + \
                 [dl[6 + i] - r[4 + i] for i in range(n)]
        g = self.gains
        f_d = desired_force(cl[3], e_h, st.int_xy.tolist(), to_heading_frame(cl[3], dv), ez, st.int_z, dv[2],
                            xy=g.xy, z=g.z, m_total=self._m_total, g=self._g)
        R_d, tilt_clipped = desired_attitude(f_d, gl[3], tilt=self._tilt)
        if R_d is None:  # no thrust axis or no heading: fail safe, the state as it was
            self.state = before
            return self.safe_output(gamma_r, STATUS["no_thrust_direction"])
        euler = cl[3:6]
        R_b = zyx_rotation(euler)
        omega = body_rate(euler, dl[3:6])
        thrust = geometric_thrust(f_d, R_b, R_d, tilt_clipped=tilt_clipped)
        moment = geometric_moment(R_b, R_d, omega, k_R=self._k_R, k_Omega=self._k_Omega, inertia=self._J)
        tau_q = joint_pd(gl[4:], cl[6:], dq=dv[6:], kp=self._jkp, kp1=self._jkp1, kd=self._jkd, gravity=grav)
        commands = np.array([thrust, *moment, *np.asarray(tau_q, dtype=float).tolist()])
        saturation = ["tilt_pitch", "tilt_roll"] if tilt_clipped else []
        if self._has_limits:
            for i in range(len(commands)):
                v = saturate(float(commands[i]), float(self._cmd_lo[i]), float(self._cmd_hi[i]))
                if v != commands[i]:
                    saturation.append(self._cmd_names[i])
                    commands[i] = v
        ddchi = self.model.fd_commands(chi, dchi, commands)
        new_gamma = gamma_r + dt * ck.dgamma_r
        if self._qlim is not None:
            saturation += self._clip_q_ref(new_gamma)
        st.gamma_r = new_gamma
        st.steps += 1
        demand = (math.asin(max(-1.0, min(1.0, -R_d[6]))), math.atan2(R_d[7], R_d[8]))  # ZYX pitch, roll of R_d
        return ControlOutput(commands=commands, gamma_r=gamma_r, demand=demand, base_accel=ddchi[:3].copy(),
                             ddchi=ddchi, dls_active=bool(ck.dls_active), sigma_min=float(ck.sigma_min),
                             saturated=bool(saturation), saturation=tuple(saturation))

    def safe_output(self, gamma_r, status: int) -> ControlOutput:
        """The safe command of a refused input (the C's ``safe_command``).

        ``commands = [m_total g, 0, ..., 0]`` (hover thrust, zero body moments and joint torques; with
        limits on each clipped to its bounds), ``gamma_r`` (a copy), zero demand, base acceleration and
        ``ddchi``, ``dls_active`` False, ``sigma_min`` 0, nothing saturated, ``status``.
        """
        c = np.zeros(len(self._cmd_lo))
        c[0] = self._m_total * self._g
        if self._has_limits:
            c = np.array([saturate(float(v), float(lo), float(hi)) for v, lo, hi in zip(c, self._cmd_lo, self._cmd_hi)])
        return ControlOutput(commands=c, gamma_r=np.array(gamma_r, dtype=float), demand=(0.0, 0.0),
                             base_accel=np.zeros(3), ddchi=np.zeros(self.nq), dls_active=False, sigma_min=0.0,
                             saturated=False, saturation=(), status=int(status))

    # ------------------------------------------------------------------ loop solve
    def _affine(self, c_const, T0, tx0, ty0, th0, ph0, S_dem, fixed_dem, fixed_cmd):
        """Commands ``c0 + D a`` given fixed (clipped) demands and commands.

        ``c_const`` (list, 4 + n) carries the acceleration-independent commands
        (``tau_z``, ``tau``); ``S_dem`` (2 x 3 nested lists) the slopes of the
        demands.  Returns ``c0`` (4 + n,) and ``D`` (4 + n, 3) arrays.
        """
        kp_rp = self.gains.roll_pitch.kp
        c0 = list(c_const)
        zero = [0.0, 0.0, 0.0]
        rows = [list(self._zsens), zero, zero]
        c0[0] = T0
        # pitch demand -> tau_y, roll demand -> tau_x (eq. 11 is affine in the demand, slope kp)
        if 0 in fixed_dem:
            c0[2] = ty0 + kp_rp * fixed_dem[0]
        else:
            c0[2] = ty0 + kp_rp * th0
            rows[2] = [kp_rp * v for v in S_dem[0]]
        if 1 in fixed_dem:
            c0[1] = tx0 + kp_rp * fixed_dem[1]
        else:
            c0[1] = tx0 + kp_rp * ph0
            rows[1] = [kp_rp * v for v in S_dem[1]]
        for i, v in fixed_cmd.items():
            c0[i] = v
            rows[i] = zero
        D = np.zeros((len(c0), 3))
        D[:3] = rows
        return np.array(c0), D

    @staticmethod
    def _solve_loop(A, G, b, c0, D):
        """Exact ``kdd`` loop: returns ``(a (3,), ddchi (nq,))``.

        ``X = A^-1 [G c0 - b, G D]``; ``a`` solves ``(I - X[:3, 1:]) a = X[:3, 0]``.
        """
        rhs = np.empty((A.shape[0], 4))
        rhs[:, 0] = G @ c0 - b
        rhs[:, 1:] = G @ D
        X = np.linalg.solve(A, rhs)
        a = _solve3(-X[:3, 1:] + _I3, X[:3, 0])
        ddchi = X[:, 0] + X[:, 1:] @ a
        return a, ddchi

    def _solve_with_limits(self, A, G, b, c_const, T0, tx0, ty0, th0, ph0, S_dem):
        lo, hi, tilt = self._cmd_lo, self._cmd_hi, self._tilt
        kp_rp = self.gains.roll_pitch.kp
        c_const = list(c_const)
        names = []
        # commands that do not depend on the acceleration: clip once
        for i in range(3, len(c_const)):
            v = saturate(c_const[i], lo[i], hi[i])
            if v != c_const[i]:
                names.append(self._cmd_names[i])
                c_const[i] = v
        fixed_dem: dict = {}
        fixed_cmd: dict = {}
        for _ in range(MAX_ACTIVE_SET_ITERATIONS):
            c0, D = self._affine(c_const, T0, tx0, ty0, th0, ph0, S_dem, fixed_dem, fixed_cmd)
            a, ddchi = self._solve_loop(A, G, b, c0, D)
            # unclipped demands at this acceleration, then clip
            dem = [th0 + float(np.dot(S_dem[0], a)), ph0 + float(np.dot(S_dem[1], a))]
            new_dem = {}
            if tilt is not None:
                for j in (0, 1):
                    if abs(dem[j]) > tilt:
                        new_dem[j] = math.copysign(tilt, dem[j])
            dem_c = [new_dem.get(0, dem[0]), new_dem.get(1, dem[1])]
            unclipped = [T0 + float(np.dot(self._zsens, a)), tx0 + kp_rp * dem_c[1], ty0 + kp_rp * dem_c[0]]
            new_cmd = {}
            for i in range(3):
                if unclipped[i] < lo[i]:
                    new_cmd[i] = lo[i]
                elif unclipped[i] > hi[i]:
                    new_cmd[i] = hi[i]
            if new_dem == fixed_dem and new_cmd == fixed_cmd:
                break
            fixed_dem, fixed_cmd = new_dem, new_cmd
        else:  # no consistent active set: apply the clipped commands, recompute the acceleration
            c0, D = self._affine(c_const, T0, tx0, ty0, th0, ph0, S_dem, fixed_dem, fixed_cmd)
            a, ddchi = self._solve_loop(A, G, b, c0, D)
        commands = c0 + D @ a
        clipped = np.clip(commands[:3], lo[:3], hi[:3])
        if np.any(clipped != commands[:3]):  # only without a consistent active set
            commands[:3] = clipped
            ddchi = np.linalg.solve(A, G @ commands - b)
            a = ddchi[:3].copy()
        demand = (fixed_dem.get(0, th0 + float(np.dot(S_dem[0], a))), fixed_dem.get(1, ph0 + float(np.dot(S_dem[1], a))))
        names = [("tilt_pitch", "tilt_roll")[j] for j in sorted(fixed_dem)] + \
                [self._cmd_names[i] for i in sorted(fixed_cmd)] + names
        return commands, a, ddchi, demand, names
