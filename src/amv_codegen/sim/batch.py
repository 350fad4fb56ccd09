"""Many closed-loop runs in one call, spread over the cores: :func:`run_batch`.

Every scenario is prepared exactly as :func:`amv_codegen.sim.run` prepares
one (same checks, same packed parameters, target and initial state), then all
of them are handed to ``csrc/batch.c``, which calls the generated
``amv_<model>_rollout_packed`` once per scenario from a pool of POSIX threads
(the GIL is released for the whole batch).  Each scenario owns its state row
and log buffers; the generated kernels run with ``mem = 0`` and stack work
arrays, and keep no writable static data, so the results are bit for bit those
of running the scenarios one after the other with ``sim.run(backend="c")``
(see ``csrc/batch.c`` and ``tests/test_batch.py``).  Runs given a trajectory or real
conditions (``trajectories=``, ``conditions=``, or their scenario's ``[trajectory]`` and
``[wind]``/``[drag]``/``[sensing]``/``[[fault]]``) pass the same entry point
each its own sampled reference and conditions arrays (``tests/test_combinations.py``).

By default only the final state of each run is kept (a full log of 1000 runs
of 10 s at 1 kHz would take ~3 GB); ``log=("ee_pos_err", ...)`` keeps full-rate
logs of the named arrays, in the vocabulary of ``Result`` and ``log.npz``
(:data:`amv_codegen.contract.layouts.LOG_ARRAYS`: ``saturated`` is a bool,
``ee_pos_err`` and ``ee_euler_err`` are derived from the logged EE pose), and
:meth:`BatchResult.settling_time` gives every run's settling time from them.
"""

from __future__ import annotations

import ctypes
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.runtime.loop import load_loop, pack_reference, pack_target
from amv_codegen.runtime.model import load_model
import amv_codegen.sim.compiled_loop as compiled_loop
from amv_codegen.sim.conditions import C_ARRAYS, prepare
from amv_codegen.spec.conditions import Conditions
from amv_codegen.spec.config import ConfigError
from amv_codegen.spec.trajectory import Trajectory
from amv_codegen.sim.runspec import (RunSpec, check_per_joint, initial_state, override, resolve_actuation,
                                     resolve_conditions, resolve_config, resolve_target, resolve_trajectory,
                                     sample_reference)
from amv_codegen.runtime.compiled import CSRC, compile_library
from amv_codegen.laws.rotations import wrap_angle

__all__ = ["BatchResult", "run_batch", "run_specs", "batch_library"]

#: Most POSIX threads a batch starts (more than the cores only adds switching; the C pool allocates one
#: work area per thread).
MAX_THREADS = 1024

#: Largest log a batch allocates without complaint, bytes.
MAX_LOG_BYTES = 4 * 2**30

_BATCH_LIB: list = []
_SCENARIO_KEYS = ("scenario", "target", "gains", "limits", "options", "duration", "dt", "integrator", "payload",
                  "trajectory", "conditions", "inertial")


def batch_library() -> ctypes.CDLL:
    """``csrc/batch.c`` compiled (``-O3 -pthread``, cached) and bound; RuntimeError without a C compiler."""
    if _BATCH_LIB:
        return _BATCH_LIB[0]
    path = compile_library([CSRC / "batch.c"], tag="batch", extra_flags=("-pthread",))
    if path is None:
        raise RuntimeError("run_batch needs a C compiler (set CC or install gcc)")
    lib = ctypes.CDLL(str(path))
    vp, lg = ctypes.c_void_p, ctypes.c_long
    g = lib.amv_batch_rollout
    g.restype = ctypes.c_int
    g.argtypes = [vp, lg, ctypes.c_int, vp, lg, lg, vp, lg, vp, lg, vp, vp, vp, vp, lg, vp, lg, lg, vp, lg, lg, vp]
    _BATCH_LIB.append(lib)
    return lib


