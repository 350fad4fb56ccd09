"""Run directories: write a simulation :class:`Result` to disk.

A run directory holds

``log.npz``
    One array per logged quantity, named as the attributes of ``Result``
    (:data:`LOG_ARRAYS`), one row per control period.
``log.csv``
    The same data as one table with a single header row; vector quantities
    are split into numbered columns (``chi_0 .. chi_{nq-1}``, ...).  Floats
    are written with ``repr`` (the shortest text that reads back to the same
    float64), booleans as ``0``/``1``.
``summary.json``
    ``Result.summary()`` made JSON-safe (numpy scalars and arrays become
    numbers and lists, non-finite floats become ``null``).

The figures are written by :mod:`amv_codegen.sim.plots`.  :func:`json_safe`
is the one JSON sanitiser of the package (the stability and tuning reports
use it too) and :func:`new_run_dir` the one naming rule of default run
directories (``runs/<label>-<YYYYmmdd-HHMMSS>[-k]/``) for every command.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from amv_codegen.contract import layouts

__all__ = [
    "LOG_ARRAYS",
    "FLOAT_ARRAYS",
    "BOOL_ARRAYS",
    "RUNS_ROOT",
    "log_arrays",
    "csv_columns",
    "write_npz",
    "write_csv",
    "write_summary",
    "json_safe",
    "write_run",
    "RUN_DIR_TIME_FORMAT",
    "new_run_dir",
]

#: What ``Result`` derives from the logged pose: the end-effector errors, written after ``ee_euler``.
_DERIVED_AFTER = {"ee_euler": ("ee_pos_err", "ee_euler_err")}


def _result_name(field: str) -> str:
    """``Result`` attribute of a log field (the saturation mask is logged as the bool ``saturated``)."""
    return "saturated" if field == "saturation" else field


#: Float arrays, in CSV column order (1-D: one column; 2-D: numbered columns): the
#: double fields of :data:`amv_codegen.contract.layouts.LOG_FIELDS` and the derived errors.
FLOAT_ARRAYS: tuple[str, ...] = tuple(
    name for f in layouts.LOG_FIELDS if f.ctype == "double" for name in (f.name, *_DERIVED_AFTER.get(f.name, ()))
)
#: Boolean flags, one per control period (the integer fields of the log registry).
BOOL_ARRAYS: tuple[str, ...] = tuple(_result_name(f.name) for f in layouts.LOG_FIELDS if f.ctype != "double")
#: Every array of ``log.npz``.
LOG_ARRAYS: tuple[str, ...] = FLOAT_ARRAYS + BOOL_ARRAYS
#: Parent of the default run directories (relative to the working directory).
RUNS_ROOT = Path("runs")

#: float fields with one value per row (1-D arrays)
_SCALAR_PER_ROW = {f.name for f in layouts.LOG_FIELDS if f.ctype == "double" and f.cols == 1}


def log_arrays(result) -> dict[str, np.ndarray]:
    """Collect and check the logged arrays of a result.

    Parameters
    ----------
    result : Result
        Anything with the attributes of :data:`LOG_ARRAYS`.

    Returns
    -------
    dict of str to numpy.ndarray
        Float64 arrays (``t``, ``thrust``: shape (N,); the others (N, k),
        ``joint_torque`` possibly (N, 0)) and boolean ``dls_active``,
        ``saturated`` of shape (N,), in :data:`LOG_ARRAYS` order.

    Raises
    ------
    ValueError
        An attribute is missing, or the arrays do not share one row count.
    """
    out: dict[str, np.ndarray] = {}
    for name in LOG_ARRAYS:
        if not hasattr(result, name):
            raise ValueError(f"result has no array '{name}'")
        value = getattr(result, name)
        if name in BOOL_ARRAYS:
            arr = np.asarray(value, dtype=bool).reshape(-1)
        else:
            arr = np.asarray(value, dtype=np.float64)
            if name in _SCALAR_PER_ROW:
                arr = arr.reshape(-1)
            elif arr.ndim == 1:
                # a length-N vector of a 1-component quantity, or N = 0 rows
                arr = arr.reshape(-1, 1) if arr.size else arr.reshape(0, 0)
            elif arr.ndim != 2:
                raise ValueError(f"result.{name} must be 1-D or 2-D, got shape {arr.shape}")
        out[name] = arr
    n = out["t"].shape[0]
    for name, arr in out.items():
        if arr.shape[0] != n:
            raise ValueError(f"result.{name} has {arr.shape[0]} rows, result.t has {n}")
    return out


def csv_columns(arrays: Mapping[str, np.ndarray]) -> list[str]:
    """Column names of ``log.csv`` for the given arrays.

    Parameters
    ----------
    arrays : mapping of str to numpy.ndarray
        As returned by :func:`log_arrays`.

    Returns
    -------
    list of str
        ``t, chi_0 .. chi_{nq-1}, dchi_0 .., gamma_r_0 .., thrust,
        body_moment_0..2, joint_torque_0 .., ee_pos_0..2, ee_euler_0..2,
        ee_pos_err_0..2, ee_euler_err_0..2, dls_active, saturated``.
    """
    cols: list[str] = []
    for name in (k for k in LOG_ARRAYS if k in arrays):
        arr = arrays[name]
        if arr.ndim == 1:
            cols.append(name)
        else:
            cols.extend(f"{name}_{i}" for i in range(arr.shape[1]))
    return cols


def write_npz(arrays: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """Write the arrays to an uncompressed ``.npz`` file.

    Parameters
    ----------
    arrays : mapping of str to numpy.ndarray
    path : str or Path

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    with open(path, "wb") as fh:
        np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()})
    return path


