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

import functools
import math
import time
import warnings
from typing import Callable

import numpy as np

from amv_codegen.spec.config import ConfigError, ControllerOptions, Limits
from amv_codegen.laws.hierarchy import HierarchicalController, Target
from amv_codegen.contract import layouts
from amv_codegen.spec.integrators import get_integrator
import amv_codegen.sim.compiled_loop as compiled_loop
from amv_codegen.sim.conditions import PlantConditions, prepare
from amv_codegen.sim.plants import plant_for
from amv_codegen.laws.rotations import (FREEFLYER_GROUP, MIN_COS_PITCH_REUSE, freeflyer_accel_from_zyx, matrix_to_euler_zyx,
                                        zyx_from_freeflyer)
from amv_codegen.sim.result import (Result, check_freeflyer_state, check_state, freeflyer_ee_pose, make_result,
                                    state_names)
from amv_codegen.sim.runspec import (RunSpec, build_run_spec, initial_state, override, resolve_config, resolve_target)

__all__ = ["run", "run_spec"]

#: controller status code -> name (contract/layouts.CTRL_STATUS), for the divergence message
CTRL_STATUS_NAMES = {code: name for name, code, _ in layouts.CTRL_STATUS}


# --------------------------------------------------------------------------- inputs
# (one home: sim/runspec.py; these names stay for the callers that used them from here)
_resolve_config, _override, _target, _initial_state = resolve_config, override, resolve_target, initial_state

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
    coordinates: str | None = None,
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
        Wind, drag, sensing, the rotor plant's motors and faults (docs/conditions.md): a
        :class:`~amv_codegen.spec.conditions.Conditions`, or a mapping of the scenario file's
        sections (``{"wind": {"kind": "dryden", ...}, "drag": {...}, "sensing": {...},
        "motor": {"time_constant": 0.05}, "fault": [{...}]}``; ``motor``: s, every rotor's time
        constant, rotor actuation only) merged over the scenario's.  Default the scenario's (off unless its
        file has them): the ideal loop, bit for bit.  They combine with a ``trajectory`` and
        ``events`` in both loops, on either actuation.
    coordinates : {"zyx", "freeflyer"}, optional
        The base coordinates the plant integrates; default the model file's ``[base] coordinates``.
        ``"freeflyer"``: ``(q, v)`` on SE(3) x R^n (Pinocchio's FreeFlyer: position, quaternion, body
        twist) with each integrator's Lie-group form (RKMK4 for ``"rk4"``), any attitude; the controller
        measures the ZYX view of the state (``laws.rotations.zyx_from_freeflyer``) and the result
        holds ``q``, ``v`` beside it.  Still air only.

    Returns
    -------
    Result
        No files are written.

    Raises
    ------
    ConfigError
        Invalid scenario, gains, limits, options or overrides.
    """
    spec = build_run_spec(scenario, model=model, duration=duration, dt=dt, integrator=integrator, target=target,
                          trajectory=trajectory, events=events, gains=gains, limits=limits, options=options,
                          actuation=actuation, conditions=conditions, coordinates=coordinates)
    return run_spec(spec, backend=backend, progress=progress, controller_factory=controller_factory)


def run_spec(spec: RunSpec, *, backend: str = "c", progress: Callable[[float], None] | None = None,
             controller_factory: Callable | None = None) -> Result:
    """Fly a :class:`~amv_codegen.sim.runspec.RunSpec` on ``backend`` (``"c"`` or ``"python"``): what :func:`run` does
    once its arguments are resolved (see there for ``progress`` and ``controller_factory``).

    Raises
    ------
    ConfigError
        A backend that cannot fly the spec (a controller_factory or an unknown payload in C).
    """
    model, cfg, scn = spec.model, spec.config, spec.scenario
    n = int(model.n_joints)
    if backend not in ("c", "python"):
        raise ConfigError("<arguments>", "backend", backend, "expected 'c' or 'python'")
    if controller_factory is not None and backend != "python":
        raise ConfigError("<arguments>", "backend", backend, "a controller_factory is flown by the Python loop: use backend='python'")
    if spec.events and controller_factory is not None:
        raise ConfigError("<arguments>", "controller_factory", controller_factory,
                          "payload events fly the built-in controller (its state carries over a payload change)")
    if backend == "c" and any(not ev.known for _, ev in spec.events):
        raise ConfigError(spec.events[0][1].source or "<arguments>", "event.known", False,
                          "an event the controller does not know (known = false) is flown by the Python loop: "
                          "use backend='python' (--backend python); the C rollout shares the plant's parameters")
    nr = int(getattr(model, "rotor_count", 0))
    # the C loop flies the rows of the random arrays already drawn while a thread draws the rest
    prep = prepare(cfg.conditions, n_periods=scn.n_periods, control_period=scn.control_period, n_joints=n,
                   source=spec.source, rotors=getattr(model.spec, "rotors", ()) if nr else (),
                   rotor_actuation=spec.actuation == "rotors", background=backend == "c" and compiled_loop.available(model))
    try:
        return _run_prepared(spec, prep, backend=backend, progress=progress, controller_factory=controller_factory)
    finally:
        if prep is not None:
            prep.close()


def _run_prepared(spec: RunSpec, prep, *, backend, progress, controller_factory):
    """:func:`run` once its inputs are resolved and its conditions prepared."""
    model, cfg, scn, tgt = spec.model, spec.config, spec.scenario, spec.target
    chi, dchi, actuation = spec.chi0, spec.dchi0, spec.actuation
    reference, traj, event_periods = spec.reference, spec.trajectory, spec.events
    n = int(model.n_joints)
    freeflyer = spec.coordinates == "freeflyer"
    if backend == "c":
        if compiled_loop.available(model):
            loop = compiled_loop.load_loop(model)
            if freeflyer and not loop.has_freeflyer:
                warnings.warn(f"{model.directory}: the C rollout has no free-flyer base: using the Python loop",
                              RuntimeWarning, stacklevel=2)
            elif actuation == "ideal" or loop.has_rotor_plant:
                return compiled_loop.run_compiled(spec, progress=progress, loop=loop, conditions=prep)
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
    integ = get_integrator(scn.integrator)
    step_fn = integ.step
    if freeflyer:  # (q, v) on SE(3) x R^n with the integrator's Lie-group form
        step_fn = functools.partial(integ.lie_step, group=FREEFLYER_GROUP)
        q, v = spec.q0.copy(), spec.v0.copy()
        q_log, v_log = np.zeros((N, 7 + n)), np.zeros((N, 6 + n))
    plant_model = model  # the model the integrator flies; payload events replace it (and the controller's, if known)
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
    env = PlantConditions(model, prep) if prep is not None else None  # real conditions, or still air
    plant = plant_for(actuation, model, env, n_periods=N)

    status, divergence = "ok", None
    rows = N
    report_every = max(1, N // 200)
    for k in range(N):
        while pending and pending[0][0] == k:  # a grasp or release: the plant (and the controller) change here
            ev = pending.pop(0)[1]
            plant_model = model.with_payload(ev.payload_mass, ev.payload_com)
            plant.set_model(plant_model)
            if ev.known:
                st = ctrl.state
                ctrl = factory(plant_model, cfg.gains, dt=scn.control_period, limits=cfg.limits, options=cfg.options)
                ctrl.state = st
            ctrl_knows_plant = ctrl.model is plant_model
        if reference is not None:  # row k of the reference, with its rate (eq. 10's feed-forward)
            tgt = Target(reference[0][k, :3], reference[0][k, 3:], reference[1][k])
        if env is None:
            chi_m, dchi_m = chi, dchi
        else:
            chi_m, dchi_m = env.measure(k, chi, dchi)
        meas_log["chi_measured"][k] = chi_m
        meas_log["dchi_measured"][k] = dchi_m
        out = ctrl.step(chi_m, dchi_m, target=tgt)
        st = ctrl.state
        if freeflyer:
            q_log[k], v_log[k] = q, v
        for buf, row in per_period:
            buf[k] = row(chi, dchi, out, st)
        c = out.commands
        cmd_log[k] = c
        # a controller with rotor outputs (the firmware's ctrl_step_rotors) brings its allocation
        plant.command(k, c, allocation=getattr(out, "allocation", None))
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

        if freeflyer:
            # the free-flyer base: every step on the group, then the ZYX view the controller measures
            accel = plant.period_freeflyer(k, q, v, c)
            # the controller's ddchi as the first stage where the Euler rates are well conditioned (as the C)
            a0 = None
            if ctrl_knows_plant and plant.reuses_controller_accel and abs(math.cos(chi[4])) >= MIN_COS_PITCH_REUSE:
                a0 = freeflyer_accel_from_zyx(q, v, chi, dchi, out.ddchi)
            for j in range(every):
                q, v = plant.unpack(*step_fn(accel, plant.pack(q, v), h=h, a0=a0 if j == 0 else None))
            chi, dchi = zyx_from_freeflyer(q, v, near=chi)
            why = check_freeflyer_state(q, v)
        else:
            # one integration path over the plant: every integrator step of the period with the command held
            accel, dchi = plant.period(k, chi, dchi, c)
            # The controller already solved ddchi at this state under these commands (the kdd loop): the
            # first stage of the first step, when it is the plant's.
            a0 = out.ddchi if ctrl_knows_plant and plant.reuses_controller_accel else None
            for j in range(every):
                x, w = step_fn(accel, plant.pack(chi, dchi), h=h, a0=a0 if j == 0 else None)
                chi, dchi = plant.unpack(x, w)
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
    if freeflyer:  # near pitch +-90 deg the pose from q (as the compiled loop)
        freeflyer_ee_pose(model, logs["chi"], q_log[:rows], ee_pos, ee_eul)
    logs["ee_pos"], logs["ee_euler"] = ee_pos, ee_eul
    if progress is not None:
        progress(1.0)
    res = make_result(model, cfg, scn, tgt, logs=logs, rows=rows, status=status, divergence=divergence,
                      final_state=ctrl.state.copy(), reference=reference, trajectory=traj,
                      events=tuple(ev for _, ev in event_periods))
    plant.finish(res, rows)
    res.coordinates = spec.coordinates
    if freeflyer:
        res.q, res.v = q_log[:rows].copy(), v_log[:rows].copy()
    res.wall_time = time.perf_counter() - t_start
    return res