@dataclass
class BatchResult:
    """What :func:`run_batch` returns; index ``i`` is the ``i``-th scenario.

    Attributes
    ----------
    status : list of str
        ``"ok"`` or ``"diverged"``.
    stop_reason : list of str
        The rollout's stop code name (:data:`amv_codegen.contract.layouts.STOP_REASONS`): ``"done"`` when ok.
    rows : ndarray of int, shape (N,)
        Log rows (control periods) each run wrote, the initial one included.
    t_final : ndarray, shape (N,)
        Time of the last written row, s.
    chi, dchi : ndarray, shape (N, nq)
        Final state (at ``t_final`` when ok; the diverged state otherwise).
    ee_pos, ee_pos_err : ndarray, shape (N, 3)
        End-effector position of the final state and ``target - ee_pos``, m.
    targets : ndarray, shape (N, 6)
        ``[x, y, z, yaw, pitch, roll]`` of each run; for a run on a trajectory, its reference at
        the run's last row (``ee_pos_err`` is against it, as ``Result.ee_pos_err[-1]``).
    logs : dict
        ``{name: ndarray (N, max_rows[, cols])}`` for the arrays asked with
        ``log`` (names, units and types as the ``Result`` attributes of
        :data:`amv_codegen.contract.layouts.LOG_ARRAYS`); row ``k`` of run
        ``i`` is valid for ``k < rows[i]`` (the rows past it are zero).
    control_period : ndarray, shape (N,)
        Each run's control period ``Tc``, s; row ``k`` is at ``t = k * Tc``
        (the same float as ``Result.t[k]``).
    threads : int
        Threads used.
    wall_time : float
        Seconds spent in the C batch call.
    actuation : str
        ``"ideal"`` or ``"rotors"``.
    rotor_thrust : ndarray, shape (N, nr), or None
        Rotor thrusts produced at the last row, N, as ``sim.run``'s ``rotor_thrust[-1]`` for a run
        that finished or was refused (rotor runs; no per-period rotor log in a batch).  A diverged
        run stops after the step that diverged: its entry holds the motors' thrusts after that step.
    """

    status: list
    stop_reason: list
    rows: np.ndarray
    t_final: np.ndarray
    chi: np.ndarray
    dchi: np.ndarray
    ee_pos: np.ndarray
    ee_pos_err: np.ndarray
    targets: np.ndarray
    logs: dict = field(default_factory=dict)
    control_period: np.ndarray = field(default_factory=lambda: np.zeros(0))
    threads: int = 1
    wall_time: float = 0.0
    actuation: str = "ideal"
    rotor_thrust: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.status)

    @property
    def n_ok(self) -> int:
        return sum(s == "ok" for s in self.status)

    @property
    def ee_pos_err_norm(self) -> np.ndarray:
        """``|target - p_e|`` of the final state, m, shape (N,)."""
        return np.linalg.norm(self.ee_pos_err, axis=1)

    def settling_time(self, threshold: float) -> np.ndarray:
        """Each run's time after which ``||ee_pos_err||`` stays below ``threshold`` (m) to its end.

        The definition of :func:`amv_codegen.sim.result.settling_time` (and
        ``Result.settling_time``), over each run's valid rows, vectorised: ``t``
        of the first row of the final stretch of rows below the threshold; a
        NaN error counts as not below.

        Parameters
        ----------
        threshold : float
            m.

        Returns
        -------
        numpy.ndarray, shape (N,)
            s; NaN for a run whose last row is not below the threshold (where
            ``Result.settling_time`` says None), e.g. a diverged one.

        Raises
        ------
        ValueError
            The batch did not log ``ee_pos_err`` (``run_batch(..., log=("ee_pos_err",))``).
        """
        if "ee_pos_err" not in self.logs:
            raise ValueError('settling_time needs the EE error log: run_batch(..., log=("ee_pos_err",))')
        err = self.logs["ee_pos_err"]
        max_rows = err.shape[1]
        k = np.arange(max_rows)
        valid = k[None, :] < self.rows[:, None]
        above = ~(np.linalg.norm(err, axis=2) < threshold) & valid
        # last row that is not below the threshold, -1 when every valid row is below
        any_above = above.any(axis=1)
        last_above = np.where(any_above, max_rows - 1 - np.argmax(above[:, ::-1], axis=1), -1)
        settled = (self.rows > 0) & (last_above < self.rows - 1)
        first = np.where(settled, last_above + 1, 0)
        return np.where(settled, first * self.control_period, np.nan)


