"""Run directories: write a simulation :class:`Result` to disk.

A run directory holds

``log.npz``
    The full-rate log, lossless: one array per quantity of
    :data:`amv_codegen.contract.layouts.LOG_ARRAYS` (:data:`LOG_ARRAYS`),
    named as the attributes of ``Result``, one row per control period,
    float64 or bool, bit for bit the arrays of the ``Result``; and
    ``metadata``, a JSON text (0-d string array) with the unit, meaning and
    column names of every array and the run's model, scenario, control period
    and target.  Read it with :func:`read_log` (``amv_codegen.sim.read_log``),
    which decodes either format:

    * **encoded** (the default; metadata ``version`` 2, about 7 MB for the
      paper's 120 s run instead of 59 MB): each stored array is the member
      ``<name>.enc``, a uint8 vector of the column streams of
      :mod:`amv_codegen.sim.logcodec` (integer deltas of the bit patterns,
      byte planes, zlib), described under the metadata's ``storage``;
      ``chi_measured``/``dchi_measured`` equal to ``chi``/``dchi`` (no
      ``[sensing]``) are stored once (``"same"``), and ``ee_pos_err``,
      ``ee_euler_err`` are recomputed from ``ee_pos_ref``/``ee_euler_ref`` and
      ``ee_pos``/``ee_euler`` (``"derived"``, with a CRC-32 of the values to
      check).  The writer falls back to encoding an array whenever the
      shortcut would not give it back bit for bit.
    * **plain** (``write_run(..., log_format="plain")``, ``amv-sim
      --log-format plain``; metadata ``version`` 1): every array as a plain
      ``.npy`` member, uncompressed, for ``np.load`` alone.

    A damaged or edited file is refused by :func:`read_log` with one
    :class:`LogFormatError` naming the file and the array.
``summary.json``
    ``Result.summary()`` made JSON-safe (numpy scalars and arrays become
    numbers and lists, non-finite floats become ``null``).
``log.csv`` (only when asked: ``write_run(..., csv=True)``, ``amv-sim --csv``)
    The same data as one table with a single header row, optionally only
    every ``csv_every``-th row; vector quantities are split into numbered
    columns (``chi_0 .. chi_{nq-1}``, ...).  Floats are written with ``repr``
    (the shortest text that reads back to the same float64), booleans as
    ``0``/``1``.  Text is slow to write (~5 s for the 120 000 rows of the
    benchmark run): the binary log is the default.

``RUN.json``
    The record of a finished run directory: ``{"tool": "amv-codegen",
    "files": [...]}``, the files this run wrote.

The figures are written by :mod:`amv_codegen.sim.plots` (``write_run(...,
figures=True)`` writes them as part of the run directory).

Complete or marked incomplete
-----------------------------
:class:`RunDirectory` writes every run directory (``amv-sim``, also its
``--batch``) in place, in this order:

1. the marker ``INCOMPLETE`` (which lists every file of this tool that may be
   in the directory);
2. the previous run's files are removed (see below);
3. each file is written to ``.partial-<name>`` and renamed to ``<name>``
   (so no file is ever seen half-written under its own name);
4. ``RUN.json``, then ``INCOMPLETE`` is removed.

A write that fails or is killed therefore leaves either no directory or one
with ``INCOMPLETE`` in it, never one that looks finished.

Reusing a directory
-------------------
A run directory may be a new directory, an empty one, or one that holds a
previous run of this tool: every entry in it is ``RUN.json``, ``INCOMPLETE``,
a file one of them lists, or the ``.partial-`` name of one.  The previous
run's files are then removed before the new ones are written, so none of
them (a ``batch.npz`` of an earlier batch, a figure of a run with plots)
survives looking current.  A directory holding anything else (user files, or
a run written before ``RUN.json`` existed) is refused with
:class:`RunDirError` before anything in it is touched: this module never
deletes a file it did not record.

:func:`json_safe` is the one JSON sanitiser of the package (the stability
and tuning reports use it too) and :func:`new_run_dir` the one naming rule
of default run directories (``runs/<label>-<YYYYmmdd-HHMMSS>[-k]/``) for
every command.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import re
import zlib
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.spec import files as _files
from amv_codegen.sim import logcodec
from amv_codegen.sim.runfiles import CSV_FILE, FIGURE_FILES, FIGURE_INPUTS, ROTOR_FIGURE, RUN_FILES, figure_files

__all__ = [
    "LOG_ARRAYS",
    "LOG_METADATA_KEY",
    "FLOAT_ARRAYS",
    "BOOL_ARRAYS",
    "RUNS_ROOT",
    "log_arrays",
    "csv_columns",
    "CSV_CHUNK_ROWS",
    "write_npz",
    "read_log",
    "LogFormatError",
    "LOG_FORMATS",
    "LOG_FORMAT_VERSIONS",
    "ENCODED_SUFFIX",
    "log_metadata",
    "log_fields_markdown",
    "readme_with_log_table",
    "README_TABLE_MARKERS",
    "write_csv",
    "write_summary",
    "json_safe",
    "write_run",
    "RUN_FILES",
    "CSV_FILE",
    "INCOMPLETE",
    "RUN_RECORD",
    "RunDirError",
    "check_run_dir",
    "RunDirectory",
    "FigureWorker",
    "FIGURE_FILES",
    "ROTOR_FIGURE",
    "FIGURE_INPUTS",
    "figure_files",
    "RUN_DIR_TIME_FORMAT",
    "new_run_dir",
    "add_run_file",
]

#: Float arrays, in CSV column order (1-D: one column; 2-D: numbered columns): the
#: ``"float"`` arrays of :data:`amv_codegen.contract.layouts.LOG_ARRAYS`.
FLOAT_ARRAYS: tuple[str, ...] = tuple(a.name for a in layouts.LOG_ARRAYS if a.kind == "float")
#: Boolean flags, one per control period (the integer fields of the log registry).
BOOL_ARRAYS: tuple[str, ...] = tuple(a.name for a in layouts.LOG_ARRAYS if a.kind == "bool")
#: Every array of ``log.npz`` (the names of :data:`amv_codegen.contract.layouts.LOG_ARRAYS`).
LOG_ARRAYS: tuple[str, ...] = FLOAT_ARRAYS + BOOL_ARRAYS
#: Key of the JSON metadata in ``log.npz`` (never the name of a log array).
LOG_METADATA_KEY = "metadata"
assert LOG_METADATA_KEY not in LOG_ARRAYS
#: Parent of the default run directories (relative to the working directory).
RUNS_ROOT = Path("runs")

#: float arrays with one value per row (1-D arrays)
_SCALAR_PER_ROW = {a.name for a in layouts.LOG_ARRAYS if a.kind == "float" and a.cols == 1}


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
    for f in layouts.ROTOR_LOG_FIELDS:  # runs flown on rotors; not in log.csv (its columns are LOG_ARRAYS')
        value = getattr(result, f.name, None)
        if value is not None:
            out[f.name] = np.asarray(value, dtype=np.float64 if f.ctype == "double" else np.int64)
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


#: The formats of ``log.npz``: ``"encoded"`` (the default) and ``"plain"`` (``np.load`` alone reads it).
LOG_FORMATS = ("encoded", "plain")
#: The metadata's ``version`` of each format.
LOG_FORMAT_VERSIONS = {"plain": 1, "encoded": 2}
#: Suffix of the member holding an encoded array (``chi.enc``): never a plain array's name.
ENCODED_SUFFIX = ".enc"


class LogFormatError(ValueError):
    """A ``log.npz`` that cannot be read back as written: not an npz, damaged, edited, or of a newer format."""


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """``a`` and ``b`` hold the same bytes (NaNs and signed zeros included)."""
    return (a.shape == b.shape and a.dtype == b.dtype
            and np.array_equal(np.ascontiguousarray(a).view(np.uint8), np.ascontiguousarray(b).view(np.uint8)))


def _derived(name: str, arrays: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """``ee_pos_err``/``ee_euler_err`` recomputed from the reference and the EE pose in ``arrays`` (else None)."""
    from amv_codegen.sim.result import ee_errors

    need = ("ee_pos_ref", "ee_euler_ref", "ee_pos", "ee_euler")
    if name not in ("ee_pos_err", "ee_euler_err") or any(k not in arrays for k in need):
        return None
    pos_err, euler_err = ee_errors(*(arrays[k] for k in need))
    return pos_err if name == "ee_pos_err" else euler_err


def _storage_plan(arrays: Mapping[str, np.ndarray]) -> dict[str, str]:
    """How each array is stored in the encoded format: ``"same"`` (as its source), ``"derived"`` or ``"encoded"``."""
    from amv_codegen.sim.result import MEASURED_FROM

    plan = {}
    for name, arr in arrays.items():
        source = MEASURED_FROM.get(name)
        if source in arrays and _same_bits(arr, arrays[source]):
            plan[name] = "same"
            continue
        again = _derived(name, arrays)
        plan[name] = "derived" if again is not None and _same_bits(arr, again) else "encoded"
    return plan


def write_npz(arrays: Mapping[str, np.ndarray], path: str | Path, *, metadata: Mapping[str, Any] | None = None,
              log_format: str = "plain") -> Path:
    """Write the arrays to an ``.npz`` file, plain or encoded (see the module's ``log.npz``).

    Parameters
    ----------
    arrays : mapping of str to numpy.ndarray
    path : str or Path
    metadata : mapping, optional
        Stored as JSON text under :data:`LOG_METADATA_KEY` (a 0-d unicode
        array, loadable without ``allow_pickle``); with ``log_format="encoded"``
        its ``version`` becomes 2 and ``storage`` says how each array is stored.
    log_format : {"plain", "encoded"}, optional
        ``"plain"`` (default here; :func:`write_run` defaults to ``"encoded"``):
        every array as an ``.npy`` member, uncompressed.  ``"encoded"``: the
        lossless codec of :mod:`amv_codegen.sim.logcodec`, the redundant arrays
        stored once; read it with :func:`read_log`.

    Returns
    -------
    Path
        ``path``.
    """
    if log_format not in LOG_FORMATS:
        raise ValueError(f"log_format must be one of {', '.join(LOG_FORMATS)}, got {log_format!r}")
    path = Path(path)
    out = {k: np.asarray(v) for k, v in arrays.items()}
    if LOG_METADATA_KEY in out:
        raise ValueError(f"an array is called {LOG_METADATA_KEY!r}, the metadata's key")
    meta = None if metadata is None else dict(metadata)
    if log_format == "encoded":
        meta = dict(meta or {})
        meta["version"] = LOG_FORMAT_VERSIONS["encoded"]
        storage: dict[str, dict[str, Any]] = {}
        members: dict[str, np.ndarray] = {}
        for name, how in _storage_plan(out).items():
            if how == "same":
                from amv_codegen.sim.result import MEASURED_FROM

                storage[name] = {"stored": "same", "as": MEASURED_FROM[name]}
            elif how == "derived":
                storage[name] = {"stored": "derived", "crc32": logcodec.raw_crc32(out[name])}
            else:
                data, info = logcodec.encode(out[name])
                storage[name] = {"stored": "encoded", **info}
                members[name + ENCODED_SUFFIX] = np.frombuffer(data, dtype=np.uint8)
        meta["storage"] = storage
        out = members
    if meta is not None:
        out[LOG_METADATA_KEY] = np.array(json.dumps(json_safe(meta), allow_nan=False))
    with open(path, "wb") as fh:
        np.savez(fh, **out)
    return path


def log_metadata(result, arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """What ``log.npz`` says about its arrays and the run.

    Parameters
    ----------
    result : Result
    arrays : mapping of str to numpy.ndarray
        As returned by :func:`log_arrays`.

    Returns
    -------
    dict
        ``format`` (``"amv-codegen log"``), ``version`` (1, the plain format; :func:`write_npz`
        makes it 2 for the encoded one), ``model``,
        ``scenario``, ``control_period_s``, ``rows``, ``target`` (6,),
        ``joint_units`` (n,) and ``arrays``: for each array its ``unit``,
        ``doc``, ``kind`` (``"float"``/``"bool"``) and ``columns`` (its
        ``log.csv`` column names).
    """
    scenario = getattr(result, "scenario", None)
    described = {}
    for a in layouts.LOG_ARRAYS:
        if a.name in arrays:
            described[a.name] = {"unit": a.unit, "doc": a.doc, "kind": a.kind, "columns": csv_columns({a.name: arrays[a.name]})}
    return {
        "format": "amv-codegen log",
        "version": 1,
        "model": str(getattr(result, "model_name", "")),
        "scenario": getattr(scenario, "name", None),
        "control_period_s": getattr(scenario, "control_period", None),
        "rows": int(arrays["t"].shape[0]),
        "target": [float(v) for v in np.asarray(getattr(result, "target", []), dtype=float).reshape(-1)],
        "joint_units": list(getattr(result, "joint_units", ())),
        "arrays": described,
    }


def read_log(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a ``log.npz`` written by :func:`write_run`, in either format (``amv_codegen.sim.read_log``).

    Parameters
    ----------
    path : str or Path
        The file, or the run directory holding it.

    Returns
    -------
    arrays : dict of str to numpy.ndarray
        The log arrays (:data:`LOG_ARRAYS` names, then any rotor arrays), as the
        ``Result`` held them, bit for bit.
    metadata : dict
        :func:`log_metadata` (empty for a plain file without it); an encoded
        file's also has ``storage``.

    Raises
    ------
    FileNotFoundError
        No such file.
    LogFormatError
        Not an npz file, a damaged one (a zip or zlib check fails), an edited
        one (a decoded array differs from its CRC-32, a member or description
        is missing), or a format newer than this version reads; one line
        naming the file and the array.
    """
    import zipfile

    path = Path(path)
    if path.is_dir():
        path = path / "log.npz"
    where = str(path)
    try:
        with _BoundedNpz(path, where) as z:
            meta = json.loads(str(z[LOG_METADATA_KEY])) if LOG_METADATA_KEY in z.files else {}
            if not isinstance(meta, dict):
                raise LogFormatError(f"{where!r}: the metadata is not a JSON object")
            version = meta.get("version", 1)
            if version == LOG_FORMAT_VERSIONS["plain"]:
                arrays = {k: z[k] for k in z.files if k != LOG_METADATA_KEY}
            elif version == LOG_FORMAT_VERSIONS["encoded"]:
                arrays = _decode_members(z, meta, where)
            else:
                raise LogFormatError(f"{where!r}: log format version {version!r} (this version of amv-codegen reads "
                                     f"{', '.join(map(str, sorted(LOG_FORMAT_VERSIONS.values())))})")
    except FileNotFoundError:
        raise
    except LogFormatError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, KeyError, TypeError, EOFError, OSError) as exc:
        raise LogFormatError(f"{where!r}: not a readable log.npz, damaged or modified ({type(exc).__name__}: {exc})") from None
    return arrays, meta


