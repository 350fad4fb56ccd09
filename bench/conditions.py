"""``python -m bench.conditions``: the cost of real conditions and the paper's gains under them.

Writes bench/results/conditions.json and bench/results/conditions.md (a section for BENCHMARKS.md).

* Wall time of the paper's 120 s scenario (backend ``"c"``), clean and with Dryden wind
  (3 m/s mean, intensities 1.0/0.8/0.5 m/s at 10 m), base drag (0.1, 0.1, 0.2 N/(m/s)^2) and
  sensor noise (1 mm, 1 mrad, 1 cm/s, 10 mrad/s): the whole ``sim.run`` (which includes
  drawing the gusts and the noise in Python) and the drawing alone (``sim.conditions.prepare``);
  median of ``--reps`` runs, one warm-up first.  The issue's goal is <= 1.3x the clean run.
* x86 instructions per control period inside the C loop, clean and under those conditions
  (callgrind on the loop library's entry point, as ``bench.rotors``), when valgrind exists.
* A robustness table: the paper's and amv-tune's gains (bench/results/tuned_gains.toml) at wind
  and noise levels (final error, peak error after the first 10 s, time to 1 cm, divergence),
  120 s runs, one ``run_batch`` call per gain set (per-run ``conditions``).

The machine may be shared: the timings say how loaded it was only through their spread.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"

WINDY = {
    "wind": {"kind": "dryden", "velocity": [3.0, 0.0, 0.0], "intensity": [1.0, 0.8, 0.5], "altitude": 10.0, "seed": 1},
    "drag": {"coefficients": [0.1, 0.1, 0.2]},
    "sensing": {"position": 0.001, "attitude": 0.001, "velocity": 0.01, "angular_rate": 0.01, "seed": 2},
}


def _median_time(fn, reps):
    fn()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def cost(reps: int) -> dict:
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model
    from amv_codegen.sim.conditions import prepare
    from amv_codegen.spec.conditions import conditions_from_dict

    model = load_model()
    sim.run(model=model)
    sim.run(model=model, conditions=WINDY)
    clean_t, windy_t = [], []
    for _ in range(reps):  # interleaved: a drift of the machine's speed hits both alike
        t = time.perf_counter()
        sim.run(model=model)
        clean_t.append(time.perf_counter() - t)
        t = time.perf_counter()
        sim.run(model=model, conditions=WINDY)
        windy_t.append(time.perf_counter() - t)
    clean, windy = statistics.median(clean_t), statistics.median(windy_t)
    cond = conditions_from_dict(WINDY)
    prep, prep_t = _median_time(lambda: prepare(cond, n_periods=120_001, control_period=0.001, n_joints=2), reps)
    return {"clean_s": clean, "conditions_s": windy, "prepare_s": prep,
            "ratio": statistics.median([w / c for c, w in zip(clean_t, windy_t)]),
            "clean_times_s": clean_t, "conditions_times_s": windy_t}


#: amv-tune's gains on the set-point task (bench/results/tuned_gains.toml), the second gain set of the table
TUNED = ROOT / "bench" / "results" / "tuned_gains.toml"


def _child(kind: str, periods: int) -> None:
    """Fly ``periods`` periods of the paper's scenario, clean or windy (under callgrind)."""
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    sim.run(model=load_model(), duration=periods * 0.001, conditions=WINDY if kind == "windy" else None)


def loop_instructions() -> dict | None:
    from bench.rotors import loop_instructions as per_period

    out = {}
    for kind in ("clean", "windy"):
        n = per_period(["bench.conditions", "--child", kind])
        if n is None:
            return None
        out[kind] = n
    out["ratio"] = out["windy"] / out["clean"]
    return out


def robustness_cases() -> list[tuple[str, dict]]:
    """``(label, conditions)`` of the robustness table: still air, wind levels, noise levels, a delay."""
    cases = [("still air", {})]
    for w in (2.0, 4.0, 6.0):
        cases.append((f"constant {w:g} m/s + drag", {"wind": {"kind": "constant", "velocity": [w, 0.0, 0.0]},
                                                      "drag": {"coefficients": [0.1, 0.1, 0.2]}}))
    for sig in (0.5, 1.0, 2.0):
        cases.append((f"Dryden 3 m/s, sigma_u {sig:g} m/s + drag",
                      {"wind": {"kind": "dryden", "velocity": [3.0, 0.0, 0.0], "intensity": [sig, 0.8 * sig, 0.5 * sig],
                                "altitude": 10.0, "seed": 1}, "drag": {"coefficients": [0.1, 0.1, 0.2]}}))
    for scale in (1.0, 3.0, 10.0):
        cases.append((f"noise x{scale:g} (1 mm, 1 mrad, 1 cm/s, 10 mrad/s at x1)",
                      {"sensing": {"position": 0.001 * scale, "attitude": 0.001 * scale, "velocity": 0.01 * scale,
                                   "angular_rate": 0.01 * scale, "seed": 2}}))
    cases.append(("delay 1 period", {"sensing": {"delay": 1}}))
    return cases