def run_specs(scenarios, *, model, actuation: str | None = None) -> list[RunSpec]:
    """The :class:`~amv_codegen.sim.runspec.RunSpec` of each entry of ``scenarios`` (what :func:`run_batch` takes:
    a scenario, a dict of per-run settings or a RunSpec), the settings runs share resolved once.

    What a sweep chunk flies (:func:`amv_codegen.sweep.chunk.run_chunk`): ``run_batch(run_specs(...))``.

    Raises
    ------
    ConfigError
        A run's settings are invalid (the field names the run: ``runs[<i>].<field>``).
    ValueError
        A dict with an unknown key.
    """
    if model is None or isinstance(model, (str, Path)):
        model = load_model(model)
    actuation = resolve_actuation(model, actuation)
    resolved, references, configs, out = {}, {}, {}, []
    for i, item in enumerate(_as_list("scenarios", scenarios)):
        try:
            if isinstance(item, RunSpec):
                out.append(item)
                continue
            if isinstance(item, dict):
                unknown = set(item) - set(_SCENARIO_KEYS)
                if unknown:
                    raise ValueError(f"scenarios[{i}]: unknown key(s) {sorted(unknown)} (allowed: {', '.join(_SCENARIO_KEYS)})")
                kw = dict(item)
            else:
                kw = {"scenario": item}
            out.append(_run_spec(model, kw, actuation, resolved, references, configs))
        except ConfigError as exc:  # name the run: "runs[3].scenario.q0" in the batch's one line
            raise ConfigError(exc.path, f"runs[{i}].{exc.field}", exc.value, exc.problem) from None
    return out


def _run_spec(model, kw: dict, actuation: str, resolved: dict, references: dict, configs: dict) -> RunSpec:
    """The :class:`~amv_codegen.sim.runspec.RunSpec` of one scenario dict of :func:`run_batch`.

    Runs that differ only in their target, trajectory or conditions share the validated settings: those
    are resolved once (the inputs are the caller's objects, alive for the whole call, so their ids are
    stable), and so are each trajectory's samples and each conditions' merge.
    """
    n = int(model.n_joints)
    key = tuple(id(kw.get(k)) for k in ("payload", "inertial", "scenario", "gains", "limits", "options", "duration",
                                         "dt", "integrator"))
    if key not in resolved:
        m_i = _inertial_model(_payload_model(model, kw.get("payload")), kw.get("inertial"))
        cfg = resolve_config(m_i, kw.get("scenario"), kw.get("gains"), kw.get("limits"), kw.get("options"))
        scn = override(cfg.scenario, duration=kw.get("duration"), dt=kw.get("dt"), integrator=kw.get("integrator"))
        src = cfg.source if cfg.source is not None else "<arguments>"
        if cfg.events:  # not silently flown without them
            raise ConfigError(src, "event", len(cfg.events),
                              "run_batch flies no payload events: run an [[event]] scenario with sim.run")
        chi0, dchi0 = initial_state(scn, n, src)
        check_per_joint(cfg, n, src)
        resolved[key] = (m_i, cfg, scn, src, chi0, dchi0)
    m_i, cfg, scn, src, chi0, dchi0 = resolved[key]
    traj_in = kw.get("trajectory")
    traj = resolve_trajectory(traj_in, cfg)
    if traj is not None and kw.get("target") is not None:
        raise ConfigError("<arguments>", "target", kw["target"], "give a target or a trajectory, not both")
    tgt = resolve_target(scn, kw.get("target"))
    reference = None
    if traj is not None:  # sampled once per distinct trajectory and horizon
        rkey = ("samples", id(traj_in) if traj_in is not None else None, key)
        if rkey not in references:
            references[rkey] = sample_reference(traj, scn)
        reference = references[rkey]
    cond_in = kw.get("conditions")
    ckey = (id(cond_in) if cond_in is not None else None, key)
    if ckey not in configs:
        configs[ckey] = resolve_conditions(cfg, cond_in)
    return RunSpec(model=m_i, config=configs[ckey], scenario=scn, target=tgt, chi0=chi0, dchi0=dchi0, source=src,
                   trajectory=traj, reference=reference, actuation=actuation)


