"""The run's log on disk: ``log.npz`` (two formats) and ``log.csv``.

Written by :func:`amv_codegen.sim.rundir.write_run` into a run directory:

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
    numbers and lists, non-finite floats become ``null``).
``log.csv`` (only when asked: ``write_run(..., csv=True)``, ``amv-sim --csv``)
    The same data as one table with a single header row, optionally only
    every ``csv_every``-th row; vector quantities are split into numbered
    columns (``chi_0 .. chi_{nq-1}``, ...).  Floats are written with ``repr``
    (the shortest text that reads back to the same float64), booleans as
    ``0``/``1``.  Text is slow to write (~5 s for the 120 000 rows of the
    benchmark run): the binary log is the default.

The arrays and their order come from :data:`amv_codegen.contract.layouts.LOG_ARRAYS`;
the encoded members from :mod:`amv_codegen.sim.logcodec`.
"""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.spec import files as _files
import amv_codegen.sim.logcodec as logcodec
from amv_codegen.sim.reports import json_safe

__all__ = [
    "LOG_ARRAYS",
    "LOG_METADATA_KEY",
    "FLOAT_ARRAYS",
    "BOOL_ARRAYS",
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
    "write_csv",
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
    for name in layouts.FREEFLYER_ONLY_LOG_FIELDS:  # runs flown on the free-flyer base: q, v
        value = getattr(result, name, None)
        if value is not None:
            out[name] = np.asarray(value, dtype=np.float64)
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
