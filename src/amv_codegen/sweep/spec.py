"""The sweep specification (TOML): what to vary, how to sample it, what to keep.

Example::

    [sweep]
    name = "gains-payload"        # default: the file's stem
    model = "generated/pelican_2dof"   # optional generated model directory (relative to this file); default bundled
    scenario = "hover.toml"       # optional scenario file (relative to this file); default the model's [scenario]
    duration = 10.0               # optional overrides of the scenario, s
    dt = 0.001
    design = "lhs"                # "grid" (default), "random" or "lhs" (Latin hypercube)
    runs = 1000                   # random and lhs only: the number of runs
    seed = 1                      # random and lhs only (default 0)
    chunk_size = 64               # runs per task (one run_batch call); default 64

    [[parameter]]
    path = "gains.z.kp"
    range = [8.0, 12.0]           # grid: `num` points (log = true: geometric); random/lhs: uniform on it
    num = 3
    [[parameter]]
    path = "payload.mass"
    values = [0.0, 0.1, 0.2]
    [[parameter]]
    path = "scenario.ee_position_desired[0]"
    distribution = "normal"       # "uniform" / "log-uniform" (low, high) or "normal" (mean, std[, low, high])
    mean = 0.77587
    std = 0.02

    [metrics]
    keep = ["final_ee_pos_err", "time_to_1cm", "peak_tilt"]   # default: every scalar metric
    time_series = ["ee_pos_err_norm", "tilt"]                 # optional, decimated
    every = 0.05                                              # s between the kept samples

Paths (:data:`ROOTS`): ``gains.<section>.<key>`` (the ``[gains]`` table),
``scenario.<key>`` for the target (``ee_position_desired``,
``ee_euler_desired``) and the initial state (``base_position0``,
``base_euler0``, ``q0``, ``dchi0``), ``payload.mass`` and ``payload.com``
(kg; m in the end-effector frame), ``limits.<key>`` (absolute values) and,
for a model derived with ``--parametric-inertia`` (:data:`INERTIA_KEYS`), its
inertial parameters: ``inertia.base.mass`` (kg), ``inertia.base.inertia``
and ``inertia.<link>.mass``, ``inertia.<link>.com`` (m, the link's frame),
``inertia.<link>.inertia`` (kg m^2 about the CoM: ``ixx iyy izz ixy ixz
iyz``), ``<link>`` a ``[[link]]`` name of the model file; the real
conditions of docs/conditions.md (:data:`CONDITIONS_KEYS`), over the
scenario's own: ``conditions.wind.<key>`` (``velocity``, ``amplitude``,
``period``, ``phase``, ``intensity``, ``altitude``, ``airspeed``, ``seed``;
the kind is the scenario's ``[wind]``), ``conditions.drag.coefficients`` and
``conditions.sensing.<key>`` (the noise levels ``position``, ``attitude``,
``joint``, ``velocity``, ``angular_rate``, ``joint_rate``: a number for every
axis, a list of one per axis, or ``[i]``; ``delay``; ``seed``).  Seeds and
``delay`` take integers (``values``, or a grid ``range`` of integer steps).  A
component is selected with ``[i]``; a vector path without an index takes
``values`` that are lists of that length.  Every problem is a
:class:`~amv_codegen.spec.validate.ConfigError` naming the file, the key and
the value.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from amv_codegen.spec.config import ConfigError, Gains
from amv_codegen.spec.files import InputFileError, read_input
from amv_codegen.spec.validate import check, is_number
from amv_codegen.sweep.design import DESIGNS, Parameter

__all__ = ["SweepSpec", "MetricsSpec", "load_sweep_spec", "sweep_spec_from_dict", "ROOTS", "DEFAULT_CHUNK_SIZE",
           "parse_path", "SCALAR_METRICS", "SERIES", "ALWAYS_KEPT", "INERTIA_KEYS", "CONDITIONS_KEYS"]

#: Runs per chunk when the specification does not say: a chunk of 10 s runs lasts about a second on one core.
DEFAULT_CHUNK_SIZE = 64
#: Most runs a sweep plans (the parameter table is held in memory: 8 bytes per run and parameter).
MAX_RUNS = 100_000_000

_SCENARIO_KEYS = ("ee_position_desired", "ee_euler_desired", "base_position0", "base_euler0", "q0", "dchi0")
#: What a path may start with, and the keys under it (gains: ``section.key``).
ROOTS = {
    "gains": {f.name: tuple(g.name for g in fields(getattr(Gains(), f.name))) for f in fields(Gains)},
    "scenario": _SCENARIO_KEYS,
    "payload": ("mass", "com"),
    "limits": ("thrust", "body_moment", "tilt", "joint_torque"),
    "inertia": ("base", "<link>"),
    "conditions": ("wind", "drag", "sensing"),
}
#: ``conditions.<section>.<key>`` (spec.conditions Wind, Drag, Sensing): components (3, 1, or "joints") and kind:
#: "real", "int" (a seed, a delay) or "level" (a noise standard deviation: one number for every axis, or one per axis).
CONDITIONS_KEYS = {
    "wind": {"velocity": (3, "real"), "amplitude": (3, "real"), "period": (3, "real"), "phase": (3, "real"),
             "intensity": (3, "real"), "altitude": (1, "real"), "airspeed": (1, "real"), "seed": (1, "int")},
    "drag": {"coefficients": (3, "real")},
    "sensing": {"position": (3, "level"), "attitude": (3, "level"), "joint": ("joints", "level"),
                "velocity": (3, "level"), "angular_rate": (3, "level"), "joint_rate": ("joints", "level"),
                "delay": (1, "int"), "seed": (1, "int")},
}
#: ``inertia.<body>.<key>``: the keys of each body, with their components (the order of the model's
#: ``inertial`` input, contract.signatures.inertial_count: base ``[m, I6]``, per link ``[m, com3, I6]``).
INERTIA_KEYS = {"base": {"mass": 1, "inertia": 6}, "link": {"mass": 1, "com": 3, "inertia": 6}}

#: Scalar metrics of a run (Parquet columns and Zarr variables), with their unit and meaning.
SCALAR_METRICS = {
    "final_ee_pos_err": ("m", "|p_ed - p_e| at the last written row"),
    "peak_ee_pos_err": ("m", "largest |p_ed - p_e| over the run"),
    "rms_ee_pos_err": ("m", "root mean square of |p_ed - p_e| over the written rows"),
    "time_to_1cm": ("s", "time after which |p_ed - p_e| stays below 1 cm to the end (NaN: it does not end below)"),
    "peak_tilt": ("rad", "largest tilt arccos(cos theta cos phi) of the base"),
    "saturated_fraction": ("1", "fraction of the written rows in which a limit clipped a command or reference"),
}
#: Kept for every run whatever ``keep`` says: the outcome.
ALWAYS_KEPT = {
    "ok": ("bool", "the run finished (stop reason done)"),
    "stop_code": ("code", "the rollout's stop reason (contract.layouts.STOP_REASONS code; names in the attributes)"),
    "rows": ("1", "rows (control periods) written, the initial one included"),
    "t_final": ("s", "time of the last written row"),
}
#: Vector results (Zarr only): the final state.
VECTOR_METRICS = {"final_chi": ("m, rad", "state chi at the last written row"),
                  "final_dchi": ("m/s, rad/s", "rates at the last written row")}
#: Decimated time series a sweep may keep (per run: samples at t = k * every; NaN past a diverged run's end).
SERIES = {
    "ee_pos_err_norm": ("m", "|p_ed - p_e|"),
    "tilt": ("rad", "arccos(cos theta cos phi)"),
    "ee_pos": ("m", "end-effector position p_e (x, y, z)"),
    "chi": ("m, rad", "state chi"),
}

_PATH = re.compile(r"^([a-z_]+(?:\.[A-Za-z_0-9-]+)+)(?:\[(\d+)\])?$")


@dataclass(frozen=True)
class MetricsSpec:
    """What a sweep keeps.

    Attributes
    ----------
    keep : tuple of str
        Names of :data:`SCALAR_METRICS` and :data:`VECTOR_METRICS` (the outcome, :data:`ALWAYS_KEPT`, always).
    time_series : tuple of str
        Names of :data:`SERIES`.
    every : float or None
        s between the kept samples of the time series (a multiple of the control period).
    """

    keep: tuple = tuple(SCALAR_METRICS)
    time_series: tuple = ()
    every: float | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep specification (:func:`load_sweep_spec`).

    Attributes
    ----------
    name : str
    source : str
        The file (error messages, relative paths).
    model : str or None
        Generated model directory (absolute), None for the bundled one.
    scenario : str or None
        Scenario file (absolute).
    duration, dt : float or None
        Overrides of the scenario, s.
    design : str
        One of :data:`~amv_codegen.sweep.design.DESIGNS`.
    runs : int or None
        Random and lhs designs.
    seed : int
    chunk_size : int
    parameters : tuple of Parameter
    metrics : MetricsSpec
    data : dict
        The document as read (hashed with the resolved inputs).
    """

    name: str
    source: str
    model: str | None
    scenario: str | None
    duration: float | None
    dt: float | None
    design: str
    runs: int | None
    seed: int
    chunk_size: int
    parameters: tuple
    metrics: MetricsSpec
    data: dict


