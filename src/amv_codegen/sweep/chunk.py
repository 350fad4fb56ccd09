"""One chunk of a sweep: its runs through :func:`amv_codegen.sim.run_batch`, reduced to the kept metrics.

:func:`run_chunk` is what a worker executes (a thread of this process or a
Dask worker process on any machine).  It receives a :class:`ChunkJob`: the
*path* of the generated model directory and the sha256 of its
``MANIFEST.json`` (the worker loads the model with
:func:`~amv_codegen.runtime.model.load_model`, which verifies the
directory, and refuses one whose manifest differs from the client's; the
compile cache is the worker machine's own), the base configuration, and
the parameter values of the chunk's runs.  It returns plain numpy arrays.

The metrics are computed from the full-rate logs of ``t``, ``chi``,
``ee_pos`` and the saturation flag by :func:`run_metrics` and
:func:`run_series`, the same functions that reduce a
:class:`~amv_codegen.sim.result.Result` of :func:`amv_codegen.sim.run`, so a
sweep's row equals the single run's reduction bit for bit.  A run's result
depends only on its parameters: never on the chunk it is in, the backend or
the worker count (run_batch's scenarios are independent, see ``csrc/batch.c``).
"""

from __future__ import annotations

import hashlib
import math
import threading
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.runtime.model import load_model
from amv_codegen.sim.batch import run_batch, run_specs
from amv_codegen.sim.result import settling_time
from amv_codegen.spec.config import ConfigError, SimConfig
from amv_codegen.sweep.spec import ALWAYS_KEPT, CONDITIONS_KEYS, INERTIA_KEYS, SCALAR_METRICS, MetricsSpec, parse_path

__all__ = ["ChunkJob", "Binding", "bind", "run_inputs", "run_model", "check_inertial", "run_chunk", "run_metrics",
           "run_series", "series_rows", "manifest_sha256", "STOP_CODES", "SATURATION_LOG"]

#: The threshold of ``time_to_1cm``, m.
ONE_CM = 0.01

#: stop reason name -> code (contract/layouts.STOP_REASONS), stored as ``stop_code``.
STOP_CODES = {name: code for name, code, _ in layouts.STOP_REASONS}


def _saturation_log_name() -> str:
    # The log's vocabulary is being unified (the C member "saturation" becomes the bool "saturated" of Result):
    # ask run_batch for whichever name the registry has; either is "a limit clipped" when non-zero.
    names = {a.name for a in getattr(layouts, "LOG_ARRAYS", ())} or {f.name for f in layouts.LOG_FIELDS}
    return "saturated" if "saturated" in names else "saturation"


#: The name under which run_batch logs the saturation flag.
SATURATION_LOG = _saturation_log_name()
_LOGS = ("t", "chi", "ee_pos", SATURATION_LOG)


def manifest_sha256(model_dir: str | Path) -> str:
    """sha256 of a generated directory's ``MANIFEST.json`` (which holds the sha256 of every other file)."""
    return hashlib.sha256((Path(model_dir) / "MANIFEST.json").read_bytes()).hexdigest()


# --------------------------------------------------------------------------- parameters -> run inputs


@dataclass(frozen=True)
class Binding:
    """Where a parameter goes: ``root`` (gains, scenario, payload, limits, inertia), ``section``, ``key``, ``index``, ``length``.

    ``length`` is the number of components of the target field when ``index`` is given (per-joint values
    given as one number are expanded to it), else None.  An ``inertia`` parameter (``section``: the body,
    ``base`` or a link name) also has ``offset``, the position of its first component in the model's
    ``inertial`` vector, and ``inertial0``, that whole vector as the model has it (the base of every run).
    """

    path: str
    root: str
    section: str | None
    key: str
    index: int | None
    length: int | None
    offset: int | None = None
    inertial0: tuple | None = None

    @property
    def count(self) -> int:
        """Components of an inertia parameter's field (1: a mass)."""
        return INERTIA_KEYS["base" if self.section == "base" else "link"][self.key]