#: A deflated ``log.npz`` member inflating to more than this many times its size ...
BOMB_RATIO = 100
#: ... and more than this many bytes is refused as a decompression bomb (float logs compress about 1.1-5x).
BOMB_BYTES = 64 * 2**20


class _BoundedNpz:
    """The members of an ``.npz`` file, each read only after its claims are checked (no allocation from a lie).

    What ``np.load`` does, less its trust: a member's ``.npy`` header declares a shape and dtype,
    and ``np.load`` allocates them.  Here the declared bytes must equal what the zip directory
    says the member holds, a deflated member may not claim more than deflate can inflate
    (:data:`~amv_codegen.spec.files.DEFLATE_MAX_RATIO`, a decompression bomb), and all members
    (and the arrays decoded from them) together stay under
    :func:`~amv_codegen.spec.files.memory_budget`; a member is then inflated in bounded steps, never
    past its declared size.  Object arrays are refused (no pickle).
    """

    def __init__(self, path: Path, where: str):
        import zipfile

        self.where, self.left = where, _files.memory_budget()
        size = path.stat().st_size  # FileNotFoundError propagates
        if not path.is_file():
            raise LogFormatError(f"{where!r}: not a regular file")
        self._zip = zipfile.ZipFile(path)
        self._infos = {i.filename[:-4]: i for i in self._zip.infolist() if i.filename.endswith(".npy")}
        self.files = list(self._infos)
        for name, info in self._infos.items():
            # this package stores its members uncompressed; a deflated one (np.savez_compressed) inflating
            # beyond BOMB_RATIO x its size and BOMB_BYTES is a decompression bomb: no log compresses so
            inflated = info.compress_type != zipfile.ZIP_STORED and (
                info.file_size > _files.DEFLATE_MAX_RATIO * info.compress_size + 1024
                or (info.file_size > BOMB_RATIO * info.compress_size and info.file_size > BOMB_BYTES))
            if info.compress_size > size or inflated:
                raise LogFormatError(f"{where!r}: member {name!r} claims {info.file_size} bytes from "
                                     f"{info.compress_size} compressed (a decompression bomb, or a damaged file)")

    def __enter__(self) -> "_BoundedNpz":
        return self

    def __exit__(self, *exc) -> None:
        self._zip.close()

    def __contains__(self, name: str) -> bool:
        return name in self._infos

    def __getitem__(self, name: str) -> np.ndarray:
        info = self._infos[name]
        with self._zip.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh, max_header_size=10000)
            else:
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh, max_header_size=10000)
            if dtype.hasobject:
                raise LogFormatError(f"{self.where!r}: member {name!r} holds Python objects (refused, no pickle)")
            count = math.prod(int(s) for s in shape)
            nbytes = count * dtype.itemsize
            if nbytes != info.file_size - fh.tell():
                raise LogFormatError(f"{self.where!r}: member {name!r} declares shape {tuple(shape)} of {dtype.str} "
                                     f"({nbytes} bytes), the file holds {info.file_size - fh.tell()}")
            if nbytes > self.left:
                raise LogFormatError(f"{self.where!r}: member {name!r} is {_files.format_size(nbytes)}, more than "
                                     f"the {_files.format_size(self.left)} a log may take in memory")
            buf = bytearray(nbytes)
            view, pos = memoryview(buf), 0
            while pos < nbytes:  # bounded steps: never inflates past the declared size
                chunk = fh.read(min(1 << 24, nbytes - pos))
                if not chunk:
                    raise LogFormatError(f"{self.where!r}: member {name!r} is truncated")
                view[pos:pos + len(chunk)] = chunk
                pos += len(chunk)
            if fh.read(1):
                raise LogFormatError(f"{self.where!r}: member {name!r} holds more than its header declares")
        self.left -= nbytes
        arr = np.frombuffer(buf, dtype=dtype, count=count)
        return arr.reshape(shape, order="F" if fortran else "C")