def robustness(duration: float = 120.0, *, threads: int | None = None) -> tuple[list[dict], float]:
    """The table's rows for the paper's and the tuned gains, each gain set one ``run_batch`` call.

    Returns the rows and the seconds the batches took (C only).
    """
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    model = load_model()
    cases = robustness_cases()
    gain_sets = [("paper", None)] + ([("tuned", TUNED)] if TUNED.exists() else [])
    rows, wall = [], 0.0
    for gname, gains in gain_sets:
        b = sim.run_batch(model=model, conditions=[c for _, c in cases], gains=[gains] * len(cases), duration=duration,
                          log=("ee_pos_err",), threads=threads)
        wall += b.wall_time
        err = np.linalg.norm(b.logs["ee_pos_err"], axis=2)
        t1 = b.settling_time(0.01)
        for i, (label, _) in enumerate(cases):
            k10 = int(round(10.0 / b.control_period[i]))
            valid = err[i, :b.rows[i]]
            ok = b.status[i] == "ok"
            rows.append({"gains": gname, "case": label, "status": b.status[i], "stop_reason": b.stop_reason[i],
                         "t_final_s": float(b.t_final[i]),
                         "final_err_m": float(valid[-1]),
                         "peak_err_after_10s_m": float(valid[k10:].max()) if ok and valid.size > k10 else None,
                         "time_below_1cm_s": None if np.isnan(t1[i]) else float(t1[i])})
    return rows, wall


def markdown(c: dict, rows: list[dict], reps: int, wall: float, load: str = "") -> str:
    out = [f"Paper scenario, 120 s, backend c, {reps} interleaved pairs, medians; the ratio is the median of the "
           f"per-pair ratios (2-core machine{load}):", "",
           "| run | wall time |", "|---|---|",
           f"| clean | {c['clean_s']:.3f} s |",
           f"| Dryden wind + drag + sensor noise | {c['conditions_s']:.3f} s ({c['ratio']:.2f}x) |",
           f"| drawing the gusts and noise alone (`prepare`, serial; `sim.run` draws them on a background "
           f"thread while the C loop flies the rows already drawn) | {c['prepare_s']:.3f} s |", ""]
    cg = c.get("callgrind")
    if cg:
        out += [f"x86 instructions per control period inside the C loop (callgrind, portable build, unaffected by "
                f"load): clean {cg['clean']:.0f}, conditions {cg['windy']:.0f} ({cg['ratio']:.3f}x): one more "
                "forward-dynamics evaluation per step (the controller's ddchi is its model's at the measured state, "
                "not the plant's), the drag at every stage and the measurement.", ""]
    out += [
           "The paper's gains and amv-tune's (`bench/results/tuned_gains.toml`) under conditions: 120 s runs, "
           f"one `run_batch(conditions=[...], gains=[...])` per gain set ({wall:.1f} s of C for all of them; "
           "`python -m bench.conditions`).  Divergence: the stop reason and its time.", "",
           "| gains | case | status | final EE error | peak EE error after 10 s | time to 1 cm |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        fin = f"{r['final_err_m'] * 1e3:.2f} mm"
        peak = "-" if r["peak_err_after_10s_m"] is None else f"{r['peak_err_after_10s_m'] * 1e3:.2f} mm"
        t1 = "never" if r["time_below_1cm_s"] is None else f"{r['time_below_1cm_s']:.2f} s"
        status = r["status"] if r["status"] == "ok" else f"diverged ({r['stop_reason']} at t = {r['t_final_s']:.3f} s)"
        out.append(f"| {r['gains']} | {r['case']} | {status} | {fin} | {peak} | {t1} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.conditions", description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--child", nargs=2, metavar=("KIND", "PERIODS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _child(args.child[0], int(args.child[1]))
        return 0
    import os

    load = os.getloadavg()
    c = cost(args.reps)
    c["load_average"] = [load, os.getloadavg()]
    c["callgrind"] = loop_instructions()
    rows, wall = robustness()
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "conditions.json").write_text(json.dumps({"cost": c, "robustness": rows, "robustness_batch_s": wall},
                                                        indent=2))
    md = markdown(c, rows, args.reps, wall, f"; load average {load[0]:.2f} before, {c['load_average'][1][0]:.2f} after")
    (RESULTS / "conditions.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
