"""Sweep throughput: ``amv_codegen.sweep`` on N runs x 10 s, local threads vs a 2-worker Dask LocalCluster.

The sweep: a random design of N runs (seed 0) moving the paper's EE target
uniformly within +-0.1 m per axis, published gains, RK4 at 1 ms, 10 s per
run, chunks of 64 runs, the default scalar metrics (no time series), written
to Zarr + Parquet in a temporary directory.  Measured ``reps`` times (default 3), interleaved
(each repetition runs the three in turn; the two sweeps swap places every other repetition, so a
drift in the machine's load does not favour one), reported as medians with min and max:

* ``run_batch`` alone on the same N runs (2 C threads, final states only): the floor;
* the sweep on 2 local threads (each chunk one ``run_batch`` with 1 C thread, then its metrics and writes);
* the sweep on a ``LocalCluster`` of 2 worker processes (1 thread each), the cluster started beforehand
  (its start-up is reported apart: it is paid once per session, not per run).

The Dask overhead is ``(dask - threads) / threads`` of the sweep's wall time;
the per-worker throughput (runs/s of one worker process) gives the projection
for 1e6 runs on M machines of c cores; memory per worker is the peak RSS
(``ru_maxrss``) of each worker process after the sweep.

``python -m bench.sweep [--runs N] [--reps R]`` (default the issue's 10,000 runs, 3 repetitions: ~15 min
on 2 idle cores) writes ``bench/results/sweep.json`` and ``bench/results/sweep.md`` and updates the
section in ``BENCHMARKS.md``; ``make bench`` runs it too.  ``--quick`` (1000 runs, 2 repetitions, ~1.5 min)
is a check of the machinery: it writes ``bench/results/sweep-quick.json`` only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
TITLE = "## Sweeps: `amv_codegen.sweep`, threads vs a Dask LocalCluster"

SPEC = """
[sweep]
name = "bench"
duration = {duration}
design = "random"
runs = {runs}
seed = 0
chunk_size = {chunk}