def _field_value(cfg: SimConfig, b: Binding):
    if b.root == "gains":
        return getattr(getattr(cfg.gains, b.section), b.key)
    if b.root == "scenario":
        return getattr(cfg.scenario, b.key)
    if b.root == "limits":
        return getattr(cfg.limits, b.key)
    if b.root == "conditions":
        return getattr(getattr(cfg.conditions, b.section), b.key)
    if b.root == "inertia":
        seg = b.inertial0[b.offset:b.offset + b.count]
        return seg[0] if b.count == 1 else tuple(seg)
    return 0.0 if b.key == "mass" else (0.0, 0.0, 0.0)


def _within(body: str, key: str) -> int:
    """Position of ``key`` in a body's block of the ``inertial`` vector: base ``[m, I6]``, a link ``[m, com3, I6]``."""
    return {"mass": 0, "com": 1, "inertia": 1 if body == "base" else 4}[key]


def _inertia_binding(src, field: str, b: Binding, model) -> Binding:
    """``b`` with its offset in the model's ``inertial`` vector; ConfigError for a baked model or an unknown body."""
    if model is None or getattr(model, "inertial", None) is None:
        where = "" if model is None else f" '{model.name}' ({model.directory})"
        raise ConfigError(src, field, b.path, f"the model{where} has baked inertial parameters: derive it with "
                          "`python -m derive MODEL.toml --out DIR --parametric-inertia` and set sweep.model = "
                          "\"DIR/<name>\" to sweep inertia.* paths")
    links = [link.name for link in model.spec.links]
    if b.section == "base":
        start = 0
    elif b.section in links:
        start = 7 + 10 * links.index(b.section)
    else:
        raise ConfigError(src, field, b.path, f"unknown body {b.section!r} (allowed: base, {', '.join(links)})")
    return replace(b, offset=start + _within(b.section, b.key), inertial0=tuple(float(x) for x in model.inertial))


def _conditions_binding(src, field: str, b: Binding, n_joints: int, size: int) -> Binding:
    comps, kind = CONDITIONS_KEYS[b.section][b.key]
    length = n_joints if comps == "joints" else comps
    name = b.path.split("[")[0]
    if b.index is not None:
        if length == 1:
            raise ConfigError(src, field, b.path, f"'{name}' is a number: no [index]")
        if b.index >= length:
            raise ConfigError(src, field, b.path, f"index out of range: '{name}' has {length} components")
        if size != 1:
            raise ConfigError(src, field, b.path, "a component takes numbers, not lists")
        return replace(b, length=length)
    if length == 1 and size != 1:
        raise ConfigError(src, field, b.path, f"'{name}' is a number: give numbers, not lists")
    if length > 1 and size != length and not (kind == "level" and size == 1):
        what = "numbers" if size == 1 else f"lists of {size}"
        raise ConfigError(src, field, b.path, f"'{name}' has {length} components: give lists of {length} (got {what}) "
                          f"or sweep one component, '{name}[0]'")
    return b


def _integer(path: str, val):
    """A seed's or a delay's value as an int; ConfigError naming ``path`` otherwise."""
    if not (math.isfinite(val) and float(val).is_integer()):
        raise ConfigError(None, path, val, "expected an integer (give values, or a grid range with integer steps)")
    return int(val)


