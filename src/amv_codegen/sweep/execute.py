"""Running a sweep: its chunks on local threads or on a Dask cluster, each result written as it arrives.

Backends (:func:`run_sweep`):

``"threads"`` (default)
    A pool of ``workers`` Python threads (default ``os.cpu_count()``) in this
    process; each runs one chunk at a time through
    :func:`~amv_codegen.sim.run_batch` with one C thread (run_batch releases the GIL).
``"dask"``
    A ``dask.distributed`` cluster: ``scheduler="local"`` starts a
    ``LocalCluster`` of ``workers`` worker *processes* (one thread each) on
    this machine, ``scheduler="tcp://host:8786"`` connects to a running one.
    Each chunk is one task (it lasts about a second or more, so the
    scheduler's per-task cost, ~1 ms, is noise; tiny tasks are what stall
    ``client.map``, dask/distributed #2181).  At most ``2 x`` the cluster's
    threads are in flight; each result is gathered as it completes
    (``as_completed``), never all at the end, and released once written.
    A worker that dies mid-task has its task rerun elsewhere by the
    scheduler; its result is written once, when it arrives.

The client (this process) writes every result (:mod:`amv_codegen.sweep.store`):
a chunk's result is a few kilobytes of metrics, so writing is not the
bottleneck, and the workers need no access to the output directory, only
to the generated model directory at the same path.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Callable

import numpy as np

from amv_codegen.spec import files
from amv_codegen.sweep import require
from amv_codegen.sweep.chunk import run_chunk
from amv_codegen.sweep.spec import SCALAR_METRICS
from amv_codegen.sweep.store import REPORT, SUMMARY, SweepStore, _atomic_json

__all__ = ["run_sweep", "BACKENDS", "Progress"]

BACKENDS = ("threads", "dask")
#: Seconds to wait for a scheduler given by address.
CONNECT_TIMEOUT = 10


class Progress:
    """What :func:`run_sweep` reports after each chunk: runs and chunks done (this session and before), rate, ETA."""

    def __init__(self, total_runs: int, total_chunks: int, done_runs: int, done_chunks: int):
        self.total_runs, self.total_chunks = total_runs, total_chunks
        self.done_runs, self.done_chunks = done_runs, done_chunks
        self.start_runs = done_runs
        self.t0 = time.perf_counter()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    @property
    def rate(self) -> float:
        """Runs per second in this session."""
        e = self.elapsed
        return (self.done_runs - self.start_runs) / e if e > 0 else 0.0

    @property
    def eta(self) -> float:
        r = self.rate
        return (self.total_runs - self.done_runs) / r if r > 0 else math.inf

    def line(self) -> str:
        pct = 100.0 * self.done_runs / self.total_runs if self.total_runs else 100.0
        eta = "?" if not math.isfinite(self.eta) else f"{self.eta:.0f} s"
        return (f"{self.done_runs}/{self.total_runs} runs ({pct:.0f}%), {self.done_chunks}/{self.total_chunks} chunks, "
                f"{self.rate:.1f} runs/s, ETA {eta}")


def _threads(jobs, workers: int):
    """Results of ``jobs`` in completion order, at most ``2 workers`` submitted ahead."""
    it = iter(jobs)
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="amv-sweep") as pool:
        pending = {pool.submit(run_chunk, j) for j in _take(it, 2 * workers)}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    res = f.result()
                    pending |= {pool.submit(run_chunk, j) for j in _take(it, 1)}
                    yield res
        finally:
            for f in pending:
                f.cancel()


def _take(it, n):
    out = []
    for _ in range(n):
        try:
            out.append(next(it))
        except StopIteration:
            break
    return out


def _dask(jobs, client, key_prefix: str):
    """Results of ``jobs`` in completion order, through a Dask client, a window of twice its threads in flight."""
    distributed = require("distributed")
    threads = max(1, sum(client.nthreads().values()))
    it = iter(jobs)

    def submit(job):
        # one key per chunk of this sweep (spec hash): a retried task keeps it, another sweep never shares it
        return client.submit(run_chunk, job, key=f"{key_prefix}-chunk-{job.index}", pure=False)

    ac = distributed.as_completed([submit(j) for j in _take(it, 2 * threads)])
    for fut in ac:
        res = fut.result()  # re-raises the task's exception
        fut.release()
        for j in _take(it, 1):
            ac.add(submit(j))
        yield res


def _local_cluster(workers: int):
    distributed = require("distributed")
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40)
    return cluster, distributed.Client(cluster)


def run_sweep(plan, out_dir, *, backend: str = "threads", workers: int | None = None, scheduler: str | None = None,
              resume: bool = False, progress: Callable[[Progress], None] | None = None, client=None,
              plot: bool = False, replays: bool = False, compact: bool = True) -> dict:
    """Run the chunks of ``plan`` not yet done in ``out_dir`` and write them; then the summary.

    Parameters
    ----------
    plan : SweepPlan
    out_dir : str or Path
    backend : {"threads", "dask"}
    workers : int, optional
        Threads (``threads``) or worker processes (``dask`` with ``scheduler="local"``); default ``os.cpu_count()``.
    scheduler : str, optional
        ``dask``: ``"local"`` (default) or a scheduler address ``tcp://host:port``.
    resume : bool
        Continue the sweep already in ``out_dir`` (same spec hash).
    progress : callable, optional
        Called with a :class:`Progress` after each chunk.
    client : distributed.Client, optional
        ``dask``: use this client (its cluster is left running).
    plot : bool
        Also draw ``sweep.png`` (:mod:`amv_codegen.sweep.plots`).
    compact : bool
        Merge the Parquet parts into one file (:meth:`~amv_codegen.sweep.store.SweepStore.compact`) at the end,
        and, with ``resume``, before running: the table of a large sweep is then one file, not one per chunk.
    replays : bool
        Also re-run each worst case alone into ``worst/run<i>/`` with its log and ``replay.html``
        (:func:`amv_codegen.sweep.worst.write_worst`), linked from ``report.md``.

    Returns
    -------
    dict
        The summary (also written to ``summary.json``).

    Raises
    ------
    OutputDirError
        ``out_dir`` may not be written (checked before anything runs).
    MissingExtra
        The ``sweep`` extra is not installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    workers = workers or os.cpu_count() or 1
    SweepStore.open(out_dir, plan, resume=resume, check_only=True)  # refuse a directory before starting a cluster
    own = None
    t0 = time.perf_counter()
    try:
        if backend == "dask" and client is None:
            if scheduler in (None, "local"):
                own = _local_cluster(workers)
                client = own[1]
            else:
                try:
                    client = require("distributed").Client(scheduler, timeout=CONNECT_TIMEOUT)
                except (OSError, TimeoutError, ValueError) as exc:
                    raise ConnectionError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
                own = (None, client)
        store = SweepStore.open(out_dir, plan, resume=resume)
        for note in store.notes:  # chunks whose files were missing or damaged: run again, said on stderr
            print(f"amv-sweep: --resume: {note}", file=sys.stderr)
        if resume and compact:
            store.compact()
        done = store.done_chunks()
        todo = [k for k in range(plan.n_chunks) if k not in done]
        prog = Progress(plan.n_runs, plan.n_chunks, sum(len(plan.chunk_runs(k)) for k in done), len(done))
        jobs = (plan.job(k) for k in todo)
        if backend == "threads":
            results = _threads(jobs, workers)
            where = f"{workers} threads"
        else:
            where = f"dask {client.scheduler.address} ({len(client.nthreads())} workers)"
            results = _dask(jobs, client, f"amv-sweep-{plan.spec_hash[:16]}")
        for res in results:
            k = int(res["run"][0]) // plan.chunk_size
            store.write_chunk(k, res)
            prog.done_runs += res["run"].size
            prog.done_chunks += 1
            if progress is not None:
                progress(prog)
    finally:
        if own is not None:
            own[1].close()
            if own[0] is not None:
                own[0].close()
    if compact:
        store.compact()
    wall = time.perf_counter() - t0
    summary = summarize(store, wall_time=wall, backend=where, chunks_run=len(todo))
    _atomic_json(store.path / SUMMARY, summary)
    if plot:
        from amv_codegen.sweep.plots import FIGURE, plot_sweep

        plot_sweep(plan, store.read_metrics(), store.path / FIGURE)
        summary["figure"] = FIGURE
        _atomic_json(store.path / SUMMARY, summary)
    if replays and summary["worst"]:  # each worst case alone, with its log and replay page
        from amv_codegen.sweep.worst import write_worst

        write_worst(plan, summary, out_dir=store.path)
        _atomic_json(store.path / SUMMARY, summary)
    files.write_text(store.path / REPORT, report(summary))
    return summary