def _payload_model(model, payload):
    if payload is None:
        return model
    arr = np.asarray(payload, dtype=float).reshape(-1)
    if arr.size == 1:
        return model.with_payload(float(arr[0]))
    if arr.size == 4:
        return model.with_payload(float(arr[0]), arr[1:])
    raise ValueError(f"payload: expected a mass or [mass, com_x, com_y, com_z], got {np.asarray(payload).tolist()}")


def _per_run(name: str, value, one_types: tuple, n: int | None) -> list | None:
    """``value`` as one entry per run: a list or tuple as given, a single ``one_types`` object for all."""
    if value is None:
        return None
    if isinstance(value, one_types):
        return None if n is None else [value] * n
    return _as_list(name, value)


def _inertial_model(model, inertial):
    """``model`` with the inertial parameters ``inertial`` (None: as it is); ConfigError for a baked model or a bad vector."""
    if inertial is None:
        return model
    if model.inertial is None:
        raise ConfigError("<arguments>", "inertial", "[...]",
                          f"model {model.name!r} ({model.directory}) was derived with baked inertial parameters: "
                          "derive it with --parametric-inertia")
    arr = np.asarray(inertial, dtype=float).reshape(-1)
    if arr.size != model.inertial.size or not np.all(np.isfinite(arr)):
        raise ConfigError("<arguments>", "inertial", np.asarray(inertial).tolist(),
                          f"expected {model.inertial.size} finite numbers (base [m, I6], per link [m, com3, I6])")
    return model.with_inertial(arr)


def _as_list(name: str, value) -> list | None:
    # A real list: it keeps every entry alive for the whole call (run_batch's cache is keyed by id()).
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return list(value)
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name}: expected a sequence with one entry per scenario, got {type(value).__name__}")
    return list(value)