[[parameter]]
path = "scenario.ee_position_desired[0]"
range = [0.67587, 0.87587]
[[parameter]]
path = "scenario.ee_position_desired[1]"
range = [0.4, 0.6]
[[parameter]]
path = "scenario.ee_position_desired[2]"
range = [1.2816, 1.4816]
"""


def _worker_peak_rss():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB


def run(runs: int = 10_000, duration: float = 10.0, chunk: int = 64, reps: int = 3, workers: int = 2, log=print) -> dict:
    import distributed

    from amv_codegen import sim
    from amv_codegen.sweep.execute import run_sweep
    from amv_codegen.sweep.plan import plan_sweep
    from amv_codegen.sweep.spec import load_sweep_spec
    from amv_codegen.sweep.store import read_metrics

    tmp = Path(tempfile.mkdtemp(prefix="amv-bench-sweep-"))
    spec_path = tmp / "bench.toml"
    spec_path.write_text(SPEC.format(duration=duration, runs=runs, chunk=chunk))
    plan = plan_sweep(load_sweep_spec(spec_path))
    targets = np.column_stack([v for v in plan.values])
    sim.run_batch(targets=targets[:2], model=plan.model, duration=0.01)  # compile outside the timing
    t = time.perf_counter()
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40)
    client = distributed.Client(cluster)
    startup = time.perf_counter() - t
    rss_idle = list(client.run(_worker_peak_rss).values())
    floor, thr, dsk = [], [], []
    load = []
    same = True

    def threads(r):
        t = time.perf_counter()
        run_sweep(plan, tmp / f"threads-{r}", workers=workers)
        thr.append(time.perf_counter() - t)
        log(f"  [{r + 1}/{reps}] sweep, {workers} threads: {thr[-1]:.2f} s")

    def dask(r):
        t = time.perf_counter()
        run_sweep(plan, tmp / f"dask-{r}", backend="dask", client=client)
        dsk.append(time.perf_counter() - t)
        log(f"  [{r + 1}/{reps}] sweep, LocalCluster of {workers} processes: {dsk[-1]:.2f} s")

    try:
        for r in range(reps):
            load.append(round(os.getloadavg()[0], 2))
            t = time.perf_counter()
            sim.run_batch(targets=targets, model=plan.model, duration=duration, threads=workers)
            floor.append(time.perf_counter() - t)
            log(f"  [{r + 1}/{reps}] run_batch alone: {floor[-1]:.2f} s")
            for f in ((threads, dask) if r % 2 == 0 else (dask, threads)):
                f(r)
            same &= read_metrics(tmp / f"threads-{r}").equals(read_metrics(tmp / f"dask-{r}"))
            if r:  # the previous repetition's outputs are checked: free the disk
                for old in (tmp / f"threads-{r - 1}", tmp / f"dask-{r - 1}"):
                    shutil.rmtree(old, ignore_errors=True)
        rss = list(client.run(_worker_peak_rss).values())
    finally:
        client.close()
        cluster.close()
    store_bytes = sum(p.stat().st_size for p in (tmp / f"dask-{reps - 1}").rglob("*") if p.is_file())
    shutil.rmtree(tmp, ignore_errors=True)

    def st(xs):
        return {"median": round(statistics.median(xs), 3), "min": round(min(xs), 3), "max": round(max(xs), 3),
                "raw": [round(x, 3) for x in xs]}

    d, th = statistics.median(dsk), statistics.median(thr)
    per_worker = runs / d / workers
    return {
        "runs": runs, "duration_s": duration, "chunk_size": chunk, "chunks": plan.n_chunks, "reps": reps,
        "workers": workers, "cpu_count": os.cpu_count(), "loadavg": [round(x, 2) for x in os.getloadavg()],
        "loadavg_1min_at_each_repetition": load,
        "run_batch_alone_s": st(floor), "sweep_threads_s": st(thr), "sweep_dask_s": st(dsk),
        "cluster_startup_s": round(startup, 2),
        "dask_overhead_vs_threads": round(d / th - 1.0, 4),
        "sweep_overhead_vs_run_batch": round(th / statistics.median(floor) - 1.0, 4),
        "runs_per_s_per_worker": round(per_worker, 2),
        "projected_hours_1e6_runs_per_core": round(1e6 / per_worker / 3600, 2),
        "worker_peak_rss_mib": [round(x / 2**20, 1) for x in rss],
        "worker_idle_rss_mib": [round(x / 2**20, 1) for x in rss_idle],
        "output_bytes": store_bytes,
        "threads_equal_dask": bool(same),
    }


def markdown(r: dict) -> str:
    f, t, d = r["run_batch_alone_s"], r["sweep_threads_s"], r["sweep_dask_s"]
    pw = r["runs_per_s_per_worker"]
    return "\n".join([
        f"`python -m bench.sweep`: {r['runs']} runs x {r['duration_s']:g} s at 1 kHz (random design, EE target within "
        f"+-0.1 m per axis, RK4, paper gains), chunks of {r['chunk_size']} ({r['chunks']} tasks), default scalar metrics "
        f"to Zarr + Parquet; {r['workers']} threads vs a LocalCluster of {r['workers']} worker processes (1 thread each) "
        f"on {r['cpu_count']} cores, {r['reps']} repetitions, interleaved (the two sweeps swap order every other "
        f"repetition), medians [min, max]; 1-min load average at the start of each repetition "
        f"{r.get('loadavg_1min_at_each_repetition', '?')}, load average (1, 5, 15 min) at the end {r['loadavg']}.",
        "",
        "| measure | value |",
        "| --- | --- |",
        f"| `run_batch` alone on the same runs ({r['workers']} C threads, no metrics, no files) | {f['median']:.2f} s [{f['min']:.2f}, {f['max']:.2f}] |",
        f"| sweep, {r['workers']} local threads | {t['median']:.2f} s [{t['min']:.2f}, {t['max']:.2f}] "
        f"({r['sweep_overhead_vs_run_batch'] * 100:+.1f} % vs run_batch alone: metrics from the logs, writes) |",
        f"| sweep, LocalCluster of {r['workers']} processes | {d['median']:.2f} s [{d['min']:.2f}, {d['max']:.2f}] |",
        f"| overhead of the Dask path vs threads | {r['dask_overhead_vs_threads'] * 100:+.1f} % (target <= 10 %) |",
        f"| cluster start-up (once per session, not included above) | {r['cluster_startup_s']:.1f} s |",
        f"| throughput per worker process | {pw:.1f} runs/s ({pw * r['duration_s']:.0f} simulated s per s) |",
        f"| projection, 1e6 runs x {r['duration_s']:g} s | {r['projected_hours_1e6_runs_per_core']:.1f} h / (worker "
        f"processes, one per core): e.g. {r['projected_hours_1e6_runs_per_core'] / 64 * 60:.0f} min on 64 cores |",
        f"| peak RSS per worker process (idle after start-up) | {', '.join(map(str, r['worker_peak_rss_mib']))} MiB "
        f"({', '.join(map(str, r['worker_idle_rss_mib']))} MiB) |",
        f"| output directory size | {r['output_bytes'] / 2**20:.1f} MiB |",
        f"| thread and Dask results identical | {'yes' if r['threads_equal_dask'] else 'NO'} |",
        "",
        "A worker's memory is bounded by one chunk's full-rate logs (t, chi, ee_pos, saturation: ~1 MB per 10 s run, "
        "so ~65 MB per chunk of 64) plus the loaded model; it does not grow with the number of runs. "
        "The sweep itself keeps both cores busy (a 1-min load of about 2 is its own); a load well above 2 at the "
        "start of a repetition means other jobs shared the machine.",
    ])


def update_benchmarks_md(text: str) -> None:
    """Replace (or append) this section of BENCHMARKS.md, leaving the other sections as they are."""
    path = ROOT / "BENCHMARKS.md"
    md = path.read_text() if path.exists() else "# Benchmarks\n"
    section = f"{TITLE}\n\n{text}\n"
    if TITLE in md:
        head, _, rest = md.partition(TITLE)
        nxt = rest.find("\n## ")
        md = head + section + (rest[nxt + 1:] if nxt >= 0 else "")
    else:
        md = md.rstrip("\n") + "\n\n" + section
    path.write_text(md)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=None, help="runs per sweep (default 10000; 1000 with --quick)")
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--chunk", type=int, default=64)
    p.add_argument("--reps", type=int, default=None, help="repetitions, >= 2 (default 3; 2 with --quick)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--quick", action="store_true",
                   help="a check of the machinery: 1000 runs, 2 repetitions, written to bench/results/sweep-quick.json only")
    a = p.parse_args(argv)
    runs = a.runs if a.runs is not None else (1000 if a.quick else 10_000)
    reps = a.reps if a.reps is not None else (2 if a.quick else 3)
    if reps < 2:
        p.error("--reps must be >= 2 (medians of interleaved repetitions)")
    r = run(runs, a.duration, a.chunk, reps, a.workers, log=lambda s: print(s, file=sys.stderr))
    RESULTS.mkdir(parents=True, exist_ok=True)
    if a.quick:
        (RESULTS / "sweep-quick.json").write_text(json.dumps(r, indent=2) + "\n")
        print(markdown(r))
        return 0
    (RESULTS / "sweep.json").write_text(json.dumps(r, indent=2) + "\n")
    md = markdown(r)
    (RESULTS / "sweep.md").write_text(md + "\n")
    update_benchmarks_md(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
