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

No files are written here (``amv_codegen.sim.rundir`` writes run directories).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from amv_codegen.spec.scenario import MAX_POSITION, check_pose_target
from amv_codegen.spec.config import gains_from_dict
from amv_codegen.spec.config import (ConfigError, ControllerOptions, Gains, Limits, Scenario, SimConfig, config_from_spec,
                                     limits_from_dict, load_config, load_gains, options_from_dict)
from amv_codegen.laws.allocation import allocate
from amv_codegen.laws.hierarchy import HierarchicalController, Target
from amv_codegen.contract import layouts
from amv_codegen.contract.constants import MAX_MEASURED_RATE, MAX_RUN_LOG_BYTES
from amv_codegen.spec.integrators import get_integrator
from amv_codegen.spec.events import PayloadEvent, events_from_list
from amv_codegen.spec.trajectory import Trajectory, load_trajectory, trajectory_from_dict
from amv_codegen.runtime.model import load_model
import amv_codegen.sim.compiled_loop as compiled_loop
from amv_codegen.sim.conditions import PlantConditions, prepare
from amv_codegen.spec.conditions import Conditions, conditions_from_dict
from amv_codegen.laws.rotations import matrix_to_euler_zyx
from amv_codegen.sim.result import Result, check_state, make_result, state_names

__all__ = ["run"]

#: controller status code -> name (contract/layouts.CTRL_STATUS), for the divergence message
CTRL_STATUS_NAMES = {code: name for name, code, _ in layouts.CTRL_STATUS}


def _rotor_logs(rotors, N: int) -> dict:
    """Empty buffers of :data:`~amv_codegen.contract.layouts.ROTOR_LOG_FIELDS` filled by the loop (speeds follow)."""
    sizes = {"nr": rotors.count}
    out = {}
    for f in layouts.ROTOR_LOG_FIELDS:
        if f.name == "rotor_speed":
            continue
        cols = sizes.get(f.cols, f.cols)
        out[f.name] = np.zeros((N,) if cols == 1 else (N, cols), dtype=layouts.LOG_DTYPES[f.ctype])
    return out

# --------------------------------------------------------------------------- inputs


def _resolve_config(model, scenario, gains, limits, options) -> SimConfig:
    base = config_from_spec(model.spec)
    if scenario is None:
        cfg = base
    elif isinstance(scenario, SimConfig):
        cfg = scenario
    elif isinstance(scenario, Scenario):
        cfg = replace(base, scenario=scenario, source="<arguments>")
    elif isinstance(scenario, (str, Path)):
        cfg = load_config(scenario, base=base)
    else:
        raise ConfigError(None, "scenario", scenario, "expected None, a Scenario, a SimConfig or a scenario file path")
    if gains is not None:
        if isinstance(gains, (str, Path)):
            gains = load_gains(gains, base=cfg.gains)
        elif isinstance(gains, Mapping):  # {"z": {"kp": 12}}: the [gains] table's shape, over the defaults
            gains = gains_from_dict(gains, source="<arguments>", base=cfg.gains)
        elif not isinstance(gains, Gains):
            raise ConfigError(None, "gains", gains, "expected a Gains, a mapping like {'z': {'kp': 12}} or a gains file path")
        cfg = replace(cfg, gains=gains)
    if limits is not None:
        if isinstance(limits, Mapping):  # {"tilt": 0.3, "thrust": False}: the [limits] table, over the model's
            limits = limits_from_dict(limits, source="<arguments>", base=cfg.limits)
        elif not isinstance(limits, Limits):
            raise ConfigError(None, "limits", limits, "expected a Limits or a mapping like {'tilt': 0.3}")
        cfg = replace(cfg, limits=limits)
    if options is not None:
        if isinstance(options, Mapping):  # the [controller] table, over the model's
            options = options_from_dict(options, source="<arguments>", base=cfg.options)
        elif not isinstance(options, ControllerOptions):
            raise ConfigError(None, "options", options, "expected a ControllerOptions or a mapping like {'gravity_compensation': True}")
        cfg = replace(cfg, options=options)
    return cfg