def run_batch(
    scenarios=None,
    *,
    model=None,
    targets=None,
    gains=None,
    payloads=None,
    duration: float | None = None,
    dt: float | None = None,
    integrator: str | None = None,
    limits=None,
    options=None,
    threads: int | None = None,
    log=None,
    actuation: str | None = None,
    trajectories=None,
    conditions=None,
) -> BatchResult:
    """Run N closed-loop scenarios in C, spread over ``threads`` threads.

    Parameters
    ----------
    scenarios : sequence, optional
        One entry per run: a :class:`~amv_codegen.sim.runspec.RunSpec` (resolved already: :func:`run_specs`,
        :func:`~amv_codegen.sim.runspec.build_run_spec`), what :func:`amv_codegen.sim.run` takes as
        ``scenario`` (None, a Scenario, a SimConfig or a scenario file), or a
        dict of per-run settings with keys among ``scenario, target, gains,
        limits, options, duration, dt, integrator, payload, inertial``
        (``inertial``: the inertial parameters of a ``--parametric-inertia``
        model, as :meth:`~amv_codegen.runtime.model.Model.with_inertial` takes them).  When omitted,
        N is the length of ``targets`` / ``gains`` / ``payloads``.
    model : Model, str or Path, optional
        A model or the path of a generated model directory; default the bundled
        benchmark.  Payload variants share its library.
    targets, gains, payloads : sequence, optional
        Per-run EE targets (3 or 6 numbers, or Target), Gains (or gains
        files), payloads (a mass in kg, or ``[mass, com_x, com_y, com_z]``
        with the CoM in the end-effector frame); each of length N.  A key of
        a scenario dict wins over these.
    duration, dt, integrator, limits, options
        Common to all runs (as in :func:`~amv_codegen.sim.run`) unless a
        scenario dict sets them.
    threads : int, optional
        Default ``os.cpu_count()`` (never more than N).
    log : None, "all" or sequence of str, optional
        Arrays to keep at full rate, named as the ``Result`` attributes
        (:data:`amv_codegen.contract.layouts.LOG_ARRAYS`: ``t``, ``chi``, ...,
        ``ee_pos_err``, ``ee_euler_err``, ``dls_active``, ``saturated``); default
        none (final states only).  ``ee_pos_err`` is what
        :meth:`BatchResult.settling_time` needs.
    actuation : {"rotors", "ideal"}, optional
        As :func:`~amv_codegen.sim.run` (default ``"rotors"`` when the model has rotors), flown by
        the generated C rotor plant (``rollout_config.plant``); rotors other than the
        generated ones are refused.  No per-period rotor log: the final thrusts are in
        :attr:`BatchResult.rotor_thrust`.
    trajectories : sequence, or one Trajectory, mapping, str or Path, optional
        Per-run EE references, each what :func:`~amv_codegen.sim.run` takes as ``trajectory``
        (a Trajectory, a ``[trajectory]`` mapping, a CSV or TOML path; None: that run's set point
        or its scenario's ``[trajectory]``), or a single one for every run.  Not with a target
        for the same run.  Flown by the C reference rollout (the rotor plant's too).
    conditions : sequence, or one Conditions or mapping, optional
        Per-run real conditions (wind, drag, sensing, motors, faults; docs/conditions.md), each what
        :func:`~amv_codegen.sim.run` takes as ``conditions`` (merged over that run's scenario's),
        or a single one for every run; e.g. ``[{"wind": {...}, "sensing": {"seed": s}} for s in
        seeds]``, on the ideal or the rotor plant.  Every run is bit for bit ``sim.run`` of the
        same settings.  A scenario's ``[[event]]`` payload events are refused (use ``sim.run``).

    Returns
    -------
    BatchResult

    Raises
    ------
    ValueError
        No scenarios, sequences of different lengths, unknown keys or log
        fields, ``threads < 1``, or logs beyond :data:`MAX_LOG_BYTES`.
    ConfigError
        A scenario's settings are invalid (as :func:`~amv_codegen.sim.run`).
    RuntimeError
        No C compiler, no generated controller/rollout, or a numerical failure in C.
    """
    if model is None or isinstance(model, (str, Path)):
        model = load_model(model)
    one_traj = (Trajectory, Mapping, str, Path)
    one_cond = (Conditions, Mapping)
    lists = {"target": _as_list("targets", targets), "gains": _as_list("gains", gains),
             "payload": _as_list("payloads", payloads),
             "trajectory": _per_run("trajectories", trajectories, one_traj, None),
             "conditions": _per_run("conditions", conditions, one_cond, None)}
    scn_list = _as_list("scenarios", scenarios)
    lengths = {k: len(v) for k, v in lists.items() if v is not None}
    if scn_list is not None:
        lengths["scenarios"] = len(scn_list)
    if not lengths:
        raise ValueError("run_batch: give scenarios, targets, gains, payloads, trajectories or conditions "
                         "(one entry per run)")
    if len(set(lengths.values())) != 1:
        raise ValueError(f"run_batch: sequences of different lengths: {lengths}")
    N = next(iter(lengths.values()))
    # one trajectory or one set of conditions for all: the same object for every run
    lists["trajectory"] = _per_run("trajectories", trajectories, one_traj, N)
    lists["conditions"] = _per_run("conditions", conditions, one_cond, N)
    if N < 1:
        raise ValueError("run_batch: no scenarios")
    if threads is None:
        threads = os.cpu_count() or 1
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or not 1 <= threads <= MAX_THREADS:
        raise ValueError(f"threads must be an integer in [1, {MAX_THREADS}], got {threads!r}")
    if not compiled_loop.available(model):
        raise RuntimeError(f"run_batch needs a C compiler and the generated controller/rollout C in {model.directory}")
    loop = load_loop(model)
    n = int(model.n_joints)
    nq = 6 + n
    nr = int(getattr(model, "rotor_count", 0))
    actuation = resolve_actuation(model, actuation)
    if actuation == "rotors" and not loop.has_rotor_plant:
        raise ConfigError("<arguments>", "actuation", actuation,
                          "the batch runner flies rotors in C only, and this model's C has no rotor plant for them "
                          "(rotors other than the generated ones, or derived before rotors existed): use sim.run")
    rotors = actuation == "rotors"
    plant = actuation  # the plant of contract/layouts.PLANTS that the runs fly

    known = [a.name for a in layouts.LOG_ARRAYS]
    if log is None:
        wanted = []
    elif isinstance(log, str):
        if log != "all":
            raise ValueError(f"log: expected None, 'all' or a sequence of log array names, got {log!r}")
        wanted = list(known)
    else:
        wanted = list(dict.fromkeys(log))
        bad = [a for a in wanted if a not in known]
        if bad:
            hints = "".join(f"; the C log member {b!r} is the array {a.name!r}" for b in bad for a in layouts.LOG_ARRAYS
                            if a.field == b and a.name != b and not a.derived)
            raise ValueError(f"log: unknown array(s) {', '.join(map(repr, bad))} (allowed: {', '.join(known)}){hints}")
    # the C log members they are read from (a derived error from the EE pose it is computed from)
    fields = list(dict.fromkeys(layouts.log_array(a).field for a in wanted))
    names = [f.name for f in layouts.LOG_FIELDS]

    common = {"duration": duration, "dt": dt, "integrator": integrator, "limits": limits, "options": options}
    P, C, T, S, tgts, periods, Tcs = [], [], [], [], [], [], []
    REFS, CONDS = [], []  # per run: the packed reference or None, the conditions' C arguments or None
    resolved, references, prepared, configs, packed, specs = {}, {}, {}, {}, {}, []
    for i in range(N):
        try:
            item = None if scn_list is None else scn_list[i]
            kw = {k: v[i] for k, v in lists.items() if v is not None}
            if isinstance(item, dict):
                unknown = set(item) - set(_SCENARIO_KEYS)
                if unknown:
                    raise ValueError(f"scenarios[{i}]: unknown key(s) {sorted(unknown)} (allowed: {', '.join(_SCENARIO_KEYS)})")
                kw.update(item)
            elif item is not None:
                kw["scenario"] = item
            for k, v in common.items():
                kw.setdefault(k, v)
            # Runs that differ only in their target share the validated settings: resolve those once
            # (the inputs are the caller's objects, alive for the whole call, so their ids are stable).
            if isinstance(item, RunSpec):  # resolved already (a sweep chunk, a caller that built it)
                spec = item
                if spec.actuation != actuation:
                    raise ConfigError("<arguments>", "actuation", spec.actuation,
                                      f"every run of a batch flies one plant ({actuation!r} here)")
                if spec.events:  # not silently flown without them
                    raise ConfigError(spec.source, "event", len(spec.events),
                                      "run_batch flies no payload events: run an [[event]] scenario with sim.run")
            else:
                spec = _run_spec(model, kw, actuation, resolved, references, configs)
            specs.append(spec)  # alive for the whole call: the caches below are keyed by id()
            cfg, scn, src = spec.config, spec.scenario, spec.source
            pkey = tuple(id(x) for x in (spec.model, scn, cfg.gains, cfg.limits, cfg.options, spec.chi0, spec.dchi0))
            if pkey not in packed:
                packed[pkey] = compiled_loop.pack_spec(loop, spec)
            params, config_row, state0, n_periods = packed[pkey]
            tgt, ref = spec.target, None
            if spec.reference is not None:  # packed once per distinct sampled reference
                rkey = id(spec.reference)
                if rkey not in references:
                    references[rkey] = (pack_reference(*spec.reference), spec.reference[0])
                ref = references[rkey]
            ckey = (id(cfg.conditions), id(scn))
            if ckey not in prepared:
                prepared[ckey] = prepare(cfg.conditions, n_periods=scn.n_periods, control_period=scn.control_period,
                                         n_joints=n, source=src, rotors=getattr(model.spec, "rotors", ()) if nr else (),
                                         rotor_actuation=rotors)
            prep = prepared[ckey]
            REFS.append(ref)
            CONDS.append(None if prep is None else prep.c_arguments(nq))  # its own delay ring
            P.append(params)
            C.append(config_row)
            T.append(pack_target(tgt))
            S.append(state0)
            tgts.append(tgt.x_ed if ref is None else None)  # a trajectory's: its row at the run's end
            periods.append(n_periods)
            Tcs.append(scn.control_period)
        except ConfigError as exc:  # name the run: "runs[3].scenario.q0" in the batch's one line
            raise ConfigError(exc.path, f"runs[{i}].{exc.field}", exc.value, exc.problem) from None

    max_rows = max(periods)
    # the C buffers and the arrays derived from them in Python (the EE errors, 3 doubles a row each)
    row_bytes = layouts.log_row_bytes(n, fields) + sum(8 * layouts.log_array(a).cols for a in wanted if layouts.log_array(a).derived)
    one = loop.new_log(0)  # the log buffers' dtypes and columns
    # the references and conditions arrays the runs hold (shared ones counted once)
    held = {id(a): a.nbytes for r in REFS if r is not None for a in r}
    held.update({id(a): a.nbytes for c in CONDS if c is not None for a in c[1] if a is not None})
    need = row_bytes * max_rows * N + sum(held.values())
    if need > MAX_LOG_BYTES:
        raise ValueError(f"log: {need / 2**30:.1f} GiB of logs, references and conditions (limit "
                         f"{MAX_LOG_BYTES / 2**30:.0f} GiB); log fewer fields or run fewer/shorter scenarios per batch")

    def stack(rows):
        if all(r is rows[0] for r in rows[1:]) or all(np.array_equal(r, rows[0]) for r in rows[1:]):
            return np.ascontiguousarray(np.asarray(rows[0], dtype=float)[None, :]), 0  # shared by all scenarios
        return np.ascontiguousarray(np.vstack(rows), dtype=float), len(rows[0])

    params, p_stride = stack(P)
    config, c_stride = stack(C)
    target, t_stride = stack(T)
    sim = np.ascontiguousarray(np.vstack(S), dtype=float)  # [packed sim; the plant's state] per run

    log_count = loop.log_count  # the LOG_FIELDS' pointers, then the plant's (NULL: a batch keeps no plant log)
    ptrs = (ctypes.c_void_p * (N * log_count))()
    logs = {}
    if fields:
        for j, name in enumerate(names):
            if name not in fields:
                continue
            proto = one[name]
            arr = np.zeros((N, max_rows) + proto.shape[1:], dtype=proto.dtype)
            logs[name] = arr
            stride = arr.strides[0]
            base = arr.ctypes.data
            for i in range(N):
                ptrs[i * log_count + j] = base + i * stride
    status = np.zeros(N, dtype=np.intc)
    lib = batch_library()
    # per-run references and conditions; the arrays stay alive in REFS, CONDS
    ref_ptrs = (ctypes.c_void_p * N)(*[None if r is None else r[0].ctypes.data for r in REFS])
    ref_rows = np.array([0 if r is None else r[0].shape[0] for r in REFS], dtype=np.int_)
    scalars = [None if c is None else np.ascontiguousarray(c[0], dtype=float) for c in CONDS]
    scalar_ptrs = (ctypes.c_void_p * N)(*[None if a is None else a.ctypes.data for a in scalars])
    n_arr = len(C_ARRAYS)
    array_ptrs = (ctypes.c_void_p * (n_arr * N))()
    for i, c in enumerate(CONDS):
        for j, a in enumerate(() if c is None else c[1]):
            array_ptrs[n_arr * i + j] = None if a is None else a.ctypes.data
    t0 = time.perf_counter()
    used = lib.amv_batch_rollout(
        ctypes.cast(loop._rollout, ctypes.c_void_p).value, N, int(threads),
        params.ctypes.data, params.shape[1], p_stride, config.ctypes.data, c_stride,
        target.ctypes.data, t_stride, ref_ptrs, ref_rows.ctypes.data, scalar_ptrs, array_ptrs, n_arr,
        sim.ctypes.data, sim.shape[1], max_rows, ptrs, log_count, max_rows, status.ctypes.data)
    wall = time.perf_counter() - t0
    if used < 1:
        raise RuntimeError("amv_batch_rollout rejected its arguments (a bug)")
    reasons = [loop.stop_reasons.get(int(c), f"unknown ({int(c)})") for c in status]
    bad = [(i, r) for i, r in enumerate(reasons) if r in ("numerical_error", "bad_argument", "paused") or r.startswith("unknown")]
    if bad:
        i, r = bad[0]
        raise RuntimeError(f"the compiled closed loop stopped on scenario {i}: {r}")

    lay = loop.sim_layout
    off = lay.offsets
    rows = sim[:, off["k"]].astype(int)
    chi = sim[:, off["chi"]:off["chi"] + nq].copy()
    dchi = sim[:, off["dchi"]:off["dchi"] + nq].copy()
    t_final = (rows - 1) * np.array(Tcs)
    ee = np.empty((N, 3))
    for i in range(N):
        ee[i] = model.ee_pose(chi[i])[0]
    # a trajectory run's target: its reference at its last row; the logged errors are against each row's
    tg = np.vstack([t if r is None else r[1][max(int(k) - 1, 0)] for t, r, k in zip(tgts, REFS, rows)])
    per_row = None
    if any(r is not None for r in REFS) and any(layouts.log_array(a).derived for a in wanted):
        per_row = np.empty((N, max_rows, 6))
        for i, r in enumerate(REFS):
            if r is None:
                per_row[i] = tg[i]
            else:
                per_row[i, :r[1].shape[0]] = r[1][:max_rows]
                per_row[i, r[1].shape[0]:] = r[1][-1]
    logs = _python_logs(logs, wanted, tg if per_row is None else per_row, rows)
    thrust = None
    if rotors:  # the thrusts produced at the last row (a rotor fault scales the motors' thrust, as sim.run logs)
        f = loop.plant_state_layout(plant).slice("f")
        thrust = sim[:, lay.size + f.start:lay.size + f.stop].copy()
        eff_col = C_ARRAYS.index("rotor_effectiveness")
        for i, c in enumerate(CONDS):
            eff = None if c is None else c[1][eff_col]
            if eff is not None:
                thrust[i] *= eff[max(int(rows[i]) - 1, 0)]
    return BatchResult(
        status=["ok" if r == "done" else "diverged" for r in reasons],
        stop_reason=reasons,
        rows=rows,
        t_final=t_final,
        chi=chi,
        dchi=dchi,
        ee_pos=ee,
        ee_pos_err=tg[:, :3] - ee,
        targets=tg,
        logs=logs,
        control_period=np.array(Tcs, dtype=float),
        threads=int(used),
        wall_time=wall,
        actuation=actuation,
        rotor_thrust=thrust,
    )