def parse_path(src, field: str, path) -> tuple[str, str, str | None, int | None]:
    """``(root, key, section or None, index or None)`` of a parameter path; ConfigError naming ``field`` otherwise."""
    if not isinstance(path, str):
        raise ConfigError(src, field, path, "expected a dotted path such as 'gains.z.kp' or 'payload.mass'")
    m = _PATH.match(path)
    if not m:
        raise ConfigError(src, field, path, "expected a dotted path with an optional [index], e.g. 'gains.xy.kp[0]'")
    parts = m.group(1).split(".")
    index = None if m.group(2) is None else int(m.group(2))
    root = parts[0]
    if root not in ROOTS:
        raise ConfigError(src, field, path, f"unknown root {root!r} (allowed: {', '.join(ROOTS)})")
    if root == "gains":
        if len(parts) != 3 or parts[1] not in ROOTS["gains"] or parts[2] not in ROOTS["gains"][parts[1]]:
            allowed = ", ".join(f"gains.{s}.{k}" for s, ks in ROOTS["gains"].items() for k in ks)
            raise ConfigError(src, field, path, f"unknown gain (allowed: {allowed})")
        return root, parts[2], parts[1], index
    if root == "conditions":
        if len(parts) != 3 or parts[1] not in CONDITIONS_KEYS or parts[2] not in CONDITIONS_KEYS[parts[1]]:
            allowed = ", ".join(f"conditions.{s}.{k}" for s, ks in CONDITIONS_KEYS.items() for k in ks)
            raise ConfigError(src, field, path, f"unknown condition (allowed: {allowed})")
        return root, parts[2], parts[1], index
    if root == "inertia":  # the body (base or a link name) is checked against the model (sweep.chunk.bind)
        keys = INERTIA_KEYS["base" if len(parts) == 3 and parts[1] == "base" else "link"]
        if len(parts) != 3 or parts[2] not in keys:
            raise ConfigError(src, field, path, "expected inertia.base.<mass|inertia> or inertia.<link>.<mass|com|inertia>")
        return root, parts[2], parts[1], index
    if len(parts) != 2 or parts[1] not in ROOTS[root]:
        raise ConfigError(src, field, path, f"unknown key (allowed: {', '.join(f'{root}.{k}' for k in ROOTS[root])})")
    return root, parts[1], None, index