#: Worst runs listed in the summary.
N_WORST = 5


def summarize(store: SweepStore, *, wall_time: float, backend: str, chunks_run: int) -> dict:
    """The summary of a finished sweep, from its Parquet table."""
    plan = store.plan
    tab = store.read_metrics()
    # columns as numpy arrays (a null, the NaN of a run that never settles, becomes NaN again)
    table = {name: tab.column(name).to_numpy(zero_copy_only=False) for name in tab.column_names}
    n = tab.num_rows
    ok = np.asarray(table["ok"], dtype=bool)
    names, counts = np.unique(np.asarray(table["stop_reason"], dtype=str), return_counts=True)
    reasons = {str(k): int(c) for k, c in zip(names, counts)}
    stats = {}
    for name in SCALAR_METRICS:
        if name not in table:
            continue
        v = np.asarray(table[name], dtype=float)[ok]
        v = v[np.isfinite(v)]
        stats[name] = None if v.size == 0 else {"min": float(v.min()), "median": float(np.median(v)),
                                                "max": float(v.max()), "finite_ok_runs": int(v.size)}
    # worst: diverged runs first, then the largest final error
    final = np.asarray(table["final_ee_pos_err"], dtype=float) if "final_ee_pos_err" in table else np.zeros(n)
    key = np.where(ok, np.nan_to_num(final, nan=np.inf), np.inf)
    order = np.lexsort((-key, ok))[:N_WORST]
    spec = str(Path(plan.spec.source))
    worst = []
    for i in order:
        run = int(table["run"][i])
        worst.append({"run": run, "ok": bool(ok[i]), "stop_reason": str(table["stop_reason"][i]),
                      "final_ee_pos_err": float(final[i]) if "final_ee_pos_err" in table else None,
                      "parameters": plan.run_parameters(run),
                      "rerun": f"python -m amv_codegen.sweep {spec} --only {run} --out runs/{plan.spec.name}-run{run}"})
    return {
        "name": plan.spec.name, "spec": spec, "spec_hash": plan.spec_hash, "design": plan.spec.design,
        "model": plan.model_dir, "runs": plan.n_runs, "runs_stored": n, "chunks": plan.n_chunks,
        "chunk_size": plan.chunk_size, "chunks_run_this_session": chunks_run, "ok": int(ok.sum()),
        "not_ok": int((~ok).sum()), "stop_reasons": reasons, "success_rate": float(ok.mean()) if n else None,
        "duration_s": plan.config.scenario.duration, "dt_s": plan.config.scenario.dt,
        "parameters": [b.path for b in plan.bindings], "metrics": stats, "worst": worst,
        "backend": backend, "wall_time_s": round(wall_time, 3),
        "parquet_files": len(store.parquet_files()),
    }


