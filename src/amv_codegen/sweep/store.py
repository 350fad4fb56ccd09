"""The output directory of a sweep: Zarr (through xarray) and Parquet, written chunk by chunk, resumable.

Layout of ``DIR``::

    SWEEP.json          what the directory is: tool, spec hash, runs, chunks, state (written first)
    spec.toml           a copy of the specification
    results.zarr/       xarray Dataset, dimension ``run`` (one index per run), Zarr chunks of ``chunk_size`` runs
    metrics.parquet/    part-<chunk>.parquet: the scalar metrics and the parameters, one row per run;
                        after compaction, compacted.parquet (the finished chunks, sorted by run) and the
                        parts of the chunks finished since
    done/chunk-<k>.json completion marker of chunk k, written after its Zarr region and its Parquet part;
                        it records their sha256 (the part's size too), which --resume checks
    done/compacted.json the sha256, size and chunks of compacted.parquet (after a compaction)
    summary.json, report.md, sweep.png   when every chunk is done (the figure unless --no-plot)
    worst/run<i>/       a run directory (log.npz, summary.json, replay.html) per worst case of the report
                        (unless --no-replays; amv_codegen.sweep.worst)

The Zarr store is created in full before any run (metadata, the parameters
as coordinates, the time axis); data arrays are left unwritten (they read
as their fill value: NaN, -1 or False).  A chunk writes the region
``run = k*chunk_size .. (k+1)*chunk_size - 1``: exactly one Zarr chunk of each
array, so chunks never share a stored object and no lock is needed; its
Parquet part is one file, written under a hidden name and renamed; its
marker last.  A chunk without a marker is rerun on ``--resume`` and
overwrites its own region and part with the same values: nothing is lost
or duplicated whatever the moment the sweep was killed.  (The guarantee is
against a killed process; against a power cut the files would also need
fsync, which is not done.)

Compaction (:meth:`SweepStore.compact`, at the end of a sweep and at the
start of ``--resume``) merges the parts of the *marked* chunks (and an
earlier ``compacted.parquet``) into one ``compacted.parquet``: 10,000 runs in
chunks of 64 are 157 small files, 1e6 runs 15,625.  It never runs while a
chunk is in flight.  The new directory is written as
``.metrics.parquet.tmp``, renamed ``.metrics.parquet.new`` once complete,
then swapped in (``metrics.parquet`` -> ``.metrics.parquet.old``,
``.new`` -> ``metrics.parquet``, the old one removed); parts of unmarked
chunks are left out (those chunks rerun and write them again).  Each run's
row is in exactly one file at every moment a reader can see, and a sweep
killed during a compaction is repaired when reopened
(:meth:`SweepStore.recover`): a complete ``.new`` replaces a missing
``metrics.parquet``, otherwise it is dropped and the parts are intact.

Before a sweep is continued (``--resume``, :meth:`SweepStore.verify`), ``results.zarr`` must open
(else the directory is refused: :class:`OutputDirError`), and every done chunk's part (or
``compacted.parquet``) and the Zarr objects its marker lists must hold their recorded sha256; a
chunk whose files are missing or damaged loses its marker and runs again (said on stderr).

Before a new store is written its size is bounded (every array uncompressed) and refused when
larger than the free space of its file system (:meth:`SweepStore.check_disk`); the memory a design
needs is checked earlier, by :func:`amv_codegen.sweep.plan.plan_sweep`.

A directory is written only if it is new or empty, or if it holds a sweep
of the same spec hash and ``resume`` is asked for; anything else is refused
with :class:`OutputDirError` before anything is changed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.spec import files as _files
from amv_codegen.sweep import require
from amv_codegen.sweep.spec import ALWAYS_KEPT, SCALAR_METRICS, SERIES, VECTOR_METRICS

__all__ = ["SweepStore", "OutputDirError", "SWEEP_RECORD", "ZARR", "PARQUET", "COMPACTED", "DONE", "read_metrics",
           "open_results"]

SWEEP_RECORD = "SWEEP.json"
SPEC_COPY = "spec.toml"
ZARR = "results.zarr"
PARQUET = "metrics.parquet"
#: the one file a compaction leaves in ``metrics.parquet/``
COMPACTED = "compacted.parquet"
#: The record of :data:`COMPACTED` in ``done/`` (its sha256, size and chunks), written after the swap; a kill
#: before it leaves a record that does not match, and the compacted chunks run again on ``--resume``.
COMPACTED_RECORD = "compacted.json"
_COMPACT_TMP, _COMPACT_NEW, _COMPACT_OLD = (f".{PARQUET}.{x}" for x in ("tmp", "new", "old"))
DONE = "done"
SUMMARY = "summary.json"
REPORT = "report.md"
FIGURE = "sweep.png"
#: the worst cases' run directories (:mod:`amv_codegen.sweep.worst`)
WORST = "worst"
_TOOL = "amv-codegen"
_KIND = "sweep"
#: the entries this tool creates in an output directory (the only ones it ever removes)
OURS = (SWEEP_RECORD, SPEC_COPY, ZARR, PARQUET, DONE, SUMMARY, REPORT, FIGURE, WORST, _COMPACT_TMP, _COMPACT_NEW,
        _COMPACT_OLD)

#: fill value of the arrays of never-written runs, by dtype kind
_FILL = {"f": np.nan, "i": -1, "b": False}
_STOP_NAMES = {code: name for name, code, _ in layouts.STOP_REASONS}


class OutputDirError(ValueError):
    """An output directory that may not be written (not ours, another spec, or no ``--resume``); nothing was changed."""


def _atomic_json(path: Path, data) -> None:
    _files.write_text(path, json.dumps(data, indent=2) + "\n")  # exclusive temporary, fsync, rename


def _digest(path: Path) -> dict:
    """``{"sha256": ..., "bytes": ...}`` of a file."""
    import hashlib

    h, n = hashlib.sha256(), 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            n += len(block)
    return {"sha256": h.hexdigest(), "bytes": n}


def _json_or_none(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def _part_problem(path: Path, recorded) -> str | None:
    """What is wrong with a Parquet file against its record (``{"sha256", "bytes"}``); None if intact.

    A record without a hash (a marker of an earlier version) is checked by reading the file's footer.
    """
    if not path.is_file():
        return "is missing"
    if isinstance(recorded, dict) and "sha256" in recorded:
        got = _digest(path)
        if got["bytes"] != recorded.get("bytes") or got["sha256"] != recorded["sha256"]:
            return "is damaged (its sha256 is not the one recorded)"
        return None
    pq = require("pyarrow.parquet")
    try:
        pq.read_metadata(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow's ArrowInvalid, OSError ...
        return f"is damaged ({type(exc).__name__})"
    return None


def _record(path: Path):
    try:
        rec = json.loads((path / SWEEP_RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(rec, dict) or rec.get("tool") != _TOOL or rec.get("kind") != _KIND:
        return None
    return rec


def _param_columns(plan) -> dict:
    """Parquet columns of the parameters: a number per column (``path[i]`` for a vector's component)."""
    cols = {}
    for b, v in zip(plan.bindings, plan.values):
        if v.ndim == 1:
            cols[b.path] = v
        else:
            for c in range(v.shape[1]):
                cols[f"{b.path}[{c}]"] = v[:, c]
    return cols


class SweepStore:
    """The output directory of one plan; :meth:`open` checks it, creates or reopens it.

    Attributes
    ----------
    path : Path
    plan : SweepPlan
    """

    def __init__(self, path: Path, plan):
        self.path = Path(path)
        self.plan = plan
        self.zarr_path = self.path / ZARR
        self.parquet_path = self.path / PARQUET
        self.done_path = self.path / DONE
        #: what :meth:`verify` found on opening with ``resume`` (one line per chunk run again)
        self.notes: list[str] = []

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, path, plan, *, resume: bool, check_only: bool = False) -> "SweepStore":
        """Check ``path`` and make it ready for ``plan`` (with ``check_only``, check it and change nothing).

        Raises
        ------
        OutputDirError
            ``path`` is a file, a non-empty directory that is not a sweep output, a sweep of
            another spec hash, or this sweep without ``resume``.
        """
        path = Path(path)
        store = cls(path, plan)
        if path.exists() and not path.is_dir():
            raise OutputDirError(f"--out {str(path)!r} exists and is not a directory; nothing was changed")
        entries = sorted(e.name for e in path.iterdir()) if path.exists() else []
        if not entries:
            store.check_disk()  # before anything is written
            if not check_only:
                store._create()
            return store
        rec = _record(path)
        if rec is None:
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise OutputDirError(f"--out {str(path)!r} is not empty and not a sweep output (it holds {shown}); "
                                 "choose a new or empty directory, nothing was changed")
        if rec.get("spec_hash") != plan.spec_hash:
            raise OutputDirError(f"--out {str(path)!r} holds a sweep of another specification (spec hash "
                                 f"{str(rec.get('spec_hash'))[:12]}, this one {plan.spec_hash[:12]}: the spec, its "
                                 "scenario or the model changed); choose another directory, nothing was changed")
        if not resume:
            done = len(store.done_chunks()) if rec.get("state") == "ready" else 0
            raise OutputDirError(f"--out {str(path)!r} already holds this sweep ({done} of {plan.n_chunks} chunks done): "
                                 "pass --resume to continue it, or choose another directory; nothing was changed")
        store.notes = []
        if rec.get("state") != "ready" and not check_only:  # killed while the store was being created: again
            store._remove_ours(keep_record=True)
            store._create()
        elif rec.get("state") == "ready":
            store.check_zarr()  # before anything is changed, also with check_only
            if not check_only:
                store.recover()
                store.notes = store.verify()
        return store

    # ------------------------------------------------------------------ compaction
    def recover(self) -> None:
        """Finish or undo a compaction that was killed (see the module's docstring); a no-op otherwise."""
        import shutil

        tmp, new, old = (self.path / n for n in (_COMPACT_TMP, _COMPACT_NEW, _COMPACT_OLD))
        if tmp.exists():
            shutil.rmtree(tmp)
        if new.exists():
            if self.parquet_path.exists():  # killed before the swap: the parts are all there
                shutil.rmtree(new)
            else:  # killed between the two renames: the complete compacted directory goes in
                os.replace(new, self.parquet_path)
        if old.exists():
            shutil.rmtree(old)

    def parquet_files(self) -> list:
        """The Parquet files of ``metrics.parquet/`` (hidden files being written excluded)."""
        return sorted(p for p in self.parquet_path.glob("*.parquet") if not p.name.startswith("."))

    def compact(self) -> int:
        """Merge the finished chunks' rows into one ``compacted.parquet``; never call it with a chunk in flight.

        Returns
        -------
        int
            Files merged (0: nothing to do, the table is already one file with no stray part).

        Raises
        ------
        RuntimeError
            The files hold a run twice (a broken directory: it is left as it is).
        """
        import shutil

        pa, pq = require("pyarrow", "pyarrow.parquet")
        done = self.done_chunks()
        files = self.parquet_files()

        def marked(f: Path) -> bool:
            if f.name == COMPACTED:
                return True  # it only ever holds marked chunks
            try:
                return f.name.startswith("part-") and int(f.stem.split("-")[1]) in done
            except ValueError:
                return False

        keep = [f for f in files if marked(f)]
        if len(keep) == len(files) and (len(keep) <= 1):
            return 0
        tmp, new, old = (self.path / n for n in (_COMPACT_TMP, _COMPACT_NEW, _COMPACT_OLD))
        self.recover()
        tmp.mkdir()
        if keep:
            table = pa.concat_tables([pq.read_table(f) for f in keep]).sort_by("run")
            runs = table.column("run").to_numpy()
            if np.unique(runs).size != runs.size:
                shutil.rmtree(tmp)
                raise RuntimeError(f"{self.parquet_path}: a run is in two files; the directory is left as it is")
            pq.write_table(table, tmp / COMPACTED)
            record = {"chunks": sorted({int(r) // self.plan.chunk_size for r in runs}), **_digest(tmp / COMPACTED)}
        os.replace(tmp, new)
        os.replace(self.parquet_path, old)
        os.replace(new, self.parquet_path)
        shutil.rmtree(old)
        if keep:  # what verify() checks on --resume
            _atomic_json(self.done_path / COMPACTED_RECORD, record)
        else:
            (self.done_path / COMPACTED_RECORD).unlink(missing_ok=True)
        return len(keep)

    def _remove_ours(self, *, keep_record: bool) -> None:
        import shutil

        for name in OURS:
            if keep_record and name == SWEEP_RECORD:
                continue
            p = self.path / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()

    def _create(self) -> None:
        plan = self.plan
        xr, da = require("xarray", "dask.array")
        require("zarr", "pyarrow")
        self.path.mkdir(parents=True, exist_ok=True)
        rec = {"tool": _TOOL, "kind": _KIND, "state": "creating", "spec_hash": plan.spec_hash, "name": plan.spec.name,
               "spec": str(plan.spec.source), "runs": plan.n_runs, "chunk_size": plan.chunk_size,
               "chunks": plan.n_chunks, "model": plan.model_dir}
        _atomic_json(self.path / SWEEP_RECORD, rec)
        spec_text = Path(plan.spec.source).read_bytes()
        _files.write_bytes(self.path / SPEC_COPY, spec_text)
        ds = self._template(xr, da)
        enc = {}
        for name, var in ds.variables.items():
            if "run" in var.dims and name != "run":
                enc[name] = {"chunks": tuple(plan.chunk_size if d == "run" else s for d, s in zip(var.dims, var.shape))}
        ds.to_zarr(self.zarr_path, mode="w-", compute=False, encoding=enc, consolidated=False)
        self.parquet_path.mkdir()
        self.done_path.mkdir()
        rec["state"] = "ready"
        _atomic_json(self.path / SWEEP_RECORD, rec)

    def _template(self, xr, da):
        plan = self.plan
        N, cs = plan.n_runs, plan.chunk_size
        nq = 6 + int(plan.model.n_joints)
        coords = {"run": np.arange(N, dtype=np.int64)}
        for b, v in zip(plan.bindings, plan.values):
            coords[b.path] = (("run",) if v.ndim == 1 else ("run", f"{b.path}.component")), v
        metrics = plan.spec.metrics
        data = {}

        def lazy(name, dims, shape, dtype, unit, doc, **attrs):
            fill = _FILL[np.dtype(dtype).kind]
            arr = da.full(shape, fill, dtype=dtype, chunks=(cs,) + shape[1:])
            data[name] = xr.Variable(dims, arr, attrs={"units": unit, "description": doc, **attrs})

        for name, (unit, doc) in ALWAYS_KEPT.items():
            dtype = {"ok": bool, "stop_code": np.int16, "rows": np.int64}.get(name, np.float64)
            extra = {}
            if name == "stop_code":
                extra = {"flag_values": [c for _, c, _ in layouts.STOP_REASONS],
                         "flag_meanings": " ".join(n for n, _, _ in layouts.STOP_REASONS)}
            lazy(name, ("run",), (N,), dtype, unit, doc, **extra)
        for name in metrics.keep:
            if name in SCALAR_METRICS:
                lazy(name, ("run",), (N,), np.float64, *SCALAR_METRICS[name])
            else:
                lazy(name, ("run", "state"), (N, nq), np.float64, *VECTOR_METRICS[name])
        if metrics.time_series:
            keep = np.arange(0, plan.n_periods, plan.every_rows)
            coords["time"] = ("time", keep * plan.config.scenario.control_period, {"units": "s"})
            for name in metrics.time_series:
                unit, doc = SERIES[name]
                cols = {"ee_pos": 3, "chi": nq}.get(name)
                dims, shape = (("run", "time"), (N, keep.size)) if cols is None else \
                    (("run", "time", "state" if name == "chi" else "xyz"), (N, keep.size, cols))
                lazy(f"series.{name}", dims, shape, np.float64, unit, doc)
        attrs = {"title": f"amv-codegen sweep {plan.spec.name}", "spec_hash": plan.spec_hash,
                 "design": plan.spec.design, "runs": N, "chunk_size": cs, "model": plan.model_dir,
                 "manifest_sha256": plan.manifest_sha256, "duration_s": plan.config.scenario.duration,
                 "dt_s": plan.config.scenario.dt}
        return xr.Dataset(data, coords=coords, attrs=attrs)

    # ------------------------------------------------------------------ chunks
    def _marker(self, k: int) -> Path:
        return self.done_path / f"chunk-{k:06d}.json"

    def done_chunks(self) -> set:
        """Chunks whose completion marker exists."""
        out = set()
        if self.done_path.is_dir():
            for p in self.done_path.glob("chunk-*.json"):
                try:
                    out.add(int(p.stem.split("-")[1]))
                except ValueError:
                    continue
        return out

    def write_chunk(self, k: int, result: dict) -> None:
        """Write chunk ``k``'s results: its Zarr region, its Parquet part, then its marker."""
        xr = require("xarray")
        pa, pq = require("pyarrow", "pyarrow.parquet")
        plan = self.plan
        runs = plan.chunk_runs(k)
        if not np.array_equal(result["run"], np.arange(runs.start, runs.stop)):
            raise RuntimeError(f"chunk {k}: the task returned runs {result['run'][:1]}.. instead of {runs.start}..")
        data = {}
        for name, arr in result.items():
            if name == "run":
                continue
            dims = ("run",) if arr.ndim == 1 else None
            if dims is None:
                if name.startswith("series."):
                    dims = ("run", "time") if arr.ndim == 2 else ("run", "time", "state" if name == "series.chi" else "xyz")
                else:
                    dims = ("run", "state")
            data[name] = (dims, arr)
        part = xr.Dataset(data, coords={"run": result["run"]})
        part.to_zarr(self.zarr_path, region={"run": slice(runs.start, runs.stop)}, consolidated=False)
        cols = {"run": result["run"]}
        cols.update({c: v[runs.start:runs.stop] for c, v in _param_columns(plan).items()})
        cols["ok"] = result["ok"]
        cols["stop_reason"] = np.array([_STOP_NAMES.get(int(c), "unknown") for c in result["stop_code"]], dtype=object)
        for name in ("stop_code", "rows", "t_final", *SCALAR_METRICS):
            if name in result:
                # NaN (time_to_1cm of a run that does not settle) is a null in the table: "no value", equal to itself
                cols[name] = pa.array(result[name], from_pandas=True) if result[name].dtype.kind == "f" else result[name]
        table = pa.table(cols)
        final = self.parquet_path / f"part-{k:06d}.parquet"
        # the temporary is hidden (".partial-..."): readers of the directory skip it
        _files.write_atomic(final, lambda tmp: pq.write_table(table, tmp))
        # the marker records what the chunk wrote, so that --resume can check it (verify)
        _atomic_json(self._marker(k), {"chunk": k, "runs": [runs.start, runs.stop], "ok": int(np.sum(result["ok"])),
                                       "part": {"file": final.name, **_digest(final)},
                                       "zarr": {rel: _digest(self.zarr_path / rel)["sha256"]
                                                for rel in self._zarr_objects(k, data)}})

    def _zarr_objects(self, k: int, names) -> list[str]:
        """The stored Zarr objects of chunk ``k``'s region (relative paths; a chunk equal to the fill value is not stored)."""
        zarr = require("zarr")
        group = zarr.open_group(str(self.zarr_path), mode="r")
        out = []
        for name in names:
            arr = group[name]
            rel = f"{name}/{arr.metadata.encode_chunk_key((k,) + (0,) * (arr.ndim - 1))}"
            if (self.zarr_path / rel).is_file():
                out.append(rel)
        return out

    def check_disk(self) -> None:
        """Refuse a store larger than the free space of its file system (:class:`OutputDirError`, nothing written).

        The size is an upper bound (:func:`amv_codegen.sweep.plan.store_bytes`: every array uncompressed).
        """
        import shutil

        from amv_codegen.sweep.plan import store_bytes

        need = store_bytes(self.plan)
        where = self.path
        while not where.exists() and where != where.parent:
            where = where.parent
        try:
            free = shutil.disk_usage(where).free
        except OSError:
            return
        if need > free:
            raise OutputDirError(f"--out {str(self.path)!r}: the sweep's results need up to "
                                 f"{_files.format_size(need)}, the file system has {_files.format_size(free)} free; "
                                 "nothing was written")

    # ------------------------------------------------------------------ verification (--resume)
    def check_zarr(self) -> None:
        """``results.zarr`` opens as a Zarr group with the plan's arrays; :class:`OutputDirError` otherwise."""
        zarr = require("zarr")
        try:
            group = zarr.open_group(str(self.zarr_path), mode="r")
            missing = [n for n in ("ok", "stop_code", "run") if n not in group]
            if missing:
                raise KeyError(f"no array {missing[0]!r}")
        except Exception as exc:  # noqa: BLE001 - zarr raises many kinds for a missing or damaged store
            text = " ".join(str(exc).split())[:120]
            raise OutputDirError(f"--out {str(self.path)!r}: {ZARR} is missing or damaged ({type(exc).__name__}: "
                                 f"{text}); this sweep cannot be continued: run it in a new directory; nothing "
                                 "was changed") from None

    def verify(self) -> list[str]:
        """Check every done chunk's files before a sweep is continued; the chunks to rerun lose their marker.

        ``results.zarr`` must open (else :class:`OutputDirError`: nothing can be continued).  A
        done chunk's Parquet part must hold the sha256 and size its marker records (or be in
        ``compacted.parquet``, whose own record is checked the same way), and the Zarr objects
        its marker lists must still hold their sha256.  A chunk that fails is made not done (its
        marker and part removed): it runs again.

        Returns
        -------
        list of str
            One line per chunk made to run again (what was wrong), for stderr.
        """
        self.check_zarr()
        notes: list[str] = []
        compacted = self.parquet_path / COMPACTED
        in_compacted: set = set()
        if compacted.exists() or (self.done_path / COMPACTED_RECORD).exists():
            rec = _json_or_none(self.done_path / COMPACTED_RECORD)
            chunks = set(rec.get("chunks", [])) if isinstance(rec, dict) else set()
            problem = _part_problem(compacted, rec if isinstance(rec, dict) else None)
            if problem is None and not isinstance(rec, dict):  # compacted by an earlier version: its runs say
                pq = require("pyarrow.parquet")
                runs = pq.read_table(compacted, columns=["run"]).column("run").to_numpy()
                in_compacted = {int(r) // self.plan.chunk_size for r in runs}
            elif problem is None:
                in_compacted = chunks
            else:  # its chunks run again: the file and its record go
                compacted.unlink(missing_ok=True)
                (self.done_path / COMPACTED_RECORD).unlink(missing_ok=True)
                for k in sorted(chunks & self.done_chunks()):
                    self._marker(k).unlink(missing_ok=True)
                notes.append(f"{COMPACTED} {problem}: its {len(chunks)} chunks run again")
        for k in sorted(self.done_chunks()):
            marker = _json_or_none(self._marker(k))
            part = self.parquet_path / f"part-{k:06d}.parquet"
            problem = None
            if not isinstance(marker, dict):
                problem = "its completion marker is damaged"
            elif k not in in_compacted or part.exists():
                problem = _part_problem(part, marker.get("part"))
                problem = None if problem is None else f"its Parquet part {problem}"
            if problem is None and isinstance(marker.get("zarr"), dict):
                for rel, sha in marker["zarr"].items():
                    obj = self.zarr_path / rel
                    if not obj.is_file() or _digest(obj)["sha256"] != sha:
                        problem = f"its Zarr object {rel} is {'damaged' if obj.is_file() else 'missing'}"
                        break
            if problem is not None:
                self._marker(k).unlink(missing_ok=True)
                part.unlink(missing_ok=True)
                notes.append(f"chunk {k}: {problem}; it runs again")
        return notes

    # ------------------------------------------------------------------ results
    def read_metrics(self):
        """The Parquet table of the finished chunks, sorted by run."""
        return read_metrics(self.path)


def read_metrics(path):
    """The scalar metrics of a sweep output directory as a pyarrow Table sorted by ``run``."""
    pq = require("pyarrow.parquet")
    table = pq.read_table(Path(path) / PARQUET)
    return table.sort_by("run")


def open_results(path):
    """The Zarr store of a sweep output directory as an xarray Dataset (lazy)."""
    xr = require("xarray")
    return xr.open_zarr(Path(path) / ZARR, consolidated=False)
