"""``python -m bench.conditions``: the cost of real conditions and the paper's gains under them.

Writes bench/results/conditions.json and bench/results/conditions.md (a section for BENCHMARKS.md).

* Wall time of the paper's 120 s scenario (backend ``"c"``), clean and with Dryden wind
  (3 m/s mean, intensities 1.0/0.8/0.5 m/s at 10 m), base drag (0.1, 0.1, 0.2 N/(m/s)^2) and
  sensor noise (1 mm, 1 mrad, 1 cm/s, 10 mrad/s): the whole ``sim.run`` (which includes
  drawing the gusts and the noise in Python) and the drawing alone (``sim.conditions.prepare``);
  median of ``--reps`` runs, one warm-up first.  The issue's goal is <= 1.3x the clean run.
* A robustness table: the paper's gains at wind and noise levels (final error, peak error after
  the first 10 s, time to 1 cm, divergence), 120 s runs.

The machine may be shared: the timings say how loaded it was only through their spread.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path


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
    clean, clean_t = _median_time(lambda: sim.run(model=model), reps)
    windy, windy_t = _median_time(lambda: sim.run(model=model, conditions=WINDY), reps)
    cond = conditions_from_dict(WINDY)
    prep, prep_t = _median_time(lambda: prepare(cond, n_periods=120_001, control_period=0.001, n_joints=2), reps)
    return {"clean_s": clean, "conditions_s": windy, "prepare_s": prep, "ratio": windy / clean,
            "ratio_without_prepare": (windy - prep) / clean, "clean_times_s": clean_t, "conditions_times_s": windy_t}


def robustness(duration: float = 120.0) -> list[dict]:
    from amv_codegen import sim

    rows = []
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
    for label, cond in cases:
        r = sim.run(duration=duration, conditions=cond)
        s = r.summary()
        err = r.ee_pos_err_norm
        k10 = int(10.0 / r.scenario.control_period)
        rows.append({"case": label, "status": s["status"], "divergence": s["divergence"],
                     "final_err_m": float(err[-1]), "peak_err_after_10s_m": float(err[k10:].max()) if err.size > k10 else None,
                     "time_below_1cm_s": s["time_below_1cm_s"]})
    return rows


def markdown(c: dict, rows: list[dict], reps: int) -> str:
    out = [f"Paper scenario, 120 s, backend c, median of {reps} (contended 2-core machine):", "",
           "| run | wall time |", "|---|---|",
           f"| clean | {c['clean_s']:.3f} s |",
           f"| Dryden wind + drag + sensor noise | {c['conditions_s']:.3f} s ({c['ratio']:.2f}x) |",
           f"| of which drawing the gusts and noise in Python | {c['prepare_s']:.3f} s |",
           f"| the loop alone | {c['conditions_s'] - c['prepare_s']:.3f} s ({c['ratio_without_prepare']:.2f}x) |", "",
           "The paper's gains under conditions (120 s runs, `python -m bench.conditions`):", "",
           "| case | status | final EE error | peak EE error after 10 s | time to 1 cm |", "|---|---|---|---|---|"]
    for r in rows:
        fin = f"{r['final_err_m'] * 1e3:.2f} mm"
        peak = "-" if r["peak_err_after_10s_m"] is None else f"{r['peak_err_after_10s_m'] * 1e3:.2f} mm"
        t1 = "never" if r["time_below_1cm_s"] is None else f"{r['time_below_1cm_s']:.2f} s"
        status = r["status"] if r["status"] == "ok" else f"diverged ({r['divergence']})"
        out.append(f"| {r['case']} | {status} | {fin} | {peak} | {t1} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.conditions", description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args(argv)
    c = cost(args.reps)
    rows = robustness()
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "conditions.json").write_text(json.dumps({"cost": c, "robustness": rows}, indent=2))
    md = markdown(c, rows, args.reps)
    (RESULTS / "conditions.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