def _resolve_conditions(cfg: SimConfig, conditions) -> SimConfig:
    """``conditions``: a Conditions, or a mapping of the scenario file's shape ({"wind": {...}, "fault": [...]})."""
    if conditions is None:
        return cfg
    if isinstance(conditions, Mapping):
        allowed = ("wind", "drag", "sensing", "fault")
        for k in conditions:
            if k not in allowed:
                raise ConfigError("<arguments>", f"conditions.{k}", conditions[k], f"unknown section (allowed: {', '.join(allowed)})")
        conditions = conditions_from_dict(conditions, source="<arguments>", base=cfg.conditions)
    elif not isinstance(conditions, Conditions):
        raise ConfigError("<arguments>", "conditions", conditions,
                          "expected a Conditions or a mapping like {'wind': {'kind': 'constant', 'velocity': [3, 0, 0]}}")
    return replace(cfg, conditions=conditions)


def _override(scn: Scenario, **kw) -> Scenario:
    kw = {k: v for k, v in kw.items() if v is not None}
    if not kw:
        return scn
    try:
        return replace(scn, **kw)
    except ConfigError as exc:
        raise ConfigError("<arguments>", exc.field, exc.value, exc.problem) from None


def _target(scn: Scenario, target) -> Target:
    """The run's target (the scenario's, or ``target``: 3 or 6 numbers or a Target), checked like a scenario's."""
    if target is None:
        return Target(scn.ee_position_desired, scn.ee_euler_desired)
    if isinstance(target, Target):
        arr = np.concatenate((np.asarray(target.x_ed, dtype=float), [] if target.rate is None else target.rate))
        if not np.all(np.isfinite(arr)):
            raise ConfigError("<arguments>", "target", target, "expected finite numbers")
        tgt = target
    else:
        arr = np.asarray(target, dtype=float).reshape(-1)
        if arr.size not in (3, 6) or not np.all(np.isfinite(arr)):
            raise ConfigError("<arguments>", "target", target, "expected 3 (x y z) or 6 (x y z yaw pitch roll) finite numbers")
        tgt = Target(arr, scn.ee_euler_desired) if arr.size == 3 else Target(arr[:3], arr[3:])
    check_pose_target("<arguments>", "target", tgt.position, tgt.euler)
    if tgt.rate is not None and any(abs(v) > MAX_MEASURED_RATE for v in tgt.rate):
        raise ConfigError("<arguments>", "target", list(tgt.rate),
                          f"target rates must be within +-{MAX_MEASURED_RATE:g} (m/s, rad/s)")
    return tgt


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


def _trajectory(trajectory, cfg: SimConfig) -> Trajectory | None:
    """The run's trajectory: ``trajectory`` (a Trajectory, a ``[trajectory]`` mapping, or a CSV/TOML path) or the config's."""
    if trajectory is None:
        return cfg.trajectory
    if isinstance(trajectory, Trajectory):
        return trajectory
    if isinstance(trajectory, Mapping):
        return trajectory_from_dict(trajectory, source="<arguments>")
    if isinstance(trajectory, (str, Path)):
        return load_trajectory(trajectory)
    raise ConfigError("<arguments>", "trajectory", trajectory,
                      "expected a Trajectory, a mapping of the [trajectory] table, or a CSV or TOML file path")


def _event_periods(events, scn: Scenario) -> list[tuple[int, PayloadEvent]]:
    """``(k, event)``: the first control period ``k`` with ``k Tc >= t`` of each event within the run."""
    out = []
    for ev in events:
        k = int(math.ceil(ev.t / scn.control_period - 1e-9))
        if k < scn.n_periods:
            out.append((max(k, 0), ev))
    for (k1, a), (k2, b) in zip(out, out[1:]):
        if k1 == k2:
            raise ConfigError(b.source or "<arguments>", "event.t", b.t,
                              f"in the same control period as the event at t = {a.t:g} s")
    return out