def _python_logs(c_logs: dict, wanted: list, targets: np.ndarray, rows: np.ndarray) -> dict:
    """The C logs as the arrays asked for: the Result names and types, the derived EE errors.

    Parameters
    ----------
    c_logs : dict
        ``{C log member: ndarray (N, max_rows[, cols])}``.
    wanted : list of str
        Names of :data:`~amv_codegen.contract.layouts.LOG_ARRAYS`.
    targets : numpy.ndarray, shape (N, 6) or (N, max_rows, 6)
        Each run's target, or each row's (runs on a trajectory).
    rows : numpy.ndarray of int, shape (N,)
        Valid rows of each run.

    Returns
    -------
    dict
        ``{name: ndarray (N, max_rows[, cols])}``, computed as ``make_result`` computes
        the ``Result`` arrays; the rows past a run's end are zero (False).
    """
    out = {}
    for name in wanted:
        a = layouts.log_array(name)
        raw = c_logs[a.field]
        tgt = targets if targets.ndim == 3 else targets[:, None, :]
        if a.kind == "bool":
            out[name] = raw != 0
        elif name in ("ee_pos_ref", "ee_euler_ref"):
            cols = slice(0, 3) if name == "ee_pos_ref" else slice(3, 6)
            out[name] = np.broadcast_to(targets[:, None, cols], raw.shape).copy()
        elif name == "ee_pos_err":
            out[name] = tgt[:, :, :3] - raw
        elif name == "ee_euler_err":
            out[name] = np.asarray(wrap_angle(tgt[:, :, 3:] - raw)).reshape(raw.shape)
        else:
            out[name] = raw
        if a.derived:
            out[name][np.arange(raw.shape[1])[None, :] >= rows[:, None]] = 0.0
    return out
