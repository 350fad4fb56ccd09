"""Read what a replay needs from a run directory: its log and its summary.

A run directory (:mod:`amv_codegen.sim.rundir`) holds the log as ``log.npz``
(arrays named as the attributes of ``Result``: ``t``, ``chi``, ``ee_pos``,
``ee_euler``, ...; read by :func:`amv_codegen.sim.logfile.read_log`), as
``log.csv`` (one header row; a vector quantity is split into numbered
columns ``chi_0 ..``; only with ``amv-sim --csv``, or from older versions),
or both; and ``summary.json`` (``Result.summary()``).  :func:`read_run`
takes ``log.npz`` when it is there (binary, full rate, fast) and ``log.csv``
otherwise, so a run directory of any version of the simulator replays.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amv_codegen.spec import files

__all__ = ["RunLog", "RunReadError", "read_run", "LOG_FILES", "REQUIRED_ARRAYS", "SUMMARY_FILE"]

#: Log files looked for, in order of preference.
LOG_FILES = ("log.npz", "log.csv")
#: The summary of a run (``Result.summary()`` as JSON).
SUMMARY_FILE = "summary.json"
#: Arrays a replay cannot do without: time, state and the logged end effector.
REQUIRED_ARRAYS = ("t", "chi", "ee_pos", "ee_euler")
#: Arrays with one value per row (read as shape (N,)); every other array is (N, k).
_SCALAR_ARRAYS = {"t", "thrust", "dls_active", "saturated", "saturation"}


class RunReadError(ValueError):
    """A run directory that cannot be replayed; the message names the file and what is wrong."""


@dataclass(frozen=True)
class RunLog:
    """The log and summary of one run directory.

    Attributes
    ----------
    arrays : dict of str to numpy.ndarray
        At least :data:`REQUIRED_ARRAYS`; ``t`` (N,), ``chi`` (N, 6 + n),
        ``ee_pos``, ``ee_euler`` (N, 3), and whatever else the log holds
        (``thrust``, ``ee_pos_err``, ``body_moment`` ...).
    summary : dict
        ``summary.json`` (empty when the directory has none).
    source : Path
        The log file read.
    metadata : dict
        The ``metadata`` entry of ``log.npz`` (empty otherwise).
    """

    arrays: dict
    summary: dict
    source: Path
    metadata: dict = field(default_factory=dict)


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    from amv_codegen.sim.logfile import read_log

    try:
        return read_log(path)
    except (OSError, ValueError, KeyError) as exc:
        raise RunReadError(f"{str(path)!r}: not a readable .npz log ({exc})") from None


_COLUMN = re.compile(r"^(?P<name>.+)_(?P<index>\d+)$")


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    """A ``log.csv``: a regular file of at most TABLE_FILE_LIMIT bytes, parsed in C a chunk at a time."""
    try:
        raw = files.read_input(path, field="log.csv", limit=files.TABLE_FILE_LIMIT)
        header: list[str] | None = None
        blocks = []
        for start, lines in files.line_chunks(raw):
            lines = [ln for ln in lines if ln.strip()]
            if header is None and lines:
                header, lines = lines[0].decode("ascii").strip().split(","), lines[1:]
            if header is None:
                continue
            block = files.numeric_rows(lines, len(header))
            if block is None:  # loadtxt names the bad line (numbered within this chunk)
                import io

                block = np.loadtxt(io.BytesIO(b"\n".join(lines)), delimiter=",", dtype=float, ndmin=2)
                if block.size and block.shape[1] != len(header):
                    raise RunReadError(f"{str(path)!r}: {block.shape[1]} columns per row, the header names {len(header)}")
            blocks.append(block.reshape(-1, len(header)))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        if isinstance(exc, RunReadError):
            raise
        raise RunReadError(f"{str(path)!r}: not a readable CSV log ({getattr(exc, 'problem', None) or exc})") from None
    if header is None:
        raise RunReadError(f"{str(path)!r}: not a readable CSV log (empty file)")
    data = np.concatenate(blocks) if blocks else np.empty((0, len(header)))
    groups: dict[str, list[tuple[int, int]]] = {}
    for col, name in enumerate(header):
        m = _COLUMN.match(name)
        if m and m.group("name") not in _SCALAR_ARRAYS:
            groups.setdefault(m.group("name"), []).append((int(m.group("index")), col))
        else:
            groups.setdefault(name, []).append((-1, col))
    arrays = {}
    for name, cols in groups.items():
        if cols[0][0] < 0:
            arrays[name] = data[:, cols[0][1]]
        else:
            arrays[name] = data[:, [c for _, c in sorted(cols)]]
    return arrays


def read_run(run_dir: str | Path) -> RunLog:
    """Read the log and the summary of a run directory.

    Parameters
    ----------
    run_dir : str or Path
        A directory written by ``amv-sim`` (any version: ``log.npz`` and/or
        ``log.csv``, and ``summary.json``).

    Returns
    -------
    RunLog

    Raises
    ------
    RunReadError
        No such directory, no log in it, a log that cannot be read or lacks
        one of :data:`REQUIRED_ARRAYS`, arrays of different lengths, or a
        ``summary.json`` that is not JSON.  The message names the file.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunReadError(f"{str(run_dir)!r}: no such run directory")
    log = next((run_dir / f for f in LOG_FILES if (run_dir / f).is_file()), None)
    if log is None:
        raise RunReadError(f"{str(run_dir)!r}: no {' or '.join(LOG_FILES)} in it (is it a run directory of amv-sim?)")
    metadata: dict[str, Any] = {}
    if log.suffix == ".npz":
        arrays, metadata = _read_npz(log)
    else:
        arrays = _read_csv(log)
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise RunReadError(f"{str(log)!r}: no {', '.join(missing)} in the log (it has {', '.join(sorted(arrays)) or 'nothing'})")
    out: dict[str, np.ndarray] = {}
    n = np.asarray(arrays["t"]).reshape(-1).shape[0]
    for name, value in arrays.items():
        value = np.asarray(value)
        if value.ndim == 0 or value.shape[0] != n:
            raise RunReadError(f"{str(log)!r}: array {name!r} has shape {value.shape}, t has {n} rows")
        if name in _SCALAR_ARRAYS:
            value = value.reshape(-1)
        elif value.ndim == 1:
            value = value[:, None]
        elif value.ndim > 2:
            value = value.reshape(value.shape[0], -1)
        if value.shape[0] != n:
            raise RunReadError(f"{str(log)!r}: array {name!r} has shape {value.shape}, t has {n} rows")
        out[name] = value
    summary: dict[str, Any] = {}
    summary_path = run_dir / SUMMARY_FILE
    if summary_path.is_file():
        try:
            summary = json.loads(files.read_input(summary_path, field=SUMMARY_FILE).decode("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise RunReadError(f"{str(summary_path)!r}: not readable JSON ({getattr(exc, 'problem', None) or exc})") from None
        if not isinstance(summary, dict):
            raise RunReadError(f"{str(summary_path)!r}: expected a JSON object, got {type(summary).__name__}")
    return RunLog(arrays=out, summary=summary, source=log, metadata=metadata)
