"""A sweep resolved against its model: every run's parameters, the chunks, the spec hash (:func:`plan_sweep`).

The plan is made once, in the client: the design's values of every run
(:mod:`amv_codegen.sweep.design`) and the base configuration (the model's
sections, then the spec's scenario file, then its duration and dt).  The
workers get the values of their chunk, never a seed, so a run's parameters
do not depend on the chunking or the backend.

The spec hash (:attr:`SweepPlan.spec_hash`) covers what decides the results:
the specification as read, the resolved base configuration, the model's
``MANIFEST.json`` (which holds the sha256 of every generated file) and the
format of the output; an output directory is resumed only by a plan of the
same hash.
"""

from __future__ import annotations

import hashlib
import math
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from amv_codegen.runtime.model import load_model
from amv_codegen.sim.batch import run_batch
from amv_codegen.spec.config import ConfigError, SimConfig, config_from_spec, load_config
from amv_codegen.sweep.chunk import ChunkJob, bind, manifest_sha256, run_inputs
from amv_codegen.sweep.design import design_values
from amv_codegen.sweep.spec import CONDITIONS_KEYS, SCALAR_METRICS, SweepSpec

__all__ = ["SweepPlan", "plan_sweep", "FORMAT_VERSION", "design_runs", "store_bytes"]

#: Version of the output layout (part of the spec hash: a new layout never resumes an old directory).
FORMAT_VERSION = 1