def write_csv(arrays: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """Write the arrays as one CSV table (one header row, one row per period).

    Floats are written with ``repr`` (round-trip exact; ``nan``/``inf`` as
    such), the boolean flags as ``0``/``1``.

    Parameters
    ----------
    arrays : mapping of str to numpy.ndarray
        As returned by :func:`log_arrays`.
    path : str or Path

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    n = arrays["t"].shape[0]
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(",".join(csv_columns(arrays)) + "\n")
        if n:
            floats = np.column_stack([arrays[k].reshape(n, -1) for k in FLOAT_ARRAYS if k in arrays])
            flags = np.column_stack([arrays[k].reshape(n, -1) for k in BOOL_ARRAYS]).astype(np.int8)
            frows = floats.tolist()
            brows = flags.tolist()
            fh.writelines(
                ",".join(map(repr, fr)) + "," + ",".join(map(str, br)) + "\n" for fr, br in zip(frows, brows)
            )
    return path


def json_safe(value: Any) -> Any:
    """Recursively convert a value to something :func:`json.dumps` accepts strictly.

    Parameters
    ----------
    value : Any
        Dicts, lists, tuples, numpy arrays and scalars, paths, dataclass-like
        objects (their ``repr``), numbers, strings, ``None``.

    Returns
    -------
    Any
        The same data with numpy types replaced by Python ones, non-finite
        floats by ``None``, tuples and arrays by lists, keys by strings and
        any other object by its ``str``.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (list, tuple, set, frozenset)):
        return [json_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return str(value)


def write_summary(summary: Mapping[str, Any], path: str | Path) -> Path:
    """Write a summary dict as indented, strict JSON.

    Parameters
    ----------
    summary : mapping
    path : str or Path

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    text = json.dumps(json_safe(dict(summary)), indent=2, allow_nan=False)
    path.write_text(text + "\n", encoding="utf-8")
    return path


def write_run(result, out_dir: str | Path) -> dict[str, Path]:
    """Write ``log.npz``, ``log.csv`` and ``summary.json`` of a result.

    Parameters
    ----------
    result : Result
        A simulation result (also a diverged one: its arrays hold the periods
        up to the divergence).
    out_dir : str or Path
        The run directory; created with its parents if needed.

    Returns
    -------
    dict of str to Path
        ``{"log.npz": ..., "log.csv": ..., "summary.json": ...}``; ``summary.json``
        is ``result.summary()``.
    """
    out_dir = Path(out_dir)
    arrays = log_arrays(result)  # check before creating anything
    out_dir.mkdir(parents=True, exist_ok=True)
    return {
        "log.npz": write_npz(arrays, out_dir / "log.npz"),
        "log.csv": write_csv(arrays, out_dir / "log.csv"),
        "summary.json": write_summary(result.summary(), out_dir / "summary.json"),
    }


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.+-]+", "_", str(name).strip()).strip("._")
    return s or "run"


#: ``strftime`` format of the time stamp in default run directory names (local time).
RUN_DIR_TIME_FORMAT = "%Y%m%d-%H%M%S"


def new_run_dir(label: str, *, root: str | Path = RUNS_ROOT, now: _dt.datetime | None = None) -> Path:
    """Create and return a new default run directory, ``<root>/<label>-<YYYYmmdd-HHMMSS>[-k]/``.

    The one naming rule for the run directories of ``amv-sim`` (label: the
    scenario's name, ``<scenario>-batch`` for ``--batch``), ``amv-stability``
    (``stability``) and ``amv-tune`` (``tune``) when no ``--out`` is given.

    Parameters
    ----------
    label : str
        What ran; characters other than letters, digits and ``_ . + -``
        become ``_``.
    root : str or Path, optional
        Parent directory (created if needed), ``runs`` relative to the working
        directory by default.
    now : datetime.datetime, optional
        Time stamp (local time); the current time by default.

    Returns
    -------
    Path
        The directory, just created and empty.  It is never an existing one:
        when the name is taken (two runs in the same second, also by two
        processes at once) ``-2``, ``-3``, ... is appended until ``mkdir``
        succeeds.
    """
    now = now or _dt.datetime.now()
    base = Path(root) / f"{_slug(label)}-{now.strftime(RUN_DIR_TIME_FORMAT)}"
    Path(root).mkdir(parents=True, exist_ok=True)
    path, k = base, 2
    while True:
        try:
            path.mkdir()  # atomic: exactly one caller creates a given name
            return path
        except FileExistsError:
            path = base.with_name(f"{base.name}-{k}")
            k += 1
