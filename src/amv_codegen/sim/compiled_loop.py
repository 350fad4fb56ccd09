"""The closed loop run inside the generated C: one call for a whole simulation.

:func:`run_compiled` is what :func:`amv_codegen.sim.run` uses with
``backend="c"`` (the default): it packs the run's inputs
(:func:`prepare_run`), calls the compiled rollout of
:mod:`amv_codegen.runtime.loop` (controller + integrator + log in C) and
builds the same :class:`~amv_codegen.sim.result.Result` as the Python loop.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from amv_codegen.contract.constants import MAX_ABS_COORDINATE, MAX_ABS_RATE
from amv_codegen.contract import layouts
from amv_codegen.runtime.compiled import find_compiler
from amv_codegen.runtime.loop import (
    CompiledLoop,
    available,
    controller_state,
    load_loop,
    pack_params,
    pack_reference,
    pack_rollout_config,
    pack_target,
)
from amv_codegen.sim.plants import plant_for
from amv_codegen.sim.result import check_freeflyer_state, check_state, freeflyer_ee_pose, make_result, state_names
from amv_codegen.sim.runspec import RunSpec

__all__ = ["available", "prepare_run", "pack_spec", "run_compiled", "warn_unavailable"]


def prepare_run(loop, model, gains, scn, chi0, dchi0, *, limits=None, options=None,
                m_total: float | None = None, plant: str = "ideal", q0=None, v0=None) -> tuple:
    """The packed inputs of one rollout: ``(params, config, sim0, n_periods)``.

    ``params`` from the gains, limits and options (``m_total`` overrides the
    controller's gravity feed-forward mass), ``config`` from the scenario's
    step, integrator and horizon and the ``plant`` flown, ``sim0`` the state at ``chi0, dchi0`` with
    the controller reset there, followed by the plant's own state before its first period (zeros).
    ``q0, v0``: the free-flyer base's initial state (``chi0, dchi0`` its ZYX view); None: ZYX coordinates.
    """
    n = int(model.n_joints)
    freeflyer = q0 is not None
    if not freeflyer:  # unused by the ZYX plant: the identity at the origin
        q0, v0 = np.concatenate((np.zeros(6), [1.0], np.zeros(n))), np.zeros(6 + n)
    N = scn.n_periods
    params = pack_params(model, gains, dt=scn.control_period, limits=limits, options=options)
    if m_total is not None:
        params[loop.params_layout.offsets["m_total"]] = float(m_total)
    config = pack_rollout_config(dt=scn.dt, control_every=scn.control_every, integrator=scn.integrator, n_periods=N,
                                 max_abs_coordinate=MAX_ABS_COORDINATE, max_abs_rate=MAX_ABS_RATE, plant=plant,
                                 coordinates="freeflyer" if freeflyer else "zyx")
    chi0 = np.ascontiguousarray(chi0, dtype=float)
    sim0 = np.concatenate((chi0, np.asarray(dchi0, dtype=float), loop.ctrl_reset(params, chi0), [0.0],
                           np.asarray(q0, dtype=float), np.asarray(v0, dtype=float),
                           np.zeros(loop.plant_state_layout(plant).size)))
    return params, config, sim0, N


def pack_spec(loop, spec: RunSpec) -> tuple:
    """:func:`prepare_run` of a :class:`~amv_codegen.sim.runspec.RunSpec`: ``(params, config, sim0, n_periods)``."""
    return prepare_run(loop, spec.model, spec.config.gains, spec.scenario, spec.chi0, spec.dchi0,
                       limits=spec.config.limits, options=spec.config.options, plant=spec.actuation,
                       q0=spec.q0, v0=spec.v0)


def run_compiled(spec: RunSpec, *, progress=None, loop: CompiledLoop | None = None, conditions=None):
    """The loop of :func:`amv_codegen.sim.core.run` in C; returns the same :class:`~amv_codegen.sim.result.Result`.

    Parameters
    ----------
    spec : RunSpec
        The run (:func:`~amv_codegen.sim.runspec.build_run_spec`): model, configuration, scenario after its
        overrides, target or reference (period ``k`` flies row ``k``), payload events (the rollout pauses
        before each and continues with the parameters of the model carrying the new payload: controller
        and plant share them, the event must be ``known``), initial state and the plant
        (``spec.actuation``; ``"rotors"`` needs :attr:`CompiledLoop.has_rotor_plant`: the rotors' constants
        are the generated ones, a payload changes the parameters only).
    progress : callable, optional
        ``progress(fraction)``; the run is then split into about 200 calls.
    loop : CompiledLoop, optional
        Default :func:`load_loop` of ``spec.model``.
    conditions : PreparedConditions, optional
        The run's wind, drag, sensing and fault arrays (:func:`amv_codegen.sim.conditions.prepare` of
        ``spec.conditions``); None flies the loop without them.  The arrays are indexed by the global
        period, the delay ring carries over the pauses.

    Returns
    -------
    Result

    Raises
    ------
    RuntimeError
        The C reported a numerical failure or a bad argument (a bug).
    """
    model, cfg, scn, tgt = spec.model, spec.config, spec.scenario, spec.target
    chi0, dchi0, reference, trajectory, events = spec.chi0, spec.dchi0, spec.reference, spec.trajectory, spec.events
    loop = loop if loop is not None else load_loop(model)
    n = int(model.n_joints)
    Tc = scn.control_period
    t_start = time.perf_counter()
    plant = spec.actuation
    params, config, sim, N = pack_spec(loop, spec)
    # the conditions' arrays (and the delay's ring buffer) live across the calls of a split run
    cond = conditions.c_arguments(loop.nq) if conditions is not None else None
    ref = None if reference is None else pack_reference(*reference)
    target = pack_target(tgt)
    log = loop.new_log(N, plant, spec.coordinates)

    def fly(rows):
        return loop.rollout(params, config, target, sim, log, rows, reference=ref, conditions=cond)

    k_off = loop.sim_layout.offsets["k"]
    # the periods between payload events, each flown with its payload's parameters
    stages = [(N, None)]
    for k_ev, ev in reversed(list(events)):
        if not ev.known:
            raise ValueError("an event unknown to the controller cannot be flown by the compiled loop")
        stages.insert(0, (k_ev, None))
        stages[1] = (stages[1][0], ev)
    chunk = N if progress is None else max(1, N // 200)
    reason = "paused"
    for k_end, ev in stages:
        if ev is not None:
            pm = model.with_payload(ev.payload_mass, ev.payload_com)
            params[:] = pack_params(pm, cfg.gains, dt=scn.control_period, limits=cfg.limits, options=cfg.options)
        while reason == "paused" and int(sim[k_off]) < k_end:
            k = int(sim[k_off])
            if progress is not None:
                progress(k / N)
            rows = min(chunk, k_end - k)
            if conditions is not None:  # only the rows of the random arrays already drawn (prepare(background=True))
                rows = min(rows, conditions.rows_ready(k + 1) - k)
            reason = fly(rows)
        if reason != "paused":
            break
    if reason in ("numerical_error", "bad_argument") or reason.startswith("unknown"):
        raise RuntimeError(f"the compiled closed loop stopped: {reason}")
    rows = int(sim[k_off])
    st = loop.sim_layout.unpack(sim[:loop.sim_layout.size])
    status, divergence = "ok", None
    if reason != "done":
        status = "diverged"
        t_last = float(log["t"][rows - 1])
        if reason == "nonfinite_command":
            divergence = f"t = {t_last:.4f} s: non-finite control command"
        elif reason == "input_refused":
            divergence = f"t = {t_last:.4f} s: the controller refused its input (state or target outside its bounds)"
        else:
            why = (check_freeflyer_state(st["q"], st["v"]) if spec.coordinates == "freeflyer"
                   else check_state(st["chi"], st["dchi"], state_names(n))) or reason.replace("_", " ")
            divergence = f"t = {t_last + Tc:.4f} s: {why}"

    def take(name):
        # the buffers belong to this run: a finished run hands them over, a stopped one is trimmed
        a = log[name]
        return a if rows == a.shape[0] else a[:rows].copy()

    if progress is not None:
        progress(1.0)
    plant_logs = [f.name for f in loop.plant_log_fields[plant]]
    ff_logs = {name: take(name) for name in layouts.FREEFLYER_ONLY_LOG_FIELDS if name in log}
    if ff_logs:  # near pitch +-90 deg the end-effector pose from q (the errors follow in make_result)
        freeflyer_ee_pose(model, log["chi"][:rows], ff_logs["q"], log["ee_pos"], log["ee_euler"])
    res = make_result(model, cfg, scn, tgt, logs={name: take(name) for name in log if name not in plant_logs},
                      rows=rows, status=status,
                      divergence=divergence, final_state=controller_state(st), reference=reference,
                      trajectory=trajectory, events=tuple(ev for _, ev in events))
    plant_for(plant, model, n_periods=0).finish(res, rows, logs={name: log[name] for name in plant_logs})
    res.coordinates = spec.coordinates
    if ff_logs:
        res.q, res.v = ff_logs["q"], ff_logs["v"]
    res.wall_time = time.perf_counter() - t_start
    return res


def take_from(a: np.ndarray, rows: int) -> np.ndarray:
    """``a``'s first ``rows`` rows: the buffer itself when it is full, else a trimmed copy."""
    return a if rows == a.shape[0] else a[:rows].copy()


def warn_unavailable(model) -> None:
    why = "no C compiler found" if find_compiler() is None else f"{model.directory} has no controller/rollout C (run `make derive`)"
    warnings.warn(f"backend='c' unavailable ({why}); using the Python loop", RuntimeWarning, stacklevel=3)