def _decode_members(z, meta: Mapping[str, Any], where: str) -> dict[str, np.ndarray]:
    """The arrays of an encoded ``log.npz`` (open as ``z``), in the order of its ``storage``."""
    storage = meta.get("storage")
    if not isinstance(storage, dict):
        raise LogFormatError(f"{where!r}: an encoded log without its storage description")
    arrays: dict[str, np.ndarray] = {}
    later = []
    for name, how in storage.items():
        kind = how.get("stored") if isinstance(how, dict) else None
        if kind == "encoded":
            member = name + ENCODED_SUFFIX
            if member not in z.files:
                raise LogFormatError(f"{where!r}: array {name!r}: its member {member!r} is missing")
            try:
                arrays[name] = logcodec.decode(z[member], how, limit=z.left)
                z.left -= arrays[name].nbytes
            except logcodec.CodecError as exc:
                raise LogFormatError(f"{where!r}: array {name!r}: {exc} (the file is damaged or was modified)") from None
        elif kind in ("same", "derived"):
            later.append((name, how))
        else:
            raise LogFormatError(f"{where!r}: array {name!r}: unknown storage {kind!r}")
    for name, how in later:
        if how["stored"] == "same":
            source = how.get("as")
            if source not in arrays:
                raise LogFormatError(f"{where!r}: array {name!r} is stored as {source!r}, which the file does not hold")
            arrays[name] = arrays[source].copy()
        else:
            value = _derived(name, arrays)
            if value is None:
                raise LogFormatError(f"{where!r}: array {name!r} cannot be derived from the arrays the file holds")
            if logcodec.raw_crc32(value) != how.get("crc32"):
                raise LogFormatError(f"{where!r}: array {name!r}: the values derived from the log do not match "
                                     "their CRC-32 (the file is damaged or was modified)")
            arrays[name] = value
    return {name: arrays[name] for name in storage}


