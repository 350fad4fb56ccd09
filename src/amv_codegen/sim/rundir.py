"""Run directories: a simulation :class:`Result` written to disk, complete or marked incomplete.

A run directory holds ``log.npz`` (and ``log.csv`` when asked; :mod:`amv_codegen.sim.logfile`),
``summary.json`` (:mod:`amv_codegen.sim.reports`), the figures when asked (drawn by
:mod:`amv_codegen.sim.plots`, in forked processes of :mod:`amv_codegen.sim.figures`) and

``RUN.json``
    The record of a finished run directory: ``{"tool": "amv-codegen",
    "files": [...]}``, the files this run wrote.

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

:func:`new_run_dir` is the one naming rule of default run directories
(``runs/<label>-<YYYYmmdd-HHMMSS>[-k]/``) for every command.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from amv_codegen.spec import files as _files
# the figure worker and the fork helpers it shares with write_run (which forks the log and figures)
from amv_codegen.sim.figures import FigureWorker, _can_fork, _fork, _join, _kill
from amv_codegen.sim.logfile import LOG_FORMATS, log_arrays, log_metadata, write_csv, write_npz
from amv_codegen.sim.reports import write_summary
from amv_codegen.sim.runfiles import CSV_FILE, figure_files

__all__ = [
    "RUNS_ROOT",
    "write_run",
    "INCOMPLETE",
    "RUN_RECORD",
    "RunDirError",
    "check_run_dir",
    "RunDirectory",
    "RUN_DIR_TIME_FORMAT",
    "new_run_dir",
    "add_run_file",
]

#: Parent of the default run directories (relative to the working directory).
RUNS_ROOT = Path("runs")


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
    >>> from amv_codegen.sim import read_log, rundir
    >>> paths = rundir.write_run(sim.run(duration=1.0), "runs/short", figures=True)  # doctest: +SKIP
    >>> arrays, meta = read_log("runs/short")  # doctest: +SKIP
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
            import amv_codegen.sim.plots as plots

            return plots.figure_makers(result)[name](result, path)
        return make

    makers.update((name, draw(name)) for name in names)
    worker = figure_worker if names and figure_worker is not None and figure_worker.alive else None
    if names and worker is None and _can_fork():
        # the log and all figures but the last written by children, while this process draws the last
        import amv_codegen.sim.plots as plots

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
