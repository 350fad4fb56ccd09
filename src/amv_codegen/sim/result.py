"""What a closed-loop run returns (:class:`Result`), for both backends, and the checks on its state.

:func:`make_result` builds a :class:`Result` from either loop's logs;
:func:`check_state` is the divergence test the Python loop applies after
every control period (the C rollout applies the same bounds, from
:mod:`amv_codegen.contract.constants`); :func:`settling_time` is the one
definition of "time to a threshold" used by results, tuning and the CLI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.contract.constants import MAX_ABS_COORDINATE, MAX_ABS_RATE
from amv_codegen.laws.rotations import wrap_angle
from amv_codegen.spec.config import ControllerOptions, Gains, Limits, Scenario, SimConfig

__all__ = ["Result", "make_result", "ee_errors", "MEASURED_FROM", "settling_time", "check_state", "check_freeflyer_state", "state_names", "CONVERGENCE_POSITION_TOL",
           "CONVERGENCE_ATTITUDE_TOL", "CONVERGENCE_WINDOW"]

#: The task is "converged" when, over the last :data:`CONVERGENCE_WINDOW` of the run, the EE position
#: error stays within this norm (m) ...
CONVERGENCE_POSITION_TOL = 0.01
#: ... and every EE attitude error angle (yaw, pitch, roll) within this (rad, 1 deg).  The paper's run
#: ends at 0.8 mm / 2.9 mrad (the arm's sag without gravity compensation), well inside both.
CONVERGENCE_ATTITUDE_TOL = math.radians(1.0)
#: Fraction of the run (at least its last row) over which the tolerances must hold.
CONVERGENCE_WINDOW = 0.1


def state_names(n_joints: int) -> list[str]:
    """Names of the entries of ``chi``: ``x, y, z, psi, theta, phi, q1..qn``."""
    return ["x", "y", "z", "psi", "theta", "phi"] + [f"q{i + 1}" for i in range(n_joints)]


@dataclass
class Result:
    """A simulation log, one row per control period, and its context.

    Attributes
    ----------
    t : numpy.ndarray, shape (N,)
        s.
    chi, dchi : numpy.ndarray, shape (N, 6 + n)
        State at ``t`` (m, rad; m/s, rad/s).
    gamma_r : numpy.ndarray, shape (N, 4 + n)
        CLIK references used in the period starting at ``t``.
    thrust : numpy.ndarray, shape (N,)
        N, along +z_B.
    body_moment : numpy.ndarray, shape (N, 3)
        ``[tau_x, tau_y, tau_z]``, N m, body frame.
    joint_torque : numpy.ndarray, shape (N, n)
        N m.
    ee_pos : numpy.ndarray, shape (N, 3)
        ``p_e``, m, world.
    ee_euler : numpy.ndarray, shape (N, 3)
        ``phi_e`` (ZYX yaw, pitch, roll), rad.
    ee_pos_err : numpy.ndarray, shape (N, 3)
        ``p_ed - p_e``, m (against the reference of each period when the run tracks a trajectory).
    ee_euler_err : numpy.ndarray, shape (N, 3)
        ``phi_ed - phi_e`` wrapped to (-pi, pi], rad.
    ee_pos_ref, ee_euler_ref : numpy.ndarray, shape (N, 3)
        (Properties.) ``p_ed`` (m, world) and ``phi_ed`` (rad) of each row: ``reference`` with a
        trajectory, else ``target`` repeated; the errors are :func:`ee_errors` of these.
    dls_active : numpy.ndarray of bool, shape (N,)
        CLIK used damped least squares.
    saturated : numpy.ndarray of bool, shape (N,)
        A limit clipped a command or reference.
    integrals : numpy.ndarray, shape (N, 4)
        Controller integrals ``[int_x, int_y, int_z, int_yaw]`` (m s, m s, m s,
        rad s; x-y in the heading frame) after each period's update, i.e. the
        values that period's law used.
    chi_measured, dchi_measured : numpy.ndarray, shape (N, 6 + n)
        What the controller measured in the period (m, rad; m/s, rad/s): ``chi``,
        ``dchi`` unless ``[sensing]`` delays, adds noise or quantises (docs/conditions.md).
    status : str
        ``"ok"`` or ``"diverged"``.
    divergence : str or None
        When and which state, for a diverged run.
    wall_time : float
        s, the simulation loop and the log (model loading excluded).
    scenario : Scenario
    gains : Gains
    limits : Limits
    options : ControllerOptions
    target : numpy.ndarray, shape (6,)
        ``x_ed = [p_ed; phi_ed]``.
    model_name : str
    joint_types : tuple of str
        ``"revolute"`` or ``"prismatic"`` per arm joint (the model's); a joint's
        ``chi``/``dchi`` entries and peak are in rad (rad/s) or m (m/s), its
        torque in N m or N.  Empty when unknown (every joint taken as revolute).
    final_state : ControllerState or None
        Controller state after the last logged period.
    reference : numpy.ndarray, shape (N, 6), or None
        With a trajectory: ``x_ed`` of each period (m, rad), the pose the errors are taken against;
        ``None`` for a set point (``target``).
    reference_rate : numpy.ndarray, shape (N, 6), or None
        Its ``dx_ed`` (m/s, rad/s), as fed to eq. (10).
    trajectory : Trajectory or None
        The reference's specification (:mod:`amv_codegen.spec.trajectory`).
    events : tuple of PayloadEvent
        The payload events applied during the run (:mod:`amv_codegen.spec.events`).
    actuation : str
        ``"ideal"`` (the paper's wrench drives the plant) or ``"rotors"``.
    rotor_thrust, rotor_thrust_cmd : numpy.ndarray, shape (N, nr), or None
        Achieved (lagged) rotor thrusts at ``t`` and the period's allocated commands, N
        (:data:`~amv_codegen.contract.layouts.ROTOR_LOG_FIELDS`); None with ideal actuation.
    rotor_saturation : numpy.ndarray of int, shape (N,), or None
        Bit i: rotor i's unconstrained allocation lay outside its limits.
    achieved_wrench : numpy.ndarray, shape (N, 6), or None
        ``W f`` of the achieved thrusts (N, N m, body frame, about B's origin).
    rotor_speed : numpy.ndarray, shape (N, nr), or None
        rad/s, when the rotors give ``thrust_coefficient``.
    rotor_limits : tuple of two numpy.ndarray (nr,), or None
        ``(thrust_min, thrust_max)`` of the rotors flown, N.
    coordinates : str
        The base coordinates the plant integrated: ``"zyx"`` (``chi``, ``dchi``) or ``"freeflyer"``.
    q, v : numpy.ndarray, shape (N, 7 + n) and (N, 6 + n), or None
        With ``"freeflyer"``: the plant's state at ``t`` (``[p_b; [qx, qy, qz, qw]; joints]``,
        ``[v^B; omega^B; dq]``); ``chi``/``dchi`` are its ZYX view.  None with ``"zyx"``.
    conditions : Conditions or None
        The run's wind, drag, sensing and faults (docs/conditions.md).
    """

    t: np.ndarray
    chi: np.ndarray
    dchi: np.ndarray
    gamma_r: np.ndarray
    thrust: np.ndarray
    body_moment: np.ndarray
    joint_torque: np.ndarray
    ee_pos: np.ndarray
    ee_euler: np.ndarray
    ee_pos_err: np.ndarray
    ee_euler_err: np.ndarray
    dls_active: np.ndarray
    saturated: np.ndarray
    integrals: np.ndarray
    chi_measured: np.ndarray
    dchi_measured: np.ndarray
    status: str = "ok"
    divergence: str | None = None
    wall_time: float = 0.0
    scenario: Scenario = field(default_factory=Scenario)
    gains: Gains = field(default_factory=Gains)
    limits: Limits = field(default_factory=Limits)
    options: ControllerOptions = field(default_factory=ControllerOptions)
    target: np.ndarray = field(default_factory=lambda: np.zeros(6))
    model_name: str = ""
    joint_types: tuple = ()
    final_state: object = None
    reference: np.ndarray | None = None
    reference_rate: np.ndarray | None = None
    trajectory: object = None
    events: tuple = ()
    actuation: str = "ideal"
    rotor_thrust: np.ndarray | None = None
    rotor_thrust_cmd: np.ndarray | None = None
    rotor_saturation: np.ndarray | None = None
    achieved_wrench: np.ndarray | None = None
    rotor_speed: np.ndarray | None = None
    rotor_limits: tuple | None = None
    conditions: object = None
    coordinates: str = "zyx"
    q: np.ndarray | None = None
    v: np.ndarray | None = None

    @property
    def rotor_saturated(self) -> np.ndarray | None:
        """Periods in which any rotor saturated, bool shape (N,); None with ideal actuation."""
        return None if self.rotor_saturation is None else self.rotor_saturation != 0

    @property
    def joint_units(self) -> tuple[str, ...]:
        """Unit of each arm joint's coordinate ``q_j``: ``"m"`` (prismatic) or ``"rad"`` (revolute), shape (n,)."""
        n = int(np.shape(self.chi)[1]) - 6 if np.ndim(self.chi) == 2 else 0
        types = tuple(self.joint_types) + ("revolute",) * max(0, n - len(self.joint_types))
        return tuple("m" if kind == "prismatic" else "rad" for kind in types[:max(n, 0)])

    @property
    def ee_pos_ref(self) -> np.ndarray:
        """``p_ed`` of each row, shape (N, 3), m (world): the trajectory's reference, or the target repeated."""
        return _reference_rows(self.reference, self.target, np.shape(self.t)[0], slice(0, 3))

    @property
    def ee_euler_ref(self) -> np.ndarray:
        """``phi_ed`` (ZYX yaw, pitch, roll) of each row, shape (N, 3), rad: the trajectory's, or the target's."""
        return _reference_rows(self.reference, self.target, np.shape(self.t)[0], slice(3, 6))

    @property
    def ee_pos_err_norm(self) -> np.ndarray:
        """``||p_ed - p_e||``, shape (N,), m."""
        return np.linalg.norm(self.ee_pos_err, axis=1)

    @property
    def tilt(self) -> np.ndarray:
        """Angle between body and world z axes, ``arccos(cos theta cos phi)``, shape (N,), rad."""
        return np.arccos(np.clip(np.cos(self.chi[:, 4]) * np.cos(self.chi[:, 5]), -1.0, 1.0))

    def settling_time(self, threshold: float) -> float | None:
        """Time after which ``||ee_pos_err||`` stays below ``threshold`` (m).

        Returns
        -------
        float or None
            ``t`` of the first row of the final run of rows below the
            threshold; ``None`` if the last row is not below it.
        """
        return settling_time(self.t, self.ee_pos_err_norm, threshold)

    def at(self, time_s: float) -> int:
        """Index of the row nearest to ``time_s``."""
        return int(np.argmin(np.abs(self.t - time_s)))

    def converged(self) -> bool:
        """The task outcome, apart from numerical health: the run is ``ok`` and the EE pose settled.

        True when ``status == "ok"`` and, over the last :data:`CONVERGENCE_WINDOW` of the
        rows, ``||ee_pos_err|| <= CONVERGENCE_POSITION_TOL`` and every
        ``|ee_euler_err| <= CONVERGENCE_ATTITUDE_TOL``.  A run that stays finite but
        misses its target (a wrong gain sign, a saturated actuator) is ``ok`` and not converged.
        """
        n = int(self.t.size)
        if self.status != "ok" or n == 0:
            return False
        tail = slice(n - max(1, int(math.ceil(CONVERGENCE_WINDOW * n))), n)
        pos = np.linalg.norm(self.ee_pos_err[tail], axis=1)
        att = np.abs(self.ee_euler_err[tail])
        return bool(np.all(pos <= CONVERGENCE_POSITION_TOL) and np.all(att <= CONVERGENCE_ATTITUDE_TOL))

    def summary(self) -> dict:
        """Key figures of the run (plain Python types).

        Returns
        -------
        dict
            ``status`` (numerical health: ``"ok"`` or ``"diverged"``), ``divergence``,
            ``converged`` (the task outcome, :meth:`converged`) with ``convergence_tolerance``
            (``position_m``, ``attitude_rad``, ``window`` fraction), ``model``, ``scenario``,
            ``duration_s`` (simulated), ``dt_s``, ``control_period_s``,
            ``integrator``, ``final_time_s``, ``target`` (6,),
            ``final_ee_pos_err_m`` (3,), ``final_ee_pos_err_norm_m``,
            ``final_ee_euler_err_rad`` (3, yaw/pitch/roll),
            ``time_below_1cm_s`` and ``time_below_1mm_s`` (None: never settles),
            ``peak_tilt_rad``, ``peak_abs_psi_rad``, ``peak_abs_q`` (n,) in ``joint_units``
            (``"rad"`` per revolute joint, ``"m"`` per prismatic one),
            ``dls_active_periods``, ``saturated_periods``,
            ``gravity_compensation``, ``conditions`` (None, or the run's wind, drag, sensing and
            faults as plain data), ``wall_time_s``,
            ``real_time_factor`` (simulated s per wall s), ``notes`` (list of str).

        Notes
        -----
        The numbers keep their full precision; the notes are text for people,
        rounded.  The note on gravity compensation is given only when it
        explains something: an arm without gravity compensation in a run
        that converged, whose final error is then partly the arm's sag.
        """
        n_rows = int(self.t.size)
        last = n_rows - 1
        sim_time = float(self.t[-1]) if n_rows else 0.0
        notes = []
        if self.status != "ok":
            notes.append(f"diverged: {self.divergence}")
        converged = self.converged()
        if converged and not self.options.gravity_compensation and self.joint_torque.shape[1] > 0:
            pe, ae = np.linalg.norm(self.ee_pos_err[last]), self.ee_euler_err[last]
            notes.append(
                f"part of the final EE error ({1e3 * pe:.2g} mm, pitch {1e3 * ae[1]:+.2g} mrad) is the arm's sag: "
                "the joint PD (15) has no gravity compensation, as in the paper "
                "(--gravity-compensation or [controller] gravity_compensation = true adds it)"
            )
        if self.status == "ok" and not converged:
            notes.append(f"the run is numerically ok but the task did not converge: the EE pose is not within "
                         f"{CONVERGENCE_POSITION_TOL * 100:g} cm and {math.degrees(CONVERGENCE_ATTITUDE_TOL):g} deg "
                         f"over the last {CONVERGENCE_WINDOW:.0%} of the run (check gain signs, limits, target)")
        if n_rows and bool(self.dls_active.any()):
            notes.append("CLIK switched to damped least squares near a singularity of J_gamma")
        if n_rows and bool(self.saturated.any()):
            notes.append("limits were active (saturated periods logged)")
        out = {
            "status": self.status,
            "divergence": self.divergence,
            "converged": converged,
            "convergence_tolerance": {"position_m": CONVERGENCE_POSITION_TOL, "attitude_rad": CONVERGENCE_ATTITUDE_TOL,
                                      "window": CONVERGENCE_WINDOW},
            "model": self.model_name,
            "scenario": self.scenario.name,
            "duration_s": float(self.scenario.duration),
            "dt_s": float(self.scenario.dt),
            "control_period_s": float(self.scenario.control_period),
            "integrator": self.scenario.integrator,
            "final_time_s": sim_time,
            "target": [float(v) for v in self.target],
            "final_ee_pos_err_m": self.ee_pos_err[last].tolist() if n_rows else None,
            "final_ee_pos_err_norm_m": float(np.linalg.norm(self.ee_pos_err[last])) if n_rows else None,
            "final_ee_euler_err_rad": self.ee_euler_err[last].tolist() if n_rows else None,
            "time_below_1cm_s": self.settling_time(0.01),
            "time_below_1mm_s": self.settling_time(0.001),
            "peak_tilt_rad": float(self.tilt.max()) if n_rows else None,
            "peak_abs_psi_rad": float(np.abs(self.chi[:, 3]).max()) if n_rows else None,
            "peak_abs_q": np.abs(self.chi[:, 6:]).max(axis=0).tolist() if n_rows else [],
            "joint_units": list(self.joint_units),
            "dls_active_periods": int(self.dls_active.sum()),
            "saturated_periods": int(self.saturated.sum()),
            "gravity_compensation": bool(self.options.gravity_compensation),
            "conditions": _conditions_summary(self.conditions),
            "wall_time_s": float(self.wall_time),
            "real_time_factor": (sim_time / self.wall_time) if self.wall_time > 0 else None,
            **self.tracking_metrics(),
            "notes": notes,
        }
        if self.rotor_thrust is not None:  # only runs flown on rotors: the ideal summary stays as it was
            out["actuation"] = self.actuation
            out["rotor_saturated_periods"] = int(self.rotor_saturated.sum())
            out["rotor_saturated_count"] = [int(((self.rotor_saturation >> i) & 1).sum())
                                            for i in range(self.rotor_thrust.shape[1])]
            out["rotor_thrust_range_n"] = ([float(self.rotor_thrust.min()), float(self.rotor_thrust.max())]
                                           if n_rows else None)
            if self.rotor_saturated.any():
                notes.append("rotor thrusts saturated (rotor_saturation logged per rotor)")
        return out

    def tracking_metrics(self) -> dict:
        """RMS and maximum EE tracking errors, over the run and per segment of the trajectory.

        Returns
        -------
        dict
            ``trajectory`` (its kind, or None for a set point), ``ee_pos_err_rms_m`` and
            ``ee_pos_err_max_m`` (of ``||ee_pos_err||``), ``ee_euler_err_rms_rad`` and
            ``ee_euler_err_max_rad`` (of the norm of the wrapped ZYX angle errors), over every row;
            ``tracking_segments``: the same four over the rows between consecutive breakpoints of the
            trajectory and the times of the payload events (``t_from``, ``t_to`` in s; the first from
            ``t[0]``, the last to ``t[-1]``; empty for a set point without events); ``events``: the
            payload events (``t``, ``payload_mass``, ``payload_com``, ``known``).  None where no row
            was logged.
        """
        pos = np.linalg.norm(self.ee_pos_err, axis=1)
        att = np.linalg.norm(self.ee_euler_err, axis=1)

        def stats(mask):
            if not mask.any():
                return {"ee_pos_err_rms_m": None, "ee_pos_err_max_m": None,
                        "ee_euler_err_rms_rad": None, "ee_euler_err_max_rad": None}
            p, a = pos[mask], att[mask]
            return {"ee_pos_err_rms_m": float(np.sqrt(np.mean(p * p))), "ee_pos_err_max_m": float(p.max()),
                    "ee_euler_err_rms_rad": float(np.sqrt(np.mean(a * a))), "ee_euler_err_max_rad": float(a.max())}

        out = {"trajectory": None if self.trajectory is None else self.trajectory.kind,
               **stats(np.ones(self.t.size, dtype=bool)), "tracking_segments": [],
               "events": [ev.as_dict() for ev in self.events]}
        if (self.trajectory is not None or self.events) and self.t.size:
            t0, t1 = float(self.t[0]), float(self.t[-1])
            marks = (() if self.trajectory is None else self.trajectory.breakpoints()) + tuple(ev.t for ev in self.events)
            cuts = sorted({float(b) for b in marks if t0 < b < t1})
            edges = [t0] + cuts + [t1]
            for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
                mask = (self.t >= a) & ((self.t < b) if i < len(edges) - 2 else (self.t <= b))
                out["tracking_segments"].append({"t_from": a, "t_to": b, **stats(mask)})
        return out


def _conditions_summary(cond) -> dict | None:
    """The run's conditions as plain data (None for the ideal loop)."""
    if cond is None or not cond.active:
        return None
    from dataclasses import asdict

    out = asdict(cond)
    out.pop("base_dir", None)
    for k, v in out["sensing"].pop("density", {}).items():  # as the [sensing] table writes them
        out["sensing"][f"{k}_density"] = v
    return out


#: Rows whose ZYX pitch has ``|cos theta|`` below this take the end-effector pose from ``q`` (free-flyer runs):
#: there the ZYX view's angles lose digits (``asin`` near 1), elsewhere the pose from ``chi`` is the same to 1e-15.
GIMBAL_COS = 1e-2


def freeflyer_ee_pose(model, chi: np.ndarray, q: np.ndarray, ee_pos: np.ndarray, ee_euler: np.ndarray) -> None:
    """Overwrite, in place, the end-effector pose of the rows near pitch +-90 deg with ``model.freeflyer.ee_pose(q)``.

    ``chi`` (N, 6 + n), ``q`` (N, 7 + n), ``ee_pos`` (N, 3) m, ``ee_euler`` (N, 3) rad.
    """
    from amv_codegen.laws.rotations import matrix_to_euler_zyx

    for k in np.flatnonzero(np.abs(np.cos(chi[:, 4])) < GIMBAL_COS):
        p_e, R_e = model.freeflyer.ee_pose(q[k])
        ee_pos[k], ee_euler[k] = p_e, matrix_to_euler_zyx(R_e)


def check_freeflyer_state(q, v) -> str | None:
    """None if a free-flyer state ``(q, v)`` is acceptable, else what diverged: non-finite, a position or joint
    beyond ``MAX_ABS_COORDINATE``, a twist or joint rate beyond ``MAX_ABS_RATE`` (no tilt bound: any attitude)."""
    ql, vl = q.tolist(), v.tolist()
    coords = ql[:3] + ql[7:]
    if math.isfinite(sum(ql) + sum(vl)) and max(map(abs, coords)) <= MAX_ABS_COORDINATE and max(map(abs, vl)) <= MAX_ABS_RATE:
        return None
    n = len(ql) - 7
    qn = ["x", "y", "z", "qx", "qy", "qz", "qw"] + [f"q{i + 1}" for i in range(n)]
    vn = ["vx_B", "vy_B", "vz_B", "wx_B", "wy_B", "wz_B"] + [f"dq{i + 1}" for i in range(n)]
    bad = [qn[i] for i in range(len(ql)) if not math.isfinite(ql[i])] + [vn[i] for i in range(len(vl)) if not math.isfinite(vl[i])]
    if bad:
        return f"non-finite state ({', '.join(bad)})"
    names = qn[:3] + qn[7:]
    i = int(np.argmax(np.abs(coords)))
    if abs(coords[i]) > MAX_ABS_COORDINATE:
        return f"|{names[i]}| = {abs(coords[i]):.4g} > {MAX_ABS_COORDINATE:g} (coordinate bound)"
    i = int(np.argmax(np.abs(vl)))
    return f"|{vn[i]}| = {abs(vl[i]):.4g} > {MAX_ABS_RATE:g} (rate bound)"


def check_state(chi, dchi, names):
    """None if the state is acceptable, else a description of what diverged."""
    # fast path in plain floats (a NaN or inf entry makes the sum non-finite)
    cl, dl = chi.tolist(), dchi.tolist()
    if (math.isfinite(sum(cl) + sum(dl)) and math.cos(cl[4]) * math.cos(cl[5]) > 0.0
            and max(map(abs, cl)) <= MAX_ABS_COORDINATE
            and max(map(abs, dl)) <= MAX_ABS_RATE):
        return None
    if not (np.all(np.isfinite(chi)) and np.all(np.isfinite(dchi))):
        bad = [names[i] for i in range(chi.size) if not math.isfinite(chi[i])]
        bad += [f"d{names[i]}" for i in range(dchi.size) if not math.isfinite(dchi[i])]
        return f"non-finite state ({', '.join(bad)})"
    ct = math.cos(chi[4]) * math.cos(chi[5])
    if ct <= 0.0:
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, ct))))
        return f"tilt {tilt:.1f} deg >= 90 deg (theta = {chi[4]:.4g} rad, phi = {chi[5]:.4g} rad)"
    i = int(np.argmax(np.abs(chi)))
    if abs(chi[i]) > MAX_ABS_COORDINATE:
        return f"|{names[i]}| = {abs(chi[i]):.4g} > {MAX_ABS_COORDINATE:g} (coordinate bound)"
    i = int(np.argmax(np.abs(dchi)))
    if abs(dchi[i]) > MAX_ABS_RATE:
        return f"|d{names[i]}| = {abs(dchi[i]):.4g} > {MAX_ABS_RATE:g} (rate bound)"
    return None