#: The lines around the generated table of the log's arrays in README.md.
README_TABLE_MARKERS = ("<!-- log-arrays: generated by amv_codegen.sim.io.log_fields_markdown(), `make docs` -->\n",
                        "<!-- /log-arrays -->\n")


def readme_with_log_table(text: str) -> str:
    """``text`` (README.md) with the table between :data:`README_TABLE_MARKERS` regenerated.

    Parameters
    ----------
    text : str

    Returns
    -------
    str
        The same text with :func:`log_fields_markdown` between the markers.

    Raises
    ------
    ValueError
        The markers are missing.
    """
    begin, end = README_TABLE_MARKERS
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise ValueError("README.md has no generated log table (its markers are missing)")
    return text[: i + len(begin)] + log_fields_markdown() + text[j:]


def log_fields_markdown(n_joints: int = 2) -> str:
    """The table of the log's arrays for README.md (generated, so that it cannot drift from the registry).

    Parameters
    ----------
    n_joints : int, optional
        Arm joints for the column counts shown (default 2, the bundled benchmark).

    Returns
    -------
    str
        A Markdown table: array (``log.npz`` key, ``Result`` attribute), columns,
        unit, meaning; in :data:`LOG_ARRAYS` order (also the order of ``log.csv``).
    """
    sizes = layouts.symbolic_sizes(n_joints)
    lines = ["| array | columns | unit | meaning |", "|---|---|---|---|"]
    for a in layouts.LOG_ARRAYS:
        cols = a.cols if isinstance(a.cols, int) else f"{a.cols} ({sizes[a.cols]})"
        doc = a.doc + ("; computed in Python (not logged by C)" if a.derived else "")
        lines.append(f"| `{a.name}` | {cols} | {a.unit} | {doc} |")
    return "\n".join(lines) + "\n"