def bind(src, field: str, path: str, cfg: SimConfig, n_joints: int, size: int, *, model=None) -> Binding:
    """Resolve a parameter path against the base configuration and the model; ConfigError naming ``field``.

    ``model`` (a :class:`~amv_codegen.runtime.model.Model`) is needed by ``inertia.*`` paths only.
    """
    root, key, section, index = parse_path(src, field, path)
    b = Binding(path, root, section, key, index, None)
    if root == "inertia":
        b = _inertia_binding(src, field, b, model)
    if root == "conditions":
        return _conditions_binding(src, field, b, n_joints, size)
    cur = _field_value(cfg, b)
    lengths = {"q0": n_joints, "dchi0": 6 + n_joints}
    per_joint = (root == "gains" and section == "joint") or (root == "limits" and key == "joint_torque")
    if isinstance(cur, tuple) and cur and isinstance(cur[0], tuple):
        raise ConfigError(src, field, path, "a pair of bounds cannot be swept (sweep a number)")
    if isinstance(cur, tuple):
        length = len(cur)
    elif key in lengths:
        length = lengths[key]
    elif per_joint:
        length = n_joints
    elif root == "limits" and key == "body_moment":
        length = 3
    else:
        length = None  # a number
    if index is not None:
        if length is None:
            raise ConfigError(src, field, path, f"'{path.split('[')[0]}' is a number: no [index]")
        if index >= length:
            raise ConfigError(src, field, path, f"index out of range: '{path.split('[')[0]}' has {length} components")
        if size != 1:
            raise ConfigError(src, field, path, "a component takes numbers, not lists")
        return replace(b, length=length)
    if length is not None and size != length and not (per_joint and size == 1):
        what = "numbers" if size == 1 else f"lists of {size}"
        raise ConfigError(src, field, path, f"'{path}' has {length} components: give lists of {length} (got {what}) "
                          f"or sweep one component, '{path}[0]'")
    if length is None and size != 1:
        raise ConfigError(src, field, path, f"'{path}' is a number: give numbers, not lists")
    return b


def _put(cur, b: Binding, value):
    if b.index is None:
        return value
    if cur is None or not isinstance(cur, tuple):
        cur = (0.0 if cur is None else float(cur),) * b.length
    out = list(cur)
    out[b.index] = value
    return tuple(out)