def settling_time(t: np.ndarray, norm: np.ndarray, threshold: float) -> float | None:
    """The first ``t`` after which ``norm`` stays below ``threshold`` up to the end; None if it does not end below.

    A NaN counts as not below.
    """
    if t.size == 0:
        return None
    above = ~(norm < threshold)
    if above[-1]:
        return None
    idx = np.flatnonzero(above)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


#: the measured state and the true state it equals without [sensing] (a hand-made log may leave the former out;
#: ``log.npz`` stores it once when they are equal)
MEASURED_FROM = {"chi_measured": "chi", "dchi_measured": "dchi"}


def _reference_rows(reference, target, rows: int, cols: slice) -> np.ndarray:
    if reference is not None:
        return np.asarray(reference, dtype=float)[:rows, cols]
    return np.broadcast_to(np.asarray(target, dtype=float).reshape(6)[cols], (rows, cols.stop - cols.start)).copy()


def ee_errors(pos_ref, euler_ref, ee_pos, ee_euler) -> tuple[np.ndarray, np.ndarray]:
    """The end-effector errors against a reference: the one definition of ``ee_pos_err`` and ``ee_euler_err``.

    Parameters
    ----------
    pos_ref, euler_ref : array_like, shape (3,) or (N, 3)
        ``p_ed`` (m, world) and ``phi_ed`` (ZYX, rad): a set point or one row per period.
    ee_pos, ee_euler : numpy.ndarray, shape (N, 3)
        The logged ``p_e`` and ``phi_e``.

    Returns
    -------
    pos_err, euler_err : numpy.ndarray, shape (N, 3)
        ``p_ed - p_e`` and ``wrap(phi_ed - phi_e)`` into (-pi, pi], elementwise (so a set point and the
        same value repeated per row give the same bits).
    """
    pos_err = (np.asarray(pos_ref, dtype=float) - ee_pos).reshape(ee_pos.shape)
    euler_err = np.asarray(wrap_angle(np.asarray(euler_ref, dtype=float) - ee_euler)).reshape(ee_euler.shape)
    return pos_err, euler_err


