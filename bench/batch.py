"""Batch throughput: ``sim.run_batch`` on N scenarios x 10 s at 1 kHz, and the thread speed-up.

Scenarios: the paper's task with the EE target moved uniformly within +-0.1 m
per axis (seeded), published gains, RK4 at 1 ms, final states only (no logs).
The full batch uses every core (``threads=None``); the speed-up is measured
on a subset, 1 thread against all cores, interleaved.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np


def _targets(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([0.77587, 0.5, 1.3816]) + rng.uniform(-0.1, 0.1, size=(n, 3))


def run(n: int = 1000, duration: float = 10.0, reps: int = 5, subset: int = 100, log=print) -> dict:
    from amv_codegen.runtime.model import load_model
    from amv_codegen import sim

    model = load_model()
    sim.run_batch(targets=_targets(2), model=model, duration=0.01)  # compile outside the timing
    T = _targets(n)
    full, wall_c = [], []
    last = None
    for _ in range(reps):
        t = time.perf_counter()
        last = sim.run_batch(targets=T, model=model, duration=duration)
        full.append(time.perf_counter() - t)
        wall_c.append(last.wall_time)
        log(f"  batch {n} x {duration:g} s: {full[-1]:.2f} s ({last.threads} threads, {last.n_ok} ok)")
    one, many = [], []
    Ts = T[:subset]
    for _ in range(reps):  # interleaved
        t = time.perf_counter()
        sim.run_batch(targets=Ts, model=model, duration=duration, threads=1)
        one.append(time.perf_counter() - t)
        t = time.perf_counter()
        sim.run_batch(targets=Ts, model=model, duration=duration)
        many.append(time.perf_counter() - t)

    def st(xs):
        return {"median": round(statistics.median(xs), 3), "min": round(min(xs), 3), "max": round(max(xs), 3),
                "raw": [round(x, 4) for x in xs]}

    periods = n * (int(round(duration / 1e-3)) + 1)
    res = {
        "n_scenarios": n,
        "duration_s": duration,
        "dt_s": 1e-3,
        "reps": reps,
        "cpu_count": os.cpu_count(),
        "threads": last.threads,
        "n_ok": last.n_ok,
        "median_final_ee_err_m": float(np.median(last.ee_pos_err_norm)),
        "wall_s": st(full),
        "wall_in_c_s": st(wall_c),
        "us_per_period_per_core": round(statistics.median(wall_c) * last.threads / periods * 1e6, 3),
        "real_time_factor": round(n * duration / statistics.median(full), 1),
        "subset": subset,
        "subset_wall_1_thread_s": st(one),
        "subset_wall_all_threads_s": st(many),
        "speedup_all_threads_over_1": round(statistics.median(one) / statistics.median(many), 3),
        "speedups_per_rep": [round(a / b, 3) for a, b in zip(one, many)],
    }
    log(f"batch: {n} x {duration:g} s in {res['wall_s']['median']:.2f} s; speed-up {res['speedup_all_threads_over_1']}x")
    return res


def markdown(r: dict) -> str:
    w, a, b = r["wall_s"], r["subset_wall_1_thread_s"], r["subset_wall_all_threads_s"]
    return "\n".join([
        f"`sim.run_batch`: {r['n_scenarios']} scenarios x {r['duration_s']:g} s at 1 kHz (RK4, paper gains, EE targets "
        f"spread +-0.1 m, final states only), {r['threads']} threads on {r['cpu_count']} cores, {r['reps']} repetitions.",
        "",
        "| measure | value |",
        "| --- | --- |",
        f"| wall time of the whole batch, median [min, max] | {w['median']:.2f} s [{w['min']:.2f}, {w['max']:.2f}] (target <= 10 s) |",
        f"| of which inside the C batch call | {r['wall_in_c_s']['median']:.2f} s |",
        f"| simulated / wall time | {r['real_time_factor']:.0f}x |",
        f"| cost per control period (controller + 1 RK4 step), per core | {r['us_per_period_per_core']:.2f} us |",
        f"| runs ok; median final EE position error | {r['n_ok']} / {r['n_scenarios']}; {r['median_final_ee_err_m'] * 1e3:.1f} mm |",
        f"| {r['subset']} scenarios, 1 thread vs {r['threads']} (interleaved) | {a['median']:.2f} s vs {b['median']:.2f} s: "
        f"speed-up {r['speedup_all_threads_over_1']}x |",
        "",
        "Threads: CasADi's generated memory checkout (`<f>_checkout()` / `<f>_release()`, a static counter) is not "
        "thread-safe; the compiled loop never calls it (mem = 0, work arrays on each thread's stack) and holds no static "
        "mutable state, so every thread runs its own scenarios with nothing shared. `tests/test_batch.py` checks the "
        "objects for writable static data and that threaded results are bit-identical to serial runs.",
    ])


if __name__ == "__main__":
    r = run(reps=1)
    print(markdown(r))