#: Rows of ``log.csv`` formatted at a time.  The writer's extra memory is one
#: chunk's Python floats and text (about 25 MB for 10 000 rows of the
#: benchmark's 55 columns), not the whole log's (270 MB at 120 s).
CSV_CHUNK_ROWS = 10_000


def write_csv(arrays: Mapping[str, np.ndarray], path: str | Path, *, chunk_rows: int = CSV_CHUNK_ROWS) -> Path:
    """Write the arrays as one CSV table (one header row, one row per period).

    Floats are written with ``repr`` (round-trip exact; ``nan``/``inf`` as
    such), the boolean flags as ``0``/``1``.

    Parameters
    ----------
    arrays : mapping of str to numpy.ndarray
        As returned by :func:`log_arrays`.
    path : str or Path
    chunk_rows : int, optional
        Rows formatted at a time, :data:`CSV_CHUNK_ROWS` by default; the
        text does not depend on it.

    Returns
    -------
    Path
        ``path``.
    """
    if chunk_rows < 1:
        raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
    path = Path(path)
    n = arrays["t"].shape[0]
    float_names = [k for k in FLOAT_ARRAYS if k in arrays]
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(",".join(csv_columns(arrays)) + "\n")
        for start in range(0, n, chunk_rows):
            rows = slice(start, min(start + chunk_rows, n))
            m = rows.stop - rows.start
            floats = np.column_stack([arrays[k][rows].reshape(m, -1) for k in float_names])
            flags = np.column_stack([arrays[k][rows].reshape(m, -1) for k in BOOL_ARRAYS]).astype(np.int8)
            # tolist() gives Python floats, whose repr is the shortest round-trip text
            fh.writelines(
                ",".join(map(repr, fr)) + "," + ",".join(map(str, br)) + "\n"
                for fr, br in zip(floats.tolist(), flags.tolist())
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


#: Marker file present while a run directory is being written (and left by a failed write).
INCOMPLETE = "INCOMPLETE"
#: Record of a finished run directory: the tool and the files it wrote.
RUN_RECORD = "RUN.json"
#: ``tool`` of :data:`RUN_RECORD` and :data:`INCOMPLETE`: what recognises a directory as one of ours.
_TOOL = "amv-codegen"
#: Prefix of a file while it is written (renamed to its own name once complete).
_PARTIAL = ".partial-"


class RunDirError(ValueError):
    """A path that may not be written as a run directory (a file, or a directory holding other files)."""


def _recorded_files(marker: Path) -> list[str] | None:
    """The files listed by a :data:`RUN_RECORD` or :data:`INCOMPLETE` of this tool; None if it is not one."""
    try:
        record = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("tool") != _TOOL or not isinstance(record.get("files"), list):
        return None
    # only plain names inside the directory: a record can never make us delete elsewhere
    return [f for f in record["files"] if isinstance(f, str) and f not in ("", ".", "..") and Path(f).name == f]


def check_run_dir(path: str | Path) -> list[str]:
    """Check that a path may be written as a run directory.

    Parameters
    ----------
    path : str or Path
        A new directory, an empty one or one that holds a previous run of this
        tool (every entry is :data:`RUN_RECORD`, :data:`INCOMPLETE`, a file one
        of them lists, or the partial name of one; never a subdirectory).

    Returns
    -------
    list of str
        The previous run's entries in it (empty for a new or empty directory),
        which :class:`RunDirectory` removes before writing.

    Raises
    ------
    RunDirError
        ``path`` is not a directory, or holds entries this tool did not write.
    OSError
        The directory cannot be listed.
    """
    path = Path(path)
    if not path.exists():
        return []
    if not path.is_dir():
        raise RunDirError(f"{str(path)!r} exists and is not a directory")
    entries = sorted(e.name for e in path.iterdir())
    ours = {_PARTIAL + INCOMPLETE, _PARTIAL + RUN_RECORD}
    for marker in (RUN_RECORD, INCOMPLETE):
        files = _recorded_files(path / marker)
        if files is not None:
            ours.update((marker, *files), (_PARTIAL + f for f in files))
    # a directory is never ours, even under a recorded name: only files are ever removed
    foreign = [e for e in entries if e not in ours or (path / e).is_dir()]
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise RunDirError(
            f"{str(path)!r} is not empty and not a run directory of this tool (it holds {shown}); "
            "choose a new or empty directory, nothing was changed"
        )
    return entries


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = _files.claim(path.with_name(_PARTIAL + path.name))  # a link planted at the name is removed, not followed
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    _files.commit(tmp, path)


class RunDirectory:
    """Write a run directory so that it is complete or marked :data:`INCOMPLETE`.

    Used as a context manager: entering checks the directory
    (:func:`check_run_dir`), creates it, writes :data:`INCOMPLETE` and removes
    the previous run's files; :meth:`write` writes each file under a partial
    name and renames it; a clean exit writes :data:`RUN_RECORD` and removes
    :data:`INCOMPLETE`.  An exception leaves :data:`INCOMPLETE` in place (and
    no partial file) and propagates.

    Parameters
    ----------
    path : str or Path
        The run directory; created with its parents if needed.
    files : iterable of str
        Every file this run will write (plain names).
    """

    def __init__(self, path: str | Path, files: Iterable[str]):
        self.path = Path(path)
        self.files = tuple(files)
        self.written: dict[str, Path] = {}
        self._claimed: set[str] = set()

    def __enter__(self) -> "RunDirectory":
        previous = check_run_dir(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        # the marker lists the previous files too: if this write dies before they are
        # removed, the next reuse still recognises them as ours
        earlier = {e for e in previous if e not in (INCOMPLETE, RUN_RECORD) and not e.startswith(_PARTIAL)}
        listed = sorted(set(self.files) | earlier)
        _write_json_atomic(self.path / INCOMPLETE, {"tool": _TOOL, "files": listed})
        for name in previous:
            if name != INCOMPLETE:
                (self.path / name).unlink(missing_ok=True)
        return self

    def partial(self, name: str) -> Path:
        """The path ``name`` is written under before it is renamed (``.partial-<name>``)."""
        return self.path / (_PARTIAL + name)

    def claim(self, name: str) -> Path:
        """:meth:`partial`, created afresh and exclusively (:func:`~amv_codegen.spec.files.claim`), for another writer."""
        self._claimed.add(name)
        return _files.claim(self.partial(name))

    def write(self, name: str, writer: Callable[[Path], Any]) -> Path:
        """Write one file of the run: ``writer(partial_path)``, then rename it to ``name``.

        Parameters
        ----------
        name : str
            One of ``files``.
        writer : callable
            Writes the file at the path it is given.

        Returns
        -------
        Path
            The file's path in the run directory.
        """
        if name not in self.files:
            raise ValueError(f"{name!r} is not one of the run's files {self.files}")
        final, tmp = self.path / name, self.partial(name)
        try:
            if name not in self._claimed:  # never write through a link planted at the partial name
                _files.claim(tmp)
            writer(tmp)
            _files.commit(tmp, final)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self.written[name] = final
        return final

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            _write_json_atomic(self.path / RUN_RECORD, {"tool": _TOOL, "files": list(self.written)})
            (self.path / INCOMPLETE).unlink()
        return False


def write_run(result, out_dir: str | Path, *, figures: bool = False, csv: bool = False,
              csv_every: int = 1, log_format: str = "encoded", figure_worker: "FigureWorker | None" = None
              ) -> dict[str, Path]:
    """Write the run directory of a result.

    Writes ``log.npz`` (the full-rate log with its metadata), ``summary.json``
    and, when asked, ``log.csv`` and the figures.  The directory is complete or
    marked incomplete, and a previous run's files in it are replaced, as
    :class:`RunDirectory` says.

    Parameters
    ----------
    result : Result
        A simulation result (also a diverged one: its arrays hold the periods
        up to the divergence).
    out_dir : str or Path
        The run directory: new (created with its parents), empty or holding a
        previous run of this tool.
    figures : bool, optional
        Also write :data:`amv_codegen.sim.plots.FIGURE_FILES` (drawn from every
        row of the result); default False.  On POSIX (not macOS) with two or
        more cores and no other thread running, ``log.npz`` and all figures but
        the last are written by forked child processes meanwhile (a file whose
        child fails is written again here, raising its error); the files are
        the same.
    csv : bool, optional
        Also write ``log.csv`` (:func:`write_csv`); default False.
    csv_every : int, optional
        ``log.csv`` keeps rows ``0, csv_every, 2 csv_every, ...`` (every
        ``csv_every``-th control period; the last row only when it falls on
        the stride); default 1, every row.  ``log.npz`` always keeps every row.
    log_format : {"encoded", "plain"}, optional
        The format of ``log.npz`` (module docstring): ``"encoded"`` (default,
        lossless, about an eighth of the size) or ``"plain"`` (``np.load``
        reads it alone).  :func:`read_log` reads both.
    figure_worker : FigureWorker, optional
        A :class:`FigureWorker` started earlier (it imported matplotlib
        meanwhile): it draws the figures while this process writes the rest,
        and this process never imports matplotlib (unless a figure fails
        there: it is then drawn here, raising its error).  Closed on return.

    Returns
    -------
    dict of str to Path
        File name to path: ``log.npz``, ``summary.json`` (``result.summary()``),
        ``log.csv`` and the figures when written.

    Raises
    ------
    ValueError
        The result's arrays are inconsistent, ``csv_every`` is not an integer >= 1 or
        ``log_format`` is unknown (nothing is written).
    RunDirError
        ``out_dir`` holds files that are not a previous run's (nothing is changed).
    OSError
        The directory cannot be written (it is then left with ``INCOMPLETE``).

    Examples
    --------
    >>> from amv_codegen import sim
    >>> from amv_codegen.sim import io
    >>> paths = io.write_run(sim.run(duration=1.0), "runs/short", figures=True)  # doctest: +SKIP
    >>> arrays, meta = io.read_log("runs/short")  # doctest: +SKIP
    """
    if isinstance(csv_every, bool) or not isinstance(csv_every, (int, np.integer)) or csv_every < 1:
        raise ValueError(f"csv_every must be an integer >= 1, got {csv_every!r}")
    if log_format not in LOG_FORMATS:
        raise ValueError(f"log_format must be one of {', '.join(LOG_FORMATS)}, got {log_format!r}")
    arrays = log_arrays(result)  # check before creating anything
    makers: dict[str, Callable[[Path], Any]] = {
        "log.npz": lambda p: write_npz(arrays, p, metadata=log_metadata(result, arrays), log_format=log_format),
        "summary.json": lambda p: write_summary(result.summary(), p),
    }
    if csv:
        every = int(csv_every)
        makers[CSV_FILE] = lambda p: write_csv({k: v[::every] for k, v in arrays.items()}, p)
    forked: list[str] = []
    names: tuple[str, ...] = figure_files(result) if figures else ()

    def draw(name: str) -> Callable[[Path], Any]:  # a figure drawn in this process (matplotlib imported only then)
        def make(path: Path) -> Any:
            from amv_codegen.sim import plots

            return plots.figure_makers(result)[name](result, path)
        return make

    makers.update((name, draw(name)) for name in names)
    worker = figure_worker if names and figure_worker is not None and figure_worker.alive else None
    if names and worker is None and _can_fork():
        # the log and all figures but the last written by children, while this process draws the last
        from amv_codegen.sim import plots

        forked = ["log.npz", *names[:-1]]
        plots.warm_up()  # once here (a few ms when done already), not once per child
    try:
        with RunDirectory(out_dir, makers) as run_dir:
            children: dict[str, int] = {}
            sent = False
            try:  # the claims and the request inside: a signal meanwhile still stops the worker, removes them
                sent = worker is not None and worker.submit(result, {n: run_dir.claim(n) for n in names})
                for name in forked:
                    children[name] = _fork(makers[name], run_dir.claim(name))
                for name, make in makers.items():
                    if name not in children and not (sent and name in names):
                        run_dir.write(name, make)
                for name in forked:  # a child stays listed until reaped: an interrupt in the wait still stops it
                    run_dir.write(name, lambda p, pid=children[name], make=makers[name]: _join(pid, make, p))
                    del children[name]
                if sent:
                    drawn = worker.wait()
                    for name in names:  # a figure the worker did not write is drawn here (raising its error)
                        run_dir.write(name, lambda p, ok=drawn.get(name): None if ok and p.is_file() else makers[name](p))
            finally:  # an error or an interrupt: no child outlives the call, no partial file stays
                for name, pid in children.items():
                    _kill(pid)
                    run_dir.partial(name).unlink(missing_ok=True)
                if worker is not None:
                    worker.close()
                    for name in names:
                        if name not in run_dir.written:
                            run_dir.partial(name).unlink(missing_ok=True)
    finally:
        if figure_worker is not None:
            figure_worker.close()
    return dict(run_dir.written)


class FigureWorker:
    """A process forked early that imports matplotlib while this one runs, then draws a run's figures.

    ``amv-sim`` starts one before it loads the model: the child imports
    :mod:`amv_codegen.sim.plots` (~0.3 s of CPU, matplotlib) and warms up its
    mathtext parser on the other core while this process imports the simulator
    and runs; :func:`write_run` then sends it the arrays the figures read
    (:data:`FIGURE_INPUTS`, pickled to a temporary file whose name goes
    through a pipe) and the partial paths to write, and writes ``log.npz``
    meanwhile.  The worker draws the last figure
    itself and the others in forked children of its own, and answers which
    files it wrote.  It runs in its own process group, so that :meth:`close`
    stops it with its children; it exits by itself when this process closes
    the pipe (or exits) without sending anything.

    Only started where :func:`_can_fork` (POSIX fork, not macOS, two or more
    cores, no other thread); otherwise :attr:`alive` is False and
    :func:`write_run` draws the figures as without a worker.
    """

    def __init__(self) -> None:
        self.pid: int | None = None
        self._to_child = self._from_child = -1
        self._payload: str | None = None
        if not _can_fork():
            return
        r_req, w_req = os.pipe()
        r_ans, w_ans = os.pipe()
        pid = os.fork()
        if pid == 0:  # the worker: never return into the caller's code
            code = 1
            try:
                os.close(w_req)
                os.close(r_ans)
                os.setpgid(0, 0)
                code = _figure_worker(r_req, w_ans)
            finally:
                os._exit(code)
        os.close(r_req)
        os.close(w_ans)
        self.pid, self._to_child, self._from_child = pid, w_req, r_ans

    @property
    def alive(self) -> bool:
        """The worker was started and has not been closed."""
        return self.pid is not None

    def submit(self, result, paths: Mapping[str, Path]) -> bool:
        """Send the figures to draw: ``result``'s :data:`FIGURE_INPUTS` and ``{figure file: partial path}``.

        Returns False (nothing sent) when the worker is gone.
        """
        import pickle
        from types import SimpleNamespace

        if not self.alive:
            return False
        tracks = getattr(result, "reference", None) is not None
        view = SimpleNamespace(**{k: (getattr(result, k, None) if tracks or not k.endswith("_ref") else None)
                                  for k in FIGURE_INPUTS})
        import tempfile

        # through a file, so that this process goes on at once even while the worker still imports
        # matplotlib (a pipe takes 64 KB before it blocks); the worker removes it once read
        try:
            fd, name = tempfile.mkstemp(prefix="amv-figures-", suffix=".pickle")
            self._payload = name
            with os.fdopen(fd, "wb") as fh:
                pickle.dump((view, {k: str(v) for k, v in paths.items()}), fh, protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(self._to_child, "wb", closefd=True) as fh:
                self._to_child = -1
                fh.write(name.encode("utf-8"))
        except OSError:  # no temporary file, or the worker died: the figures are drawn here
            self.close()
            return False
        return True

    def wait(self) -> dict[str, bool]:
        """Wait for the worker's answer: ``{figure file: written}`` (empty if it died)."""
        if not self.alive:
            return {}
        try:
            with os.fdopen(self._from_child, "rb", closefd=True) as fh:
                self._from_child = -1
                answer = fh.read()
            pid, self.pid = self.pid, None
            os.waitpid(pid, 0)
            drawn = json.loads(answer.decode("utf-8")) if answer else {}
        except (OSError, ValueError):
            self.close()
            return {}
        return {str(k): bool(v) for k, v in drawn.items()} if isinstance(drawn, dict) else {}

    def close(self) -> None:
        """Stop the worker and its children if still running, reap it, close the pipes (idempotent)."""
        import signal

        if self._payload is not None:
            Path(self._payload).unlink(missing_ok=True)
            self._payload = None
        for fd in (self._to_child, self._from_child):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._to_child = self._from_child = -1
        if self.pid is not None:
            pid, self.pid = self.pid, None
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                _kill(pid)
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass


def _figure_worker(request_fd: int, answer_fd: int) -> int:
    """The worker's life: import and warm up plots, read one request, draw, answer; its exit status."""
    import pickle

    from amv_codegen.sim import plots

    plots.warm_up()
    with os.fdopen(request_fd, "rb") as fh:
        payload = fh.read().decode("utf-8")
    if not payload:  # closed without a request: nothing to draw
        return 0
    with open(payload, "rb") as fh:
        view, paths = pickle.load(fh)
    os.unlink(payload)
    makers = plots.figure_makers(view)
    names = [n for n in paths if n in makers]
    children = {n: _fork(lambda p, make=makers[n]: make(view, p), Path(paths[n])) for n in names[:-1]}
    drawn = {}
    for name in names[-1:]:
        try:
            makers[name](view, Path(paths[name]))
            drawn[name] = True
        except Exception:  # noqa: BLE001 - the caller draws it again and reports its error
            drawn[name] = False
    for name, pid in children.items():
        _, status = os.waitpid(pid, 0)
        drawn[name] = os.waitstatus_to_exitcode(status) == 0 and Path(paths[name]).is_file()
    with os.fdopen(answer_fd, "wb") as fh:
        fh.write(json.dumps(drawn).encode("utf-8"))
    return 0


def _can_fork() -> bool:
    """Whether figures may be drawn in forked children: POSIX fork (not macOS), 2+ cores, one thread.

    With another thread alive, a child could inherit a lock that thread held and
    never return; the figures are then drawn one after the other here.
    """
    import sys
    import threading

    return (hasattr(os, "fork") and sys.platform != "darwin" and (os.cpu_count() or 1) > 1
            and threading.active_count() == 1)


def _fork(make: Callable[[Path], Any], path: Path) -> int:
    """Start ``make(path)`` in a forked child; its pid (exit status 0: written, 1: failed)."""
    pid = os.fork()
    if pid == 0:  # the child: never return into the caller's code, never run its exit handlers
        code = 1
        try:
            make(path)
            code = 0
        finally:
            os._exit(code)
    return pid


def _join(pid: int, make: Callable[[Path], Any], path: Path) -> None:
    """Wait for the child writing ``path``; if it failed, write ``path`` here (so its error is raised here)."""
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0 or not path.is_file():
        make(path)


def _kill(pid: int) -> None:
    """Stop a child of :func:`_fork` (if still running) and reap it."""
    import signal

    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass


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


def add_run_file(path: str | Path, name: str, writer: Callable[[Path], Any], *,
                 ours: Callable[[Path], bool] | None = None) -> Path:
    """Write one more file into an existing run directory, recorded as the run's.

    What a later step adds to a finished run (``replay.html``, by
    :mod:`amv_codegen.replay`, also for runs written before it existed).  In a
    directory with :data:`RUN_RECORD`, ``name`` is added to the record first,
    then written under its partial name and renamed: a write that dies leaves
    only files the record lists, so the directory can still be reused.  A
    directory without a record (a run of an older version) gets the file
    without one.  A file ``name`` already there is replaced only when the
    record lists it or ``ours`` recognises it.

    Parameters
    ----------
    path : str or Path
        The run directory.
    name : str
        A plain file name.
    writer : callable
        Writes the file at the path it is given.
    ours : callable, optional
        ``ours(existing_path)`` is true for a file this tool wrote (e.g. it
        carries the writer's marker); by default only the record says so.

    Returns
    -------
    Path
        ``path / name``.

    Raises
    ------
    RunDirError
        ``path`` is not a directory, is still being written (:data:`INCOMPLETE`),
        or holds a ``name`` that is neither listed nor ``ours`` (a user's file: left untouched).
    OSError
        The file cannot be written (nothing but the record's entry is changed).
    """
    path = Path(path)
    if name in ("", ".", "..", RUN_RECORD, INCOMPLETE) or Path(name).name != name or name.startswith(_PARTIAL):
        raise ValueError(f"{name!r} is not a plain file name a run directory may hold")
    if not path.is_dir():
        raise RunDirError(f"{str(path)!r} is not a directory")
    if (path / INCOMPLETE).exists():
        raise RunDirError(f"{str(path)!r} is an incomplete run directory (it holds {INCOMPLETE}): run it again")
    record = path / RUN_RECORD
    files = _recorded_files(record) if record.exists() else None
    listed = files is not None and name in files
    if (path / name).exists() and not listed and not (ours is not None and (path / name).is_file() and ours(path / name)):
        raise RunDirError(f"{str(path / name)!r} exists and is not a file of this run; nothing was changed")
    if files is not None and name not in files:
        _write_json_atomic(record, {"tool": _TOOL, "files": [*files, name]})
    final, tmp = path / name, path / (_PARTIAL + name)
    try:
        writer(_files.claim(tmp))  # a link planted at the partial name is removed, never written through
        _files.commit(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return final