@dataclass(frozen=True)
class SweepPlan:
    """Everything needed to run and store a sweep.

    Attributes
    ----------
    spec : SweepSpec
    model : Model
        Loaded in the client (the workers load their own from ``model_dir``).
    model_dir : str
    manifest_sha256 : str
    config : SimConfig
        Base configuration of every run.
    bindings : tuple of Binding
    values : tuple of ndarray
        Per parameter, shape (N,) or (N, size).
    n_runs : int
    chunk_size : int
    every_rows : int
        Rows between kept time-series samples (0: none).
    n_periods : int
        Rows of a finished run.
    spec_hash : str
    """

    spec: SweepSpec
    model: object
    model_dir: str
    manifest_sha256: str
    config: SimConfig
    bindings: tuple
    values: tuple
    n_runs: int
    chunk_size: int
    every_rows: int
    n_periods: int
    spec_hash: str

    @property
    def n_chunks(self) -> int:
        return -(-self.n_runs // self.chunk_size)

    def chunk_runs(self, k: int) -> range:
        """Run indices of chunk ``k``."""
        return range(k * self.chunk_size, min((k + 1) * self.chunk_size, self.n_runs))

    def job(self, k: int, *, threads: int = 1) -> ChunkJob:
        """The task of chunk ``k``."""
        r = self.chunk_runs(k)
        return ChunkJob(index=k, start=r.start, model_dir=self.model_dir, manifest_sha256=self.manifest_sha256,
                        config=self.config, bindings=self.bindings,
                        values=tuple(np.ascontiguousarray(v[r.start:r.stop]) for v in self.values),
                        metrics=self.spec.metrics, every_rows=self.every_rows, threads=threads)

    def run_parameters(self, i: int) -> dict:
        """``{path: value}`` of run ``i`` (plain floats or lists)."""
        return {b.path: (v[i].tolist()) for b, v in zip(self.bindings, self.values)}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and obj != obj:
        return "nan"
    return obj


#: Bytes per run and design coordinate that making the design costs at its peak (the unit samples or grid
#: indices, a permutation, the quantiles' temporaries; measured on the LHS with a normal distribution).
DESIGN_BYTES_PER_VALUE = 48
#: Bytes per run of the tables the client holds (the Parquet columns, the summary's reads), per column.
TABLE_BYTES_PER_VALUE = 16
#: Bytes per logged row and column of a run while its chunk runs (the four arrays of the sweep's log,
#: float64, and the C rollout's buffers beside them).
LOG_BYTES_PER_VALUE = 16


def design_runs(spec: SweepSpec) -> int:
    """Runs of the design, computed from the specification alone (nothing allocated)."""
    if spec.design == "grid":
        return math.prod(p.num if p.kind == "range" else len(p.values) for p in spec.parameters)
    return int(spec.runs)


def _check_design_memory(spec: SweepSpec, cfg: SimConfig, model) -> None:
    """Refuse a design, its tables or one chunk's logs that would not fit in memory (ConfigError, nothing allocated).

    The cap is :func:`amv_codegen.spec.files.memory_budget` (half the physical memory, or of
    ``ulimit -v``): a sweep that needs more would end in a MemoryError or the system's OOM killer.
    """
    from amv_codegen.spec.files import format_size, memory_budget

    budget = memory_budget()
    n_runs = design_runs(spec)
    coords = sum(p.size for p in spec.parameters) + len(spec.parameters)
    columns = coords + 16  # the parameters, ok, stop_code, rows, t_final and the scalar metrics
    need = n_runs * (DESIGN_BYTES_PER_VALUE * coords + TABLE_BYTES_PER_VALUE * columns)
    field = "parameter" if spec.design == "grid" else "sweep.runs"
    if need > budget:
        raise ConfigError(spec.source, field, n_runs, f"{n_runs} runs need about {format_size(need)} of memory for the "
                          f"design and its tables, more than the {format_size(budget)} allowed (half the memory)")
    nq = 6 + int(model.n_joints)
    rows = int(cfg.scenario.n_periods) + 1
    chunk = min(int(spec.chunk_size), n_runs)
    logs = chunk * rows * (1 + nq + 3 + 1) * LOG_BYTES_PER_VALUE
    if logs > budget:
        raise ConfigError(spec.source, "sweep.duration", cfg.scenario.duration,
                          f"a chunk of {chunk} runs of {rows} periods needs about {format_size(logs)} of memory for "
                          f"their logs, more than the {format_size(budget)} allowed (half the memory): shorten the "
                          "runs or lower sweep.chunk_size")
    if spec.metrics.time_series:
        kept = rows // max(1, int(round(spec.metrics.every / cfg.scenario.control_period)))
        width = sum({"chi": nq, "ee_pos": 3}.get(n, 1) for n in spec.metrics.time_series)
        series = kept * 8 * (1 + chunk * width * 2)  # the time axis, then one chunk's series and their copy
        if series > budget:
            raise ConfigError(spec.source, "metrics.every", spec.metrics.every,
                              f"{kept} kept samples per run need about {format_size(series)} of memory, more than "
                              f"the {format_size(budget)} allowed (half the memory): raise metrics.every")


def store_bytes(plan: "SweepPlan") -> int:
    """Upper bound of the output directory's size in bytes (uncompressed Zarr arrays and Parquet columns)."""
    nq = 6 + int(plan.model.n_joints)
    metrics = plan.spec.metrics
    per_run = 8 * (len(plan.bindings) + sum(int(np.prod(v.shape[1:])) for v in plan.values) + 16)
    per_run += 8 * sum(nq for name in metrics.keep if name not in SCALAR_METRICS)
    if metrics.time_series:
        kept = -(-plan.n_periods // plan.every_rows) if plan.every_rows else 0
        per_run += 8 * kept * sum({"chi": nq, "ee_pos": 3}.get(n, 1) for n in metrics.time_series)
    return 2 * plan.n_runs * per_run  # the Zarr store and the Parquet table


def plan_sweep(spec: SweepSpec) -> SweepPlan:
    """Resolve a specification: load its model, build its base configuration and its design, check both.

    Each parameter is checked at the smallest and the largest value the design gives it (the others
    at their first run's value), with the same code that prepares the runs, so a value the
    simulator refuses is reported before anything runs, naming the specification's key.

    Raises
    ------
    ConfigError
        Naming the specification file, the key and the value.
    GeneratedModelError, FileNotFoundError
        The model directory is not a valid generated model.
    """
    src = spec.source
    model = load_model(spec.model)
    cfg = config_from_spec(model.spec)
    if spec.scenario is not None:
        cfg = load_config(spec.scenario, base=cfg)
    over = {k: v for k, v in (("duration", spec.duration), ("dt", spec.dt)) if v is not None}
    if over:
        try:
            cfg = replace(cfg, scenario=replace(cfg.scenario, **over))
        except ConfigError as exc:
            raise ConfigError(src, f"sweep.{exc.field.split('.')[-1]}", exc.value, exc.problem) from None
    _check_design_memory(spec, cfg, model)  # before the design or anything else is allocated
    n_runs, values = design_values(spec.design, spec.parameters, runs=spec.runs, seed=spec.seed)
    n = int(model.n_joints)
    bindings = tuple(bind(src, f"parameter[{j}].path", p.path, cfg, n, p.size, model=model)
                     for j, p in enumerate(spec.parameters))
    # every parameter at its extremes (the others at run 0's values): the checks of Gains/Scenario/Limits, then
    # run_batch's own (initial tilt, per-joint sizes, the target), on one control period of each such run
    trials, owners = [], []

    def refused(j, i, exc):
        key = spec.parameters[j].kind if spec.parameters[j].kind in ("values", "range") else "distribution"
        return ConfigError(src, f"parameter[{j}].{key}", values[j][i].tolist(),
                           f"gives {bindings[j].path} = {values[j][i].tolist()}, refused: {exc.problem}")

    for j, (b, v) in enumerate(zip(bindings, values)):  # seeds and delays: every value, not only the extremes
        if b.root == "conditions" and CONDITIONS_KEYS[b.section][b.key][1] == "int":
            bad = np.flatnonzero(~np.isfinite(v) | (v != np.round(v)))
            if bad.size:
                raise refused(j, int(bad[0]), ConfigError(src, b.path, float(v[bad[0]]),
                                                          "expected integers (give values, or a grid range with integer steps)"))
    for j, v in enumerate(values):
        flat = v if v.ndim == 1 else v.reshape(len(v), -1)[:, 0]
        for i in dict.fromkeys((int(np.argmin(flat)), int(np.argmax(flat)))):
            row = tuple(vv[0:1] if jj != j else vv[i:i + 1] for jj, vv in enumerate(values))
            try:
                trials.append(run_inputs(cfg, bindings, row, 0))
            except ConfigError as exc:
                raise refused(j, i, exc) from None
            owners.append((j, i))
    try:
        run_batch(trials, model=model, duration=cfg.scenario.control_period, threads=1)
    except ConfigError as exc:
        t = int(exc.field[5:].partition("]")[0]) if exc.field.startswith("runs[") else 0
        raise refused(*owners[t], exc) from None
    every_rows = 0
    if spec.metrics.time_series:
        Tc = cfg.scenario.control_period
        ratio = spec.metrics.every / Tc
        every_rows = int(round(ratio))
        if every_rows < 1 or abs(ratio - every_rows) > 1e-9 * max(1.0, ratio):
            raise ConfigError(src, "metrics.every", spec.metrics.every,
                              f"expected a positive multiple of the control period ({Tc:g} s)")
    sha = manifest_sha256(model.directory)
    identity = {
        "format": FORMAT_VERSION,
        "spec": _jsonable({k: v for k, v in spec.data.items()}),
        "config": _jsonable(asdict(replace(cfg, source=None))),
        "manifest_sha256": sha,
    }
    spec_hash = hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()
    return SweepPlan(spec=spec, model=model, model_dir=str(Path(model.directory).resolve()), manifest_sha256=sha,
                     config=cfg, bindings=bindings, values=tuple(values), n_runs=n_runs, chunk_size=spec.chunk_size,
                     every_rows=every_rows, n_periods=int(cfg.scenario.n_periods), spec_hash=spec_hash)