def report(summary: dict) -> str:
    """``report.md`` of a summary."""
    lines = [f"# Sweep `{summary['name']}`", "",
             f"Specification `{summary['spec']}` (spec hash `{summary['spec_hash'][:16]}`), design {summary['design']}, "
             f"{summary['runs']} runs of {summary['duration_s']:g} s in {summary['chunks']} chunks of {summary['chunk_size']}; "
             f"model `{summary['model']}`; parameters: {', '.join(f'`{p}`' for p in summary['parameters'])}.", "",
             f"Outcome: {summary['ok']} ok, {summary['not_ok']} not ok "
             f"({', '.join(f'{k}: {v}' for k, v in sorted(summary['stop_reasons'].items()))}).", "",
             "| metric (ok runs) | min | median | max |", "| --- | --- | --- | --- |"]
    for name, st in summary["metrics"].items():
        unit = SCALAR_METRICS[name][0]
        if st is None:
            lines.append(f"| {name} ({unit}) | - | - | - |")
        else:
            lines.append(f"| {name} ({unit}) | {st['min']:.4g} | {st['median']:.4g} | {st['max']:.4g} |")
    lines += ["", "Worst runs (not ok first, then the largest final EE position error):", ""]
    for w in summary["worst"]:
        err = w["final_ee_pos_err"]
        lines.append(f"- run {w['run']}: {w['stop_reason']}, final error "
                     f"{'-' if err is None else f'{err:.4g} m'}, {json.dumps(w['parameters'])}; rerun alone: `{w['rerun']}`"
                     + (f"; [3D replay]({w['replay']})" if w.get("replay") else ""))
    if summary.get("figure"):
        lines += ["", f"![success rate and metrics against each parameter]({summary['figure']})"]
    lines += ["", f"Last session: {summary['chunks_run_this_session']} chunks on {summary['backend']} in "
              f"{summary['wall_time_s']:.1f} s.", ""]
    return "\n".join(lines)