def run_inputs(cfg: SimConfig, bindings: tuple, values: tuple, i: int) -> dict:
    """The run_batch scenario of run ``i``: ``{"scenario": SimConfig, "target", "payload", "inertial", "conditions"}``.

    The keys past ``scenario`` are there when a parameter sets them; ``conditions`` is a whole
    :class:`~amv_codegen.spec.conditions.Conditions` (the base configuration's with the swept keys replaced).

    Parameters
    ----------
    cfg : SimConfig
        The sweep's base configuration (duration and dt overrides applied).
    bindings : tuple of Binding
    values : tuple of ndarray
        Per parameter, shape (N,) or (N, size).
    i : int
        Row of ``values``.

    Raises
    ------
    ConfigError
        The values make an invalid gain, scenario or limit (named with the dataclass' field).
    """
    gains, scn, limits = {}, {}, {}
    payload = inertial = None
    bodies, cond = {}, {}
    for b, v in zip(bindings, values):
        row = v[i]
        val = float(row) if np.ndim(row) == 0 else tuple(float(x) for x in row)
        if b.root == "gains":
            sect = gains.setdefault(b.section, {})
            sect[b.key] = _put(sect.get(b.key, _field_value(cfg, b)), b, val)
        elif b.root == "scenario":
            scn[b.key] = _put(scn.get(b.key, getattr(cfg.scenario, b.key)), b, val)
        elif b.root == "limits":
            limits[b.key] = _put(limits.get(b.key, getattr(cfg.limits, b.key)), b, val)
        elif b.root == "conditions":
            sect = cond.setdefault(b.section, {})
            if CONDITIONS_KEYS[b.section][b.key][1] == "int":
                val = _integer(f"conditions.{b.section}.{b.key}", val)
            sect[b.key] = _put(sect.get(b.key, _field_value(cfg, b)), b, val)
        elif b.root == "inertia":
            inertial = list(b.inertial0) if inertial is None else inertial
            bodies[b.section] = b.offset - _within(b.section, b.key)  # the body's block, checked below
            if b.index is not None:
                inertial[b.offset + b.index] = val
            elif b.count == 1:
                inertial[b.offset] = val
            else:
                inertial[b.offset:b.offset + b.count] = list(val)
        else:
            payload = [0.0, 0.0, 0.0, 0.0] if payload is None else payload
            if b.key == "mass":
                payload[0] = val
            elif b.index is None:
                payload[1:] = list(val)
            else:
                payload[1 + b.index] = val
    out = {}
    target_only = set(scn) <= {"ee_position_desired", "ee_euler_desired"}
    if gains or limits or not target_only:
        g = cfg.gains
        if gains:
            g = replace(g, **{s: replace(getattr(g, s), **kv) for s, kv in gains.items()})
        lim = replace(cfg.limits, **limits) if limits else cfg.limits
        out["scenario"] = replace(cfg, gains=g, limits=lim, scenario=replace(cfg.scenario, **scn) if scn else cfg.scenario)
    elif scn:  # only the target moves: the base configuration object is shared (run_batch resolves it once)
        pos = scn.get("ee_position_desired", cfg.scenario.ee_position_desired)
        eul = scn.get("ee_euler_desired", cfg.scenario.ee_euler_desired)
        replace(cfg.scenario, ee_position_desired=pos, ee_euler_desired=eul)  # validated as a scenario's target
        out["scenario"] = cfg
        out["target"] = [*pos, *eul]
    else:
        out["scenario"] = cfg
    if payload is not None:
        if not (math.isfinite(payload[0]) and payload[0] >= 0):
            raise ConfigError(None, "payload.mass", payload[0], "expected a mass >= 0 kg")
        out["payload"] = payload
    if cond:
        c = cfg.conditions
        try:
            out["conditions"] = replace(c, **{s: replace(getattr(c, s), **kv) for s, kv in cond.items()})
        except ConfigError as exc:  # the dataclass names "wind.seed": the path is "conditions.wind.seed"
            raise ConfigError(None, f"conditions.{exc.field}", exc.value, exc.problem) from None
    if inertial is not None:
        for body, start in bodies.items():
            i0 = start + _within(body, "inertia")
            check_inertial(body, inertial[start], inertial[i0:i0 + 6])
        out["inertial"] = inertial
    return out


def check_inertial(body: str, mass: float, inertia) -> None:
    """Refuse a body's inertial parameters that no rigid body has.

    Parameters
    ----------
    body : str
        ``base`` or a link name (the error names ``inertia.<body>.mass`` / ``.inertia``).
    mass : float
        kg, must be > 0.
    inertia : sequence of 6 float
        ``ixx iyy izz ixy ixz iyz`` about the CoM, kg m^2: the tensor must be positive definite and its
        principal moments must satisfy the triangle inequality (``I1 + I2 >= I3``, to a relative 1e-9).

    Raises
    ------
    ConfigError
    """
    if not (math.isfinite(mass) and mass > 0.0):
        raise ConfigError(None, f"inertia.{body}.mass", mass, "expected a mass > 0 kg")
    ixx, iyy, izz, ixy, ixz, iyz = (float(x) for x in inertia)
    J = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    ev = np.linalg.eigvalsh(J) if np.all(np.isfinite(J)) else np.array([np.nan] * 3)
    if not np.all(ev > 0.0):
        raise ConfigError(None, f"inertia.{body}.inertia", [ixx, iyy, izz, ixy, ixz, iyz],
                          "expected a positive definite inertia tensor (ixx iyy izz ixy ixz iyz, kg m^2)")
    if ev[0] + ev[1] < ev[2] * (1.0 - 1e-9):
        raise ConfigError(None, f"inertia.{body}.inertia", [ixx, iyy, izz, ixy, ixz, iyz],
                          f"principal moments {ev.tolist()} break the triangle inequality I1 + I2 >= I3 (no rigid body has them)")