def _reference(traj: Trajectory, scn: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``(x_ed, dx_ed)`` at the control instants ``k Tc``, shape (N, 6) each, checked like a target."""
    x, dx = traj.sample(np.arange(scn.n_periods) * scn.control_period)
    src = traj.source if traj.source is not None else "<arguments>"
    # one cheap pass when all is well (NaN fails every comparison); the row is looked for only on failure
    ok = (np.abs(x).max(initial=0.0) <= MAX_POSITION and np.abs(x[:, 4]).max(initial=0.0) < 0.5 * math.pi
          and np.abs(dx).max(initial=0.0) <= MAX_MEASURED_RATE)
    if not ok:
        bad = ~np.all(np.abs(x) <= MAX_POSITION, axis=1) | ~(np.abs(x[:, 4]) < 0.5 * math.pi) \
            | ~np.all(np.abs(dx) <= MAX_MEASURED_RATE, axis=1)
        k = int(np.flatnonzero(bad)[0])
        raise ConfigError(src, "trajectory", [*x[k], *dx[k]],
                          f"the reference at t = {k * scn.control_period:g} s is not a valid target (finite, |position| "
                          f"<= {MAX_POSITION:g} m, |yaw|, |roll| <= {MAX_POSITION:g} rad, |pitch| < pi/2, "
                          f"|rate| <= {MAX_MEASURED_RATE:g})")
    return x, dx


def _check_log_size(scn: Scenario, n: int, src, *, extra_row_bytes: int = 0) -> None:
    """Refuse, before allocating, a run whose full-rate log exceeds :data:`~amv_codegen.contract.constants.MAX_RUN_LOG_BYTES`.

    ``extra_row_bytes``: what else the run holds per control period (a trajectory's reference array).
    """
    row = layouts.log_row_bytes(n) + extra_row_bytes
    need = row * float(scn.n_periods)
    if need > MAX_RUN_LOG_BYTES:
        raise ConfigError(src, "scenario.duration", scn.duration,
                          f"the run's log would take {need / 2**30:.3g} GiB ({row} B per control period; limit "
                          f"{MAX_RUN_LOG_BYTES / 2**30:g} GiB): shorten the run or raise control_every")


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


# --------------------------------------------------------------------------- run


def run(
    scenario=None,
    *,
    model=None,
    duration: float | None = None,
    dt: float | None = None,
    integrator: str | None = None,
    target=None,
    trajectory=None,
    events=None,
    gains=None,
    limits: Limits | None = None,
    options: ControllerOptions | None = None,
    progress: Callable[[float], None] | None = None,
    backend: str = "c",
    controller_factory: Callable | None = None,
    actuation: str | None = None,
    conditions=None,
) -> Result:
    """Simulate the closed loop of Figure 3 on a model.

    Parameters
    ----------
    scenario : None, Scenario, SimConfig, str or Path
        ``None``: the model's own ``[scenario]`` (the paper's task on the
        bundled benchmark).  A path: a scenario file read with
        :func:`amv_codegen.spec.config.load_config` over the model's sections.
    model : Model, str or Path, optional
        Runtime model, or the path of a generated model directory (loaded with
        :func:`amv_codegen.runtime.model.load_model`); default the bundled benchmark.
    duration, dt : float, optional
        Override the scenario's (s).
    integrator : str, optional
        ``"rk4"``, ``"euler"`` or ``"semi_implicit_euler"``.
    target : array_like (3,) or (6,), or Target, optional
        EE target ``[x, y, z]`` (m) or ``[x, y, z, yaw, pitch, roll]`` (m, rad).
    trajectory : Trajectory, mapping, str or Path, optional
        A time-varying EE reference in place of the set point (:mod:`amv_codegen.spec.trajectory`):
        a Trajectory, a mapping of the ``[trajectory]`` table, a CSV file or a TOML file with a
        ``[trajectory]`` table; default the scenario's ``[trajectory]`` if it has one.  It is sampled
        once at the control instants ``k Tc``; period ``k`` flies ``x_ed(k Tc)`` with the feed-forward
        ``dx_ed(k Tc)`` of eq. (10), in both backends, and the logged EE errors are against it.
    events : sequence of PayloadEvent or of mappings, optional
        Payload grasps and releases (:mod:`amv_codegen.spec.events`, the ``[[event]]`` tables); default
        the scenario's.  Each acts from the first control period at or after its ``t``, in both loops
        (the compiled one splits the rollout there and continues with the new payload's parameters).
        An event with ``known = false`` (the controller keeps its payload) needs ``backend="python"``.
    gains : Gains, mapping, str or Path, optional
        Gains; a mapping of the ``[gains]`` table's shape (``{"z": {"kp": 12}}``) merged over the
        model's gains; or a gains file (:func:`amv_codegen.spec.config.load_gains`).
    limits : Limits or mapping, optional
        Replaces the model's limits (default: its ``[limits]`` over
        :func:`~amv_codegen.spec.limits.default_limits`); a mapping of the ``[limits]`` table's
        shape (``{"tilt": 0.3, "thrust": False}``) is merged over them.
    options : ControllerOptions or mapping, optional
        Likewise for ``[controller]``.
    progress : callable, optional
        ``progress(fraction)`` with fraction in [0, 1], called about 200 times.
    backend : {"c", "python"}
        ``"c"`` (default): the generated C controller and integrator, the whole
        run inside C (:mod:`amv_codegen.runtime.loop`; falls back to
        ``"python"`` with a warning when no compiler or no generated
        controller is found).  ``"python"``: the readable reference loop
        below; both give the same trajectory to ~1e-9.
    controller_factory : callable, optional
        ``factory(model, gains, *, dt, limits, options)`` returning a controller
        with the interface of :class:`~amv_codegen.laws.HierarchicalController`
        (``reset``, ``step``, ``state``), flown by the Python loop in its place,
        e.g. :class:`amv_codegen.runtime.firmware.FirmwareController`.  Needs ``backend="python"``.
    actuation : {"rotors", "ideal"}, optional
        What drives the plant.  ``"ideal"``: the controller's wrench command (the paper).
        ``"rotors"``: the command allocated to the model's ``[[rotor]]`` thrusts
        (:func:`amv_codegen.laws.allocation.allocate`), each a first-order lag towards its
        command, clipped to its limits and integrated with the state by the same integrator;
        the plant sees ``W f`` (docs/rotors.md).  Default: ``"rotors"`` when the model has
        rotors, else ``"ideal"``.  The C rollout flies the rotors it was generated for (set
        points, trajectories and payload events); rotors changed in memory run the Python loop
        (with a warning).
    conditions : Conditions or mapping, optional
        Wind, drag, sensing and faults (docs/conditions.md): a
        :class:`~amv_codegen.spec.conditions.Conditions`, or a mapping of the scenario file's
        sections (``{"wind": {"kind": "dryden", ...}, "drag": {...}, "sensing": {...},
        "fault": [{...}]}``) merged over the scenario's.  Default the scenario's (off unless its
        file has them): the ideal loop, bit for bit.  They combine with a ``trajectory`` and
        ``events`` in both loops, on either actuation.

    Returns
    -------
    Result
        No files are written.

    Raises
    ------
    ConfigError
        Invalid scenario, gains, limits, options or overrides.
    """
    if model is None or isinstance(model, (str, Path)):
        model = load_model(model)
    cfg = _resolve_conditions(_resolve_config(model, scenario, gains, limits, options), conditions)
    scn = _override(cfg.scenario, duration=duration, dt=dt, integrator=integrator)
    traj = _trajectory(trajectory, cfg)
    if traj is not None and target is not None:
        raise ConfigError("<arguments>", "target", target, "give a target or a trajectory, not both")
    tgt = _target(scn, target)
    if target is not None:  # the scenario records what was run
        scn = replace(scn, ee_position_desired=tgt.position, ee_euler_desired=tgt.euler)
    n = int(model.n_joints)
    # the file errors found against the model name: the scenario file (or the model file of its sections)
    src = cfg.source if cfg.source is not None else "<arguments>"
    chi, dchi = _initial_state(scn, n, src)
    _check_per_joint(cfg, n, src)
    # a trajectory holds its samples (x_ed, dx_ed) and, in C, their packed copy: two reference rows per period
    ref_bytes = 0 if traj is None else 2 * layouts.reference_layout().size * 8
    _check_log_size(scn, n, "<arguments>" if duration is not None or dt is not None else src, extra_row_bytes=ref_bytes)
    reference = None if traj is None else _reference(traj, scn)
    evs = cfg.events if events is None else events_from_list(
        events if isinstance(events, (list, tuple, Mapping)) else list(events), source="<arguments>")
    event_periods = _event_periods(evs, scn)
    if backend not in ("c", "python"):
        raise ConfigError("<arguments>", "backend", backend, "expected 'c' or 'python'")
    if controller_factory is not None and backend != "python":
        raise ConfigError("<arguments>", "backend", backend, "a controller_factory is flown by the Python loop: use backend='python'")
    if event_periods and controller_factory is not None:
        raise ConfigError("<arguments>", "controller_factory", controller_factory,
                          "payload events fly the built-in controller (its state carries over a payload change)")
    if backend == "c" and any(not ev.known for _, ev in event_periods):
        raise ConfigError(evs[0].source or "<arguments>", "event.known", False,
                          "an event the controller does not know (known = false) is flown by the Python loop: "
                          "use backend='python' (--backend python); the C rollout shares the plant's parameters")
    nr = int(getattr(model, "rotor_count", 0))
    if actuation is None:
        actuation = "rotors" if nr else "ideal"
    if actuation not in ("rotors", "ideal"):
        raise ConfigError("<arguments>", "actuation", actuation, "expected 'rotors' or 'ideal'")
    if actuation == "rotors" and not nr:
        raise ConfigError("<arguments>", "actuation", actuation,
                          f"model {model.name!r} has no [[rotor]] tables: use 'ideal'")
    # the C loop flies the rows of the random arrays already drawn while a thread draws the rest
    prep = prepare(cfg.conditions, n_periods=scn.n_periods, control_period=scn.control_period, n_joints=n, source=src,
                   rotors=getattr(model.spec, "rotors", ()) if nr else (), rotor_actuation=actuation == "rotors",
                   background=backend == "c" and compiled_loop.available(model))
    try:
        return _run_prepared(model, cfg, scn, tgt, chi, dchi, prep, backend=backend, actuation=actuation,
                             progress=progress, reference=reference, traj=traj, event_periods=event_periods,
                             controller_factory=controller_factory)
    finally:
        if prep is not None:
            prep.close()


def _run_prepared(model, cfg, scn, tgt, chi, dchi, prep, *, backend, actuation, progress, reference, traj,
                  event_periods, controller_factory):
    """:func:`run` once its inputs are resolved and its conditions prepared."""
    n = int(model.n_joints)
    nr = int(getattr(model, "rotor_count", 0))
    if backend == "c":
        if compiled_loop.available(model):
            if actuation == "ideal":
                return compiled_loop.run_compiled(model, cfg, scn, tgt, chi, dchi, progress=progress, conditions=prep,
                                                  reference=reference, trajectory=traj, events=event_periods)
            loop = compiled_loop.load_loop(model)
            if loop.has_rotor_plant:
                return compiled_loop.run_compiled(model, cfg, scn, tgt, chi, dchi, progress=progress, loop=loop,
                                                  rotors=True, conditions=prep, reference=reference,
                                                  trajectory=traj, events=event_periods)
            else:
                warnings.warn(f"{model.directory}: the C rollout has no rotor plant for these rotors (rotors other "
                              "than the generated ones, or derived before rotors existed): using the Python loop",
                              RuntimeWarning, stacklevel=2)
        else:
            compiled_loop.warn_unavailable(model)
    factory = controller_factory or HierarchicalController
    ctrl = factory(model, cfg.gains, dt=scn.control_period, limits=cfg.limits, options=cfg.options)
    ctrl.reset(chi)
    t_start = time.perf_counter()

    h = scn.dt
    every = scn.control_every
    Tc = scn.control_period
    N = scn.n_periods
    names = state_names(n)
    step_fn = get_integrator(scn.integrator).step
    plant_model = model  # the model the integrator flies; payload events replace it (and the controller's, if known)
    fd = plant_model.forward_dynamics
    im = plant_model.input_matrix
    pending = list(event_periods)
    ctrl_knows_plant = True  # the controller's ddchi is the plant's (its first RK4 stage) while it knows the payload

    t_log = np.arange(N) * Tc
    sizes = layouts.symbolic_sizes(n)
    # the per-period fields of the log registry, each filled from the period's state and output
    logs = {}
    per_period = []
    for f in layouts.LOG_FIELDS:
        if f.python is not None:
            cols = f.cols if isinstance(f.cols, int) else sizes[f.cols]
            logs[f.name] = np.zeros((N,) if cols == 1 else (N, cols), dtype=layouts.LOG_DTYPES[f.ctype])
            per_period.append((logs[f.name], f.python))
    cmd_log = np.empty((N, model.actuator.n_commands(n)))
    # the controller's input (the registry's *_measured fields have no per-period python source)
    meas_log = {"chi_measured": np.zeros((N, 6 + n)), "dchi_measured": np.zeros((N, 6 + n))}
    if prep is not None:
        prep.rows_ready(scn.n_periods)  # the Python loop reads any row: every row drawn first
    plant = PlantConditions(model, prep) if prep is not None else None  # real conditions, or the ideal loop
    rotors = model.rotors if actuation == "rotors" else None
    if rotors is not None:
        rlog = _rotor_logs(rotors, N)
        tau_m = rotors.time_constant
        lagged = tau_m > 0.0
        inv_tau = np.where(lagged, 1.0 / np.where(lagged, tau_m, 1.0), 0.0)
        f_lo, f_hi = rotors.thrust_min, rotors.thrust_max
        f_rot = None  # set from the first period's allocation: the motors start at their commanded thrust
        rgf = model.rotor_generalized_force

    status, divergence = "ok", None
    rows = N
    report_every = max(1, N // 200)
    for k in range(N):
        while pending and pending[0][0] == k:  # a grasp or release: the plant (and the controller) change here
            ev = pending.pop(0)[1]
            plant_model = model.with_payload(ev.payload_mass, ev.payload_com)
            fd, im = plant_model.forward_dynamics, plant_model.input_matrix
            if plant is not None:  # the conditions' plant carries the payload too
                plant.model = plant_model
            if rotors is not None:
                rgf = plant_model.rotor_generalized_force
            if ev.known:
                st = ctrl.state
                ctrl = factory(plant_model, cfg.gains, dt=scn.control_period, limits=cfg.limits, options=cfg.options)
                ctrl.state = st
            ctrl_knows_plant = ctrl.model is plant_model
        if reference is not None:  # row k of the reference, with its rate (eq. 10's feed-forward)
            tgt = Target(reference[0][k, :3], reference[0][k, 3:], reference[1][k])
        if plant is None:
            chi_m, dchi_m = chi, dchi
        else:
            chi_m, dchi_m = plant.measure(k, chi, dchi)
        meas_log["chi_measured"][k] = chi_m
        meas_log["dchi_measured"][k] = dchi_m
        out = ctrl.step(chi_m, dchi_m, target=tgt)
        st = ctrl.state
        for buf, row in per_period:
            buf[k] = row(chi, dchi, out, st)
        c = out.commands
        cmd_log[k] = c
        if rotors is not None:
            # a controller with rotor outputs (the firmware's ctrl_step_rotors) brings its allocation
            alloc = getattr(out, "allocation", None) or allocate(
                rotors, c[:4], known=plant.known(k) if plant is not None else None)
            if f_rot is None:
                f_rot = alloc.thrust.copy()
            f_rot = np.where(lagged, f_rot, alloc.thrust)  # no lag: the thrust is its command
            eff = plant.effectiveness(k) if plant is not None else None  # rotor faults: the share each produces
            f_out = f_rot if eff is None else eff * f_rot
            rlog["rotor_thrust"][k] = f_out
            rlog["rotor_thrust_cmd"][k] = alloc.thrust
            rlog["rotor_saturation"][k] = alloc.saturated
            rlog["achieved_wrench"][k] = rotors.wrench_matrix @ f_out
        if out.status:  # as the C rollout (stop input_refused): the row holds the safe command
            status, rows = "diverged", k + 1
            divergence = (f"t = {t_log[k]:.4f} s: the controller refused its input "
                          f"({CTRL_STATUS_NAMES.get(out.status, out.status)}: state or target outside its bounds)")
            break
        if progress is not None and k % report_every == 0:
            progress(k / N)
        if k == N - 1:
            break
        if not math.isfinite(sum(c.tolist())):
            status, rows = "diverged", k + 1
            divergence = f"t = {t_log[k]:.4f} s: non-finite control command"
            break

        if rotors is None and plant is None:
            def accel(x, v, c=c, fd=fd, im=im):
                return fd(x, v, im(x) @ c)

            # The controller already solved ddchi at this state under these commands
            # (the kdd loop): it is the first stage of the first step.
            chi, dchi = step_fn(accel, (chi, dchi), h=h, a0=out.ddchi if ctrl_knows_plant else None)
            for _ in range(every - 1):
                chi, dchi = step_fn(accel, (chi, dchi), h=h)
        elif plant is not None and rotors is not None:
            # rotors under conditions: the rotor wrench W (eff f) enters as the commands [fz, mx, my, mz]
            # plus a body force along x_B, y_B, beside the external wrench (the C's rotor_stage_fd)
            c_plant, dchi = plant.plant_commands(k, chi, dchi, c)
            fc, tj, nq, Wr = alloc.thrust, c_plant[4:], 6 + n, rotors.wrench_matrix

            def accel(x, v, fc=fc, tj=tj, k=k, eff=eff):
                f = v[nq:]
                wr = Wr @ (f if eff is None else eff * f)
                extra = np.array([wr[0], wr[1], 0.0, 0.0, 0.0, 0.0])
                a = plant.accel(k, x[:nq], v[:nq], np.concatenate((wr[2:], tj)), extra)
                return np.concatenate((a, (fc - f) * inv_tau))

            for _ in range(every):
                X, V = step_fn(accel, (np.concatenate((chi, np.zeros(nr))), np.concatenate((dchi, f_rot))), h=h)
                chi, dchi = X[:nq], V[:nq]
                f_rot = np.minimum(np.maximum(V[nq:], f_lo), f_hi)
        elif plant is not None:
            # the controller's ddchi is its model's (still air, the measured state), not the plant's
            c_plant, dchi = plant.plant_commands(k, chi, dchi, c)

            def accel(x, v, c=c_plant, k=k):
                return plant.accel(k, x, v, c)

            for _ in range(every):
                chi, dchi = step_fn(accel, (chi, dchi), h=h)
        else:
            # The rotor thrusts ride in the integrator's rate vector (their integral, unused, in the
            # position vector), so every registered integrator advances them with the body, stage by stage.
            fc, tj, nq = alloc.thrust, c[4:], 6 + n

            def accel(x, v, fc=fc, tj=tj, fd=fd, rgf=rgf):
                f = v[nq:]
                return np.concatenate((fd(x[:nq], v[:nq], rgf(x[:nq], f, tj)), (fc - f) * inv_tau))

            for _ in range(every):
                X, V = step_fn(accel, (np.concatenate((chi, np.zeros(nr))), np.concatenate((dchi, f_rot))), h=h)
                chi, dchi = X[:nq], V[:nq]
                f_rot = np.minimum(np.maximum(V[nq:], f_lo), f_hi)
        why = check_state(chi, dchi, names)
        if why is not None:
            status, rows = "diverged", k + 1
            divergence = f"t = {t_log[k] + Tc:.4f} s: {why}"
            break

    logs.update(meas_log)
    logs = {name: a[:rows].copy() for name, a in logs.items()}
    logs["t"] = t_log[:rows].copy()
    logs.update(model.actuator.split(cmd_log[:rows], n))
    ee_pos = np.empty((rows, 3))
    ee_eul = np.empty((rows, 3))
    for k in range(rows):
        p, R = model.ee_pose(logs["chi"][k])
        ee_pos[k] = p
        ee_eul[k] = matrix_to_euler_zyx(R)
    logs["ee_pos"], logs["ee_euler"] = ee_pos, ee_eul
    if progress is not None:
        progress(1.0)
    res = make_result(model, cfg, scn, tgt, logs=logs, rows=rows, status=status, divergence=divergence,
                      final_state=ctrl.state.copy(), reference=reference, trajectory=traj,
                      events=tuple(ev for _, ev in event_periods))
    if rotors is not None:
        res.actuation = "rotors"
        for name, a in rlog.items():
            setattr(res, name, a[:rows].copy())
        res.rotor_speed = rotors.speeds(res.rotor_thrust)
        res.rotor_limits = (rotors.thrust_min.copy(), rotors.thrust_max.copy())
    res.wall_time = time.perf_counter() - t_start
    return res