def _int(src, field, v, *, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise ConfigError(src, field, v, f"expected an integer >= {low}")
    return v


def _parameter(src, j: int, t) -> Parameter:
    pre = f"parameter[{j}]"
    t = check.table(src, pre, t)
    kinds = [k for k in ("values", "range", "distribution") if k in t]
    allowed = ("path", "values", "range", "num", "log", "distribution", "low", "high", "mean", "std")
    check.keys(src, pre, t, allowed, required=("path",))
    path = t["path"]
    parse_path(src, f"{pre}.path", path)
    if len(kinds) != 1:
        raise ConfigError(src, pre, path, "give exactly one of values, range or distribution")
    kind = kinds[0]
    extra = {"values": (), "range": ("num", "log"), "distribution": ("low", "high", "mean", "std")}[kind]
    for k in t:
        if k not in ("path", kind, *extra):
            raise ConfigError(src, f"{pre}.{k}", t[k], f"not a key of a {kind} parameter (its keys: {', '.join(('path', kind) + extra)})")
    if kind == "values":
        vals = t["values"]
        if not isinstance(vals, list) or not vals:
            raise ConfigError(src, f"{pre}.values", vals, "expected a non-empty list of numbers (or of equal-length lists)")
        if all(is_number(v) for v in vals):
            out = tuple(check.number(src, f"{pre}.values[{i}]", v) for i, v in enumerate(vals))
        else:
            out = tuple(check.vector_any(src, f"{pre}.values[{i}]", v) for i, v in enumerate(vals))
            if len({len(v) for v in out}) != 1 or not out[0]:
                raise ConfigError(src, f"{pre}.values", vals, "expected numbers, or lists of one common length")
        return Parameter(path, "values", values=out)
    if kind == "range":
        r = check.vector(src, f"{pre}.range", t["range"], 2)
        log = t.get("log", False)
        if not isinstance(log, bool):
            raise ConfigError(src, f"{pre}.log", log, "expected true or false")
        if not r[0] < r[1]:
            raise ConfigError(src, f"{pre}.range", t["range"], "expected [low, high] with low < high")
        if log and r[0] <= 0:
            raise ConfigError(src, f"{pre}.range", t["range"], "a log range needs low > 0")
        num = _int(src, f"{pre}.num", t["num"], low=1) if "num" in t else 0
        return Parameter(path, "range", low=r[0], high=r[1], num=num, log=log)
    dist = t["distribution"]
    if dist not in ("uniform", "normal", "log-uniform"):
        raise ConfigError(src, f"{pre}.distribution", dist, "expected 'uniform', 'normal' or 'log-uniform'")
    if dist == "normal":
        for k in ("mean", "std"):
            if k not in t:
                raise ConfigError(src, f"{pre}.{k}", None, "missing required key of a normal distribution")
        mean = check.number(src, f"{pre}.mean", t["mean"])
        std = check.number(src, f"{pre}.std", t["std"], positive=True)
        low = check.number(src, f"{pre}.low", t["low"]) if "low" in t else -math.inf
        high = check.number(src, f"{pre}.high", t["high"]) if "high" in t else math.inf
        if not low < high:
            raise ConfigError(src, f"{pre}.high", t.get("high"), "expected low < high")
        return Parameter(path, "normal", low=low, high=high, mean=mean, std=std)
    for k in ("mean", "std"):
        if k in t:
            raise ConfigError(src, f"{pre}.{k}", t[k], f"not a key of a {dist} distribution (its keys: low, high)")
    for k in ("low", "high"):
        if k not in t:
            raise ConfigError(src, f"{pre}.{k}", None, f"missing required key of a {dist} distribution")
    low = check.number(src, f"{pre}.low", t["low"])
    high = check.number(src, f"{pre}.high", t["high"])
    if not low < high:
        raise ConfigError(src, f"{pre}.high", t["high"], "expected low < high")
    if dist == "log-uniform" and low <= 0:
        raise ConfigError(src, f"{pre}.low", t["low"], "a log-uniform distribution needs low > 0")
    return Parameter(path, dist, low=low, high=high)


def _metrics(src, t) -> MetricsSpec:
    t = check.table(src, "metrics", t)
    check.keys(src, "metrics", t, ("keep", "time_series", "every"))
    keep = t.get("keep", list(SCALAR_METRICS))
    allowed = [*SCALAR_METRICS, *VECTOR_METRICS]
    if not isinstance(keep, list):
        raise ConfigError(src, "metrics.keep", keep, f"expected a list of names (allowed: {', '.join(allowed)})")
    for i, k in enumerate(keep):
        if k not in allowed:
            raise ConfigError(src, f"metrics.keep[{i}]", k, f"unknown metric (allowed: {', '.join(allowed)}; "
                              f"{', '.join(ALWAYS_KEPT)} are always kept)")
    series = t.get("time_series", [])
    if not isinstance(series, list):
        raise ConfigError(src, "metrics.time_series", series, f"expected a list of names (allowed: {', '.join(SERIES)})")
    for i, k in enumerate(series):
        if k not in SERIES:
            raise ConfigError(src, f"metrics.time_series[{i}]", k, f"unknown time series (allowed: {', '.join(SERIES)})")
    every = None
    if series:
        if "every" not in t:
            raise ConfigError(src, "metrics.every", None, "missing: the time between kept samples of the time series, s")
        every = check.number(src, "metrics.every", t["every"], positive=True)
    elif "every" in t:
        raise ConfigError(src, "metrics.every", t["every"], "only with metrics.time_series")
    return MetricsSpec(tuple(dict.fromkeys(keep)), tuple(dict.fromkeys(series)), every)


def sweep_spec_from_dict(data, *, source: str | Path) -> SweepSpec:
    """A :class:`SweepSpec` from a parsed document (paths relative to ``source``'s directory)."""
    src = str(source)
    here = Path(source).resolve().parent
    data = check.table(src, "", data)
    check.keys(src, "", data, ("sweep", "parameter", "metrics"), required=("sweep", "parameter"))
    s = check.table(src, "sweep", data["sweep"])
    check.keys(src, "sweep", s, ("name", "model", "scenario", "duration", "dt", "design", "runs", "seed", "chunk_size"))
    name = check.string(src, "sweep.name", s["name"]) if "name" in s else Path(source).stem
    files = {}
    for k in ("model", "scenario"):
        if k in s:
            v = check.string(src, f"sweep.{k}", s[k])
            p = (here / v).resolve()
            if not p.exists():
                raise ConfigError(src, f"sweep.{k}", v, f"no such {'directory' if k == 'model' else 'file'} ({p})")
            files[k] = str(p)
    duration = check.number(src, "sweep.duration", s["duration"], positive=True) if "duration" in s else None
    dt = check.number(src, "sweep.dt", s["dt"], positive=True) if "dt" in s else None
    design = s.get("design", "grid")
    if design not in DESIGNS:
        raise ConfigError(src, "sweep.design", design, f"unknown design (allowed: {', '.join(DESIGNS)})")
    runs = None
    if design == "grid":
        for k in ("runs", "seed"):
            if k in s:
                raise ConfigError(src, f"sweep.{k}", s[k], "a grid design has no runs or seed (its size is the product)")
    else:
        if "runs" not in s:
            raise ConfigError(src, "sweep.runs", None, f"missing: the number of runs of a {design} design")
        runs = _int(src, "sweep.runs", s["runs"], low=1)
        if runs > MAX_RUNS:
            raise ConfigError(src, "sweep.runs", runs, f"at most {MAX_RUNS} runs per sweep")
    seed = _int(src, "sweep.seed", s.get("seed", 0), low=0)
    chunk = _int(src, "sweep.chunk_size", s.get("chunk_size", DEFAULT_CHUNK_SIZE), low=1)
    plist = data["parameter"]
    if not isinstance(plist, list) or not plist:
        raise ConfigError(src, "parameter", plist, "expected one or more [[parameter]] tables")
    params = tuple(_parameter(src, j, t) for j, t in enumerate(plist))
    seen = {}
    for j, p in enumerate(params):
        if p.path in seen:
            raise ConfigError(src, f"parameter[{j}].path", p.path, f"already swept by parameter[{seen[p.path]}]")
        seen[p.path] = j
        if design == "grid":
            if p.kind not in ("values", "range"):
                raise ConfigError(src, f"parameter[{j}].distribution", p.kind,
                                  "a grid takes values or a range with num; distributions need design 'random' or 'lhs'")
            if p.kind == "range" and p.num < 1:
                raise ConfigError(src, f"parameter[{j}].num", None, "a range in a grid needs num (the number of points)")
        elif p.kind == "range" and p.num:
            raise ConfigError(src, f"parameter[{j}].num", p.num, f"a {design} design samples the range: num is for grids")
    if design == "grid":
        n = math.prod(p.num if p.kind == "range" else len(p.values) for p in params)
        if n > MAX_RUNS:
            raise ConfigError(src, "parameter", n, f"the grid has {n} runs (at most {MAX_RUNS})")
    metrics = _metrics(src, data.get("metrics", {}))
    return SweepSpec(name=name, source=src, model=files.get("model"), scenario=files.get("scenario"), duration=duration,
                     dt=dt, design=design, runs=runs, seed=seed, chunk_size=chunk, parameters=params, metrics=metrics,
                     data=data)


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep specification; ConfigError naming the file, the key and the value."""
    path = Path(path)
    try:
        raw = read_input(path, field="<file>")  # a regular file of at most TEXT_FILE_LIMIT bytes
    except InputFileError as exc:
        raise ConfigError(path, "<file>", str(path), exc.problem) from None
    except OSError as exc:
        raise ConfigError(path, "<file>", str(path), f"cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "<toml>", path.name, f"not valid TOML: {exc}") from None
    return sweep_spec_from_dict(data, source=path)