def run_model(model, inputs: dict):
    """The model a single run of ``inputs`` (:func:`run_inputs`) flies: ``model`` with its payload and inertial
    parameters (what :func:`~amv_codegen.sim.run_batch` applies per run), for :func:`~amv_codegen.sim.run`."""
    if "payload" in inputs:
        p = inputs["payload"]
        model = model.with_payload(p[0], p[1:])
    if "inertial" in inputs:
        model = model.with_inertial(inputs["inertial"])
    return model


# --------------------------------------------------------------------------- metrics


def _norm3(e: np.ndarray) -> np.ndarray:
    # elementwise (no reduction across columns), so the same rows give the same bits whatever the array's layout
    return np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2])


def _tilt(chi: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.cos(chi[:, 4]) * np.cos(chi[:, 5]), -1.0, 1.0))


def run_metrics(t, ee_pos, target, chi, saturated) -> dict:
    """The scalar metrics (:data:`~amv_codegen.sweep.spec.SCALAR_METRICS`) of one run's log.

    Parameters
    ----------
    t : ndarray, shape (R,)
        s.
    ee_pos : ndarray, shape (R, 3)
        m.
    target : array_like, shape (3,) or (6,)
        ``p_ed`` first, m.
    chi : ndarray, shape (R, nq)
    saturated : ndarray, shape (R,)
        Non-zero where a limit clipped.

    Returns
    -------
    dict of float
    """
    t = np.ascontiguousarray(t, dtype=float)
    err = _norm3(np.asarray(target, dtype=float)[:3] - np.asarray(ee_pos, dtype=float))
    rows = int(t.size)
    settle = settling_time(t, err, ONE_CM)
    return {
        "final_ee_pos_err": float(err[-1]),
        "peak_ee_pos_err": float(np.max(err)),
        "rms_ee_pos_err": float(np.sqrt(np.mean(err * err))),
        "time_to_1cm": math.nan if settle is None else float(settle),
        "peak_tilt": float(np.max(_tilt(np.asarray(chi, dtype=float)))),
        "saturated_fraction": float(np.count_nonzero(np.asarray(saturated))) / rows,
    }


def series_rows(n_periods: int, every_rows: int) -> np.ndarray:
    """Rows kept by the decimated time series: ``0, every_rows, 2 every_rows, ... <= n_periods - 1``."""
    return np.arange(0, n_periods, every_rows)


def run_series(name: str, keep: np.ndarray, ee_pos, target, chi) -> np.ndarray:
    """A decimated series (:data:`~amv_codegen.sweep.spec.SERIES`) at rows ``keep``; NaN past the run's last row.

    Returns an array of shape (len(keep),) or (len(keep), cols).
    """
    rows = np.shape(chi)[0]
    ok = keep[keep < rows]
    if name == "ee_pos_err_norm":
        vals = _norm3(np.asarray(target, dtype=float)[:3] - np.asarray(ee_pos)[ok])
    elif name == "tilt":
        vals = _tilt(np.asarray(chi)[ok])
    elif name == "ee_pos":
        vals = np.asarray(ee_pos)[ok]
    else:
        vals = np.asarray(chi)[ok]
    out = np.full((keep.size,) + vals.shape[1:], np.nan)
    out[: ok.size] = vals
    return out


# --------------------------------------------------------------------------- the task


@dataclass(frozen=True)
class ChunkJob:
    """One task: runs ``start .. start + len(values[0]) - 1`` of a sweep.

    Attributes
    ----------
    index : int
        Chunk number.
    start : int
        First run index.
    model_dir : str
        Generated model directory, as the client sees it (the same path must hold the same model on the worker).
    manifest_sha256 : str
        Of the client's ``MANIFEST.json``.
    config : SimConfig
        Base configuration.
    bindings : tuple of Binding
    values : tuple of ndarray
        Per parameter, the chunk's rows.
    metrics : MetricsSpec
    every_rows : int
        Rows between kept time-series samples (0: none kept).
    threads : int
        run_batch threads for this task.
    """

    index: int
    start: int
    model_dir: str
    manifest_sha256: str
    config: SimConfig
    bindings: tuple
    values: tuple
    metrics: MetricsSpec
    every_rows: int = 0
    threads: int = 1

    @property
    def size(self) -> int:
        return int(np.shape(self.values[0])[0])


