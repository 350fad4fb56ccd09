"""Closed-loop simulation of the paper's task: :func:`run` -> :class:`Result`.

Loop (one row of the log per control period ``Tc = control_every * dt``)::

    t_k = k Tc, k = 0 .. K (K = duration / Tc, so t[-1] = duration)
    commands_k = controller.step(chi(t_k), dchi(t_k), target)   # full-state feedback
    (chi, dchi) <- control_every integrator steps of dt with commands_k held (ZOH)

The held quantity is the command vector ``[thrust, tau_x, tau_y, tau_z, tau]``
(actuator outputs); the generalized force ``u = G(chi) c`` of eq. (9) is
re-evaluated at every integrator stage, so the thrust stays along the moving
body z axis.

Divergence (``Result.status == "diverged"``): after a control period the new
state is non-finite, or the tilt ``arccos(cos theta cos phi)`` reaches
90 deg, or a coordinate leaves ``|chi_i| <= MAX_ABS_COORDINATE`` or a rate
``|dchi_i| <= MAX_ABS_RATE``; also a non-finite command.  The run stops and
the log keeps every row up to the last good state.

No files are written here (``amv_codegen.sim.io`` writes run directories).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import (
    ConfigError,
    ControllerOptions,
    Gains,
    Limits,
    Scenario,
    SimConfig,
    config_from_spec,
    load_config,
    load_gains,
)
from ..controller.hierarchy import HierarchicalController, Target
from ..integrators import get_integrator
from ..rotations import matrix_to_euler_zyx, wrap_angle

__all__ = ["run", "Result", "make_result", "settling_time", "MAX_ABS_COORDINATE", "MAX_ABS_RATE", "MAX_TILT", "state_names"]

#: Divergence bound on every ``|chi_i|`` (m or rad).
MAX_ABS_COORDINATE = 1.0e3
#: Divergence bound on every ``|dchi_i|`` (m/s or rad/s).
MAX_ABS_RATE = 1.0e3
#: Divergence bound on the tilt (angle between body and world z axes), rad.
MAX_TILT = math.pi / 2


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
        ``p_ed - p_e``, m.
    ee_euler_err : numpy.ndarray, shape (N, 3)
        ``phi_ed - phi_e`` wrapped to (-pi, pi], rad.
    dls_active : numpy.ndarray of bool, shape (N,)
        CLIK used damped least squares.
    saturated : numpy.ndarray of bool, shape (N,)
        A limit clipped a command or reference.
    integrals : numpy.ndarray, shape (N, 4)
        Controller integrals ``[int_x, int_y, int_z, int_yaw]`` (m s, m s, m s,
        rad s; x-y in the heading frame) after each period's update, i.e. the
        values that period's law used.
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
    final_state : ControllerState or None
        Controller state after the last logged period.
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
    integrals: np.ndarray | None = None
    status: str = "ok"
    divergence: str | None = None
    wall_time: float = 0.0
    scenario: Scenario = field(default_factory=Scenario)
    gains: Gains = field(default_factory=Gains)
    limits: Limits = field(default_factory=Limits)
    options: ControllerOptions = field(default_factory=ControllerOptions)
    target: np.ndarray = field(default_factory=lambda: np.zeros(6))
    model_name: str = ""
    final_state: object = None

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

    def summary(self) -> dict:
        """Key figures of the run (plain Python types).

        Returns
        -------
        dict
            ``status``, ``divergence``, ``model``, ``scenario``,
            ``duration_s`` (simulated), ``dt_s``, ``control_period_s``,
            ``integrator``, ``final_time_s``, ``target`` (6,),
            ``final_ee_pos_err_m`` (3,), ``final_ee_pos_err_norm_m``,
            ``final_ee_euler_err_rad`` (3, yaw/pitch/roll),
            ``time_below_1cm_s`` and ``time_below_1mm_s`` (None: never settles),
            ``peak_tilt_rad``, ``peak_abs_psi_rad``, ``peak_abs_q_rad`` (n,),
            ``dls_active_periods``, ``saturated_periods``,
            ``gravity_compensation``, ``wall_time_s``,
            ``real_time_factor`` (simulated s per wall s), ``notes`` (list of str).
        """
        n_rows = int(self.t.size)
        last = n_rows - 1
        sim_time = float(self.t[-1]) if n_rows else 0.0
        notes = []
        if not self.options.gravity_compensation and self.joint_torque.shape[1] > 0:
            notes.append(
                "the joint PD (15) has no gravity compensation (as in the paper): the arm sags under gravity, "
                "leaving a small steady EE error (on the benchmark ~0.8 mm position, ~-2.9 mrad pitch); "
                "set [controller] gravity_compensation = true to remove it"
            )
        if self.status != "ok":
            notes.append(f"diverged: {self.divergence}")
        if n_rows and bool(self.dls_active.any()):
            notes.append("CLIK switched to damped least squares near a singularity of J_gamma")
        if n_rows and bool(self.saturated.any()):
            notes.append("limits were active (saturated periods logged)")
        return {
            "status": self.status,
            "divergence": self.divergence,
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
            "peak_abs_q_rad": np.abs(self.chi[:, 6:]).max(axis=0).tolist() if n_rows else [],
            "dls_active_periods": int(self.dls_active.sum()),
            "saturated_periods": int(self.saturated.sum()),
            "gravity_compensation": bool(self.options.gravity_compensation),
            "wall_time_s": float(self.wall_time),
            "real_time_factor": (sim_time / self.wall_time) if self.wall_time > 0 else None,
            "notes": notes,
        }


# --------------------------------------------------------------------------- inputs


def _resolve_config(model, scenario, gains, limits, options) -> SimConfig:
    base = config_from_spec(model.spec)
    if scenario is None:
        cfg = base
    elif isinstance(scenario, SimConfig):
        cfg = scenario
    elif isinstance(scenario, Scenario):
        cfg = replace(base, scenario=scenario)
    elif isinstance(scenario, (str, Path)):
        cfg = load_config(scenario, base=base)
    else:
        raise ConfigError(None, "scenario", scenario, "expected None, a Scenario, a SimConfig or a scenario file path")
    if gains is not None:
        if isinstance(gains, (str, Path)):
            gains = load_gains(gains, base=cfg.gains)
        elif not isinstance(gains, Gains):
            raise ConfigError(None, "gains", gains, "expected a Gains or a gains file path")
        cfg = replace(cfg, gains=gains)
    if limits is not None:
        if not isinstance(limits, Limits):
            raise ConfigError(None, "limits", limits, "expected a Limits")
        cfg = replace(cfg, limits=limits)
    if options is not None:
        if not isinstance(options, ControllerOptions):
            raise ConfigError(None, "options", options, "expected a ControllerOptions")
        cfg = replace(cfg, options=options)
    return cfg


def _override(scn: Scenario, **kw) -> Scenario:
    kw = {k: v for k, v in kw.items() if v is not None}
    if not kw:
        return scn
    try:
        return replace(scn, **kw)
    except ConfigError as exc:
        raise ConfigError("<arguments>", exc.field, exc.value, exc.problem) from None


def _target(scn: Scenario, target) -> Target:
    if target is None:
        return Target(scn.ee_position_desired, scn.ee_euler_desired)
    if isinstance(target, Target):
        return target
    arr = np.asarray(target, dtype=float).reshape(-1)
    if arr.size not in (3, 6) or not np.all(np.isfinite(arr)):
        raise ConfigError("<arguments>", "target", target, "expected 3 (x y z) or 6 (x y z yaw pitch roll) finite numbers")
    if arr.size == 3:
        return Target(arr, scn.ee_euler_desired)
    return Target(arr[:3], arr[3:])


def _initial_state(scn: Scenario, n: int, src):
    q0 = np.zeros(n) if scn.q0 is None else np.asarray(scn.q0, dtype=float)
    if q0.shape != (n,):
        raise ConfigError(src, "scenario.q0", list(scn.q0), f"expected {n} joint values (the model has {n} joints)")
    chi0 = np.concatenate((scn.base_position0, scn.base_euler0, q0))
    dchi0 = np.zeros(6 + n) if scn.dchi0 is None else np.asarray(scn.dchi0, dtype=float)
    if dchi0.shape != (6 + n,):
        raise ConfigError(src, "scenario.dchi0", list(scn.dchi0), f"expected {6 + n} values (6 + n joints)")
    if math.cos(chi0[4]) * math.cos(chi0[5]) <= 0.0:
        raise ConfigError(src, "scenario.base_euler0", list(scn.base_euler0), "initial tilt must be below 90 deg")
    return chi0, dchi0


def _check_per_joint(cfg: SimConfig, n: int, src) -> None:
    """Per-joint gains and limits must have one value per joint of the model."""
    items = [(f"gains.joint.{k}", getattr(cfg.gains.joint, k)) for k in ("kp", "kp1", "kd")]
    items.append(("limits.joint_torque", cfg.limits.joint_torque))
    for name, v in items:
        if isinstance(v, tuple) and len(v) != n:
            raise ConfigError(src, name, list(v), f"expected a number or {n} values (one per joint of the model)")
    jp = cfg.limits.joint_position
    if jp is not None and isinstance(jp[0], tuple) and len(jp) != n:
        raise ConfigError(src, "limits.joint_position", [list(p) for p in jp],
                          f"expected [lower, upper] or {n} such pairs (one per joint of the model)")


def _check_state(chi, dchi, names):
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


# --------------------------------------------------------------------------- run


def run(
    scenario=None,
    *,
    model=None,
    duration: float | None = None,
    dt: float | None = None,
    integrator: str | None = None,
    target=None,
    gains=None,
    limits: Limits | None = None,
    options: ControllerOptions | None = None,
    progress: Callable[[float], None] | None = None,
    backend: str = "c",
    controller_factory: Callable | None = None,
) -> Result:
    """Simulate the closed loop of Figure 3 on a model.

    Parameters
    ----------
    scenario : None, Scenario, SimConfig, str or Path
        ``None``: the model's own ``[scenario]`` (the paper's task on the
        bundled benchmark).  A path: a scenario file read with
        :func:`amv_codegen.config.load_config` over the model's sections.
    model : Model, optional
        Runtime model; default ``amv_codegen.load_model()`` (bundled benchmark).
    duration, dt : float, optional
        Override the scenario's (s).
    integrator : str, optional
        ``"rk4"``, ``"euler"`` or ``"semi_implicit_euler"``.
    target : array_like (3,) or (6,), or Target, optional
        EE target ``[x, y, z]`` (m) or ``[x, y, z, yaw, pitch, roll]`` (m, rad).
    gains : Gains, str or Path, optional
        Gains, or a gains file (:func:`amv_codegen.config.load_gains`).
    limits : Limits, optional
    options : ControllerOptions, optional
    progress : callable, optional
        ``progress(fraction)`` with fraction in [0, 1], called about 200 times.
    backend : {"c", "python"}
        ``"c"`` (default): the generated C controller and integrator, the whole
        run inside C (:mod:`amv_codegen.sim.compiled_loop`; falls back to
        ``"python"`` with a warning when no compiler or no generated
        controller is found).  ``"python"``: the readable reference loop
        below; both give the same trajectory to ~1e-9.
    controller_factory : callable, optional
        ``factory(model, gains, *, dt, limits, options)`` returning a controller
        with the interface of :class:`~amv_codegen.controller.HierarchicalController`
        (``reset``, ``step``, ``state``), flown by the Python loop in its place,
        e.g. :class:`amv_codegen.firmware.FirmwareController`.  Needs ``backend="python"``.

    Returns
    -------
    Result
        No files are written.

    Raises
    ------
    ConfigError
        Invalid scenario, gains, limits, options or overrides.
    """
    if model is None:
        from .. import load_model  # the generated runtime

        model = load_model()
    cfg = _resolve_config(model, scenario, gains, limits, options)
    scn = _override(cfg.scenario, duration=duration, dt=dt, integrator=integrator)
    tgt = _target(scn, target)
    if target is not None:  # the scenario records what was run
        scn = replace(scn, ee_position_desired=tgt.position, ee_euler_desired=tgt.euler)
    n = int(model.n_joints)
    nq = 6 + n
    src = getattr(model.spec, "source", None) if scenario is None else (scenario if isinstance(scenario, (str, Path)) else None)
    chi, dchi = _initial_state(scn, n, src)
    _check_per_joint(cfg, n, src)
    if backend not in ("c", "python"):
        raise ConfigError("<arguments>", "backend", backend, "expected 'c' or 'python'")
    if controller_factory is not None and backend != "python":
        raise ConfigError("<arguments>", "backend", backend, "a controller_factory is flown by the Python loop: use backend='python'")
    if backend == "c":
        from . import compiled_loop

        if compiled_loop.available(model):
            return compiled_loop.run_compiled(model, cfg, scn, tgt, chi, dchi, progress=progress)
        compiled_loop._warn_unavailable(model)
    factory = controller_factory or HierarchicalController
    ctrl = factory(model, cfg.gains, dt=scn.control_period, limits=cfg.limits, options=cfg.options)
    ctrl.reset(chi)
    t_start = time.perf_counter()

    h = scn.dt
    every = scn.control_every
    Tc = scn.control_period
    N = scn.n_periods
    names = state_names(n)
    step_fn = get_integrator(scn.integrator)
    fd = model.forward_dynamics
    im = model.input_matrix

    t_log = np.arange(N) * Tc
    chi_log = np.empty((N, nq))
    dchi_log = np.empty((N, nq))
    gam_log = np.empty((N, 4 + n))
    cmd_log = np.empty((N, 4 + n))
    dls_log = np.zeros(N, dtype=bool)
    sat_log = np.zeros(N, dtype=bool)
    int_log = np.zeros((N, 4))

    status, divergence = "ok", None
    rows = N
    report_every = max(1, N // 200)
    for k in range(N):
        out = ctrl.step(chi, dchi, target=tgt)
        chi_log[k] = chi
        dchi_log[k] = dchi
        gam_log[k] = out.gamma_r
        c = out.commands
        cmd_log[k] = c
        dls_log[k] = out.dls_active
        sat_log[k] = out.saturated
        st = ctrl.state
        int_log[k] = (st.int_xy[0], st.int_xy[1], st.int_z, st.int_yaw)
        if progress is not None and k % report_every == 0:
            progress(k / N)
        if k == N - 1:
            break
        if not math.isfinite(sum(c.tolist())):
            status, rows = "diverged", k + 1
            divergence = f"t = {t_log[k]:.4f} s: non-finite control command"
            break

        def accel(x, v, c=c):
            return fd(x, v, im(x) @ c)

        # The controller already solved ddchi at this state under these commands
        # (the kdd loop): it is the first stage of the first step.
        chi, dchi = step_fn(accel, (chi, dchi), h=h, a0=out.ddchi)
        for _ in range(every - 1):
            chi, dchi = step_fn(accel, (chi, dchi), h=h)
        why = _check_state(chi, dchi, names)
        if why is not None:
            status, rows = "diverged", k + 1
            divergence = f"t = {t_log[k] + Tc:.4f} s: {why}"
            break

    sl = slice(0, rows)
    chi_log, dchi_log = chi_log[sl], dchi_log[sl]
    ee_pos = np.empty((rows, 3))
    ee_eul = np.empty((rows, 3))
    for k in range(rows):
        p, R = model.ee_pose(chi_log[k])
        ee_pos[k] = p
        ee_eul[k] = matrix_to_euler_zyx(R)
    if progress is not None:
        progress(1.0)
    res = make_result(
        model, cfg, scn, tgt, t=t_log[sl].copy(), chi=chi_log, dchi=dchi_log, gamma_r=gam_log[sl],
        thrust=cmd_log[sl, 0].copy(), body_moment=cmd_log[sl, 1:4].copy(), joint_torque=cmd_log[sl, 4:].copy(),
        ee_pos=ee_pos, ee_euler=ee_eul, dls_active=dls_log[sl].copy(), saturated=sat_log[sl].copy(),
        integrals=int_log[sl].copy(), status=status, divergence=divergence, final_state=ctrl.state.copy(),
    )
    res.wall_time = time.perf_counter() - t_start
    return res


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


def make_result(model, cfg: SimConfig, scn: Scenario, tgt, *, ee_pos, ee_euler, status, divergence, final_state,
                **logs) -> Result:
    """A :class:`Result` from the logs of either backend, with the end-effector errors against ``tgt``.

    ``logs`` are the per-period arrays (``t, chi, dchi, gamma_r, thrust, body_moment,
    joint_torque, dls_active, saturated, integrals``), taken as they are.
    """
    x_ed = tgt.x_ed
    return Result(
        **logs,
        ee_pos=ee_pos,
        ee_euler=ee_euler,
        ee_pos_err=x_ed[:3] - ee_pos,
        ee_euler_err=np.asarray(wrap_angle(x_ed[3:] - ee_euler)).reshape(ee_euler.shape),
        status=status,
        divergence=divergence,
        scenario=scn,
        gains=cfg.gains,
        limits=cfg.limits,
        options=cfg.options,
        target=x_ed,
        model_name=str(getattr(model, "name", "")),
        final_state=final_state,
    )