def make_result(model, cfg: SimConfig, scn: Scenario, tgt, *, logs: dict, rows: int, status, divergence,
                final_state, reference=None, trajectory=None, events=()) -> Result:
    """A :class:`Result` from the logs of either backend, with the end-effector errors against ``tgt``.

    With ``reference`` (``(x_ed, dx_ed)``, each (>= rows, 6): the trajectory sampled at the control
    instants) the errors of row ``k`` are against ``x_ed[k]`` and ``tgt`` is the last row's reference.

    Parameters
    ----------
    logs : dict
        One array per field of :data:`~amv_codegen.contract.layouts.LOG_FIELDS`
        (``rows`` rows; taken as they are where the shape is already right).
    rows : int
        Periods logged.

    Notes
    -----
    Fields with a per-model number of columns are (rows, columns) even for one
    column; the arrays are named and typed as
    :data:`~amv_codegen.contract.layouts.LOG_ARRAYS` says (``dls_active`` and
    the saturation mask become the bools ``dls_active`` and ``saturated``).
    """
    sizes = layouts.symbolic_sizes(int(np.shape(logs["chi"])[1]) - 6)
    arrays = {}
    for a in layouts.LOG_ARRAYS:  # the registry's Python names; the flags become bool
        if a.derived:
            continue
        if a.field not in logs and a.field in MEASURED_FROM:  # logs made by hand: the true state was measured
            value = logs[MEASURED_FROM[a.field]]
        else:
            value = logs[a.field]
        if not isinstance(a.cols, int):
            value = value.reshape(rows, sizes[a.cols])
        arrays[a.name] = value != 0 if a.kind == "bool" else value
    x_ed = tgt.x_ed
    ref = ref_rate = None
    if reference is not None:
        ref, ref_rate = (np.asarray(a, dtype=float)[:rows] for a in reference)
        x_ed, x_err = (ref[-1] if rows else x_ed), ref
    else:
        x_err = x_ed
    pos_err, euler_err = ee_errors(x_err[..., :3], x_err[..., 3:], arrays["ee_pos"], arrays["ee_euler"])
    return Result(
        **arrays,
        ee_pos_err=pos_err,
        ee_euler_err=euler_err,
        reference=ref,
        reference_rate=ref_rate,
        trajectory=trajectory,
        events=tuple(events),
        status=status,
        divergence=divergence,
        scenario=scn,
        gains=cfg.gains,
        limits=cfg.limits,
        options=cfg.options,
        target=x_ed,
        model_name=str(getattr(model, "name", "")),
        joint_types=tuple(j.type for j in getattr(getattr(model, "spec", None), "joints", ())),
        final_state=final_state,
        conditions=getattr(cfg, "conditions", None),
    )