_MODELS: dict = {}
_MODELS_LOCK = threading.Lock()


def _model(model_dir: str, sha: str):
    """The model at ``model_dir``, loaded (and verified) once per process."""
    with _MODELS_LOCK:
        m = _MODELS.get((model_dir, sha))
        if m is None:
            m = load_model(model_dir)  # verifies MANIFEST.json and every file it lists
            got = manifest_sha256(m.directory)
            if got != sha:
                raise RuntimeError(f"the model at {model_dir} on this worker is not the client's (MANIFEST.json sha256 "
                                   f"{got[:12]} here, {sha[:12]} there): give the workers the same generated directory")
            _MODELS[(model_dir, sha)] = m
        return m


def run_chunk(job: ChunkJob) -> dict:
    """Run a chunk and reduce it: ``{name: ndarray}`` with one row per run (``run`` holds the run indices).

    Raises
    ------
    ConfigError
        A run's parameters are invalid (the field names the run, ``runs[<index in the sweep>]``).
    RuntimeError
        The worker's model differs from the client's, or a numerical failure in C.
    """
    model = _model(job.model_dir, job.manifest_sha256)
    n = job.size
    scenarios = []
    for i in range(n):
        try:
            scenarios.append(run_inputs(job.config, job.bindings, job.values, i))
        except ConfigError as exc:
            raise ConfigError(exc.path, f"runs[{job.start + i}].{exc.field}", exc.value, exc.problem) from None
    try:  # each run's specification resolved once (shared settings shared), then flown as a batch
        res = run_batch(run_specs(scenarios, model=model), model=model, threads=job.threads, log=_LOGS)
    except ConfigError as exc:  # "runs[3]..." of the chunk -> of the sweep
        field = exc.field
        if field.startswith("runs["):
            k, _, rest = field[5:].partition("]")
            field = f"runs[{job.start + int(k)}]{rest}"
        raise ConfigError(exc.path, field, exc.value, exc.problem) from None
    logs = res.logs
    out = {"run": np.arange(job.start, job.start + n, dtype=np.int64),
           "ok": np.array([s == "ok" for s in res.status]),
           "stop_code": np.array([STOP_CODES.get(r, -1) for r in res.stop_reason], dtype=np.int16),
           "rows": res.rows.astype(np.int64),
           "t_final": np.asarray(res.t_final, dtype=float)}
    scalars = [k for k in job.metrics.keep if k in SCALAR_METRICS]
    for k in scalars:
        out[k] = np.empty(n)
    keep_rows = series_rows(logs["t"].shape[1], job.every_rows) if job.metrics.time_series else None
    for name in job.metrics.time_series:
        out[f"series.{name}"] = None
    for i in range(n):
        r = int(res.rows[i])
        t, ee, chi, sat = (logs[k][i, :r] for k in ("t", "ee_pos", "chi", SATURATION_LOG))
        if scalars:
            m = run_metrics(t, ee, res.targets[i], chi, sat)
            for k in scalars:
                out[k][i] = m[k]
        for name in job.metrics.time_series:
            s = run_series(name, keep_rows, ee, res.targets[i], chi)
            if out[f"series.{name}"] is None:
                out[f"series.{name}"] = np.empty((n,) + s.shape)
            out[f"series.{name}"][i] = s
    if "final_chi" in job.metrics.keep:
        out["final_chi"] = res.chi
    if "final_dchi" in job.metrics.keep:
        out["final_dchi"] = res.dchi
    assert set(ALWAYS_KEPT) <= set(out)
    return out
