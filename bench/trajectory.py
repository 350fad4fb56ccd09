"""Trajectory tracking (issue 15): cost of a trajectory run in the compiled loop, and the tracking errors.

``python -m bench.trajectory [--gains FILE]`` writes ``bench/results/trajectory.json`` and
``bench/results/trajectory.md`` (``make bench`` copies the latter into BENCHMARKS.md).

* Timing: the paper's 120 s scenario at 1 kHz in the compiled loop, the set point against a
  0.2 m circle (period 20 s) about the same target, interleaved, wall time of ``sim.run`` (sampling
  the reference included).  Target: the circle within 1.2x of the set point.
* Tracking: the circle and a Lissajous curve (amplitudes 0.2, 0.2, 0.1 m at 0.05, 0.1, 0.05 Hz)
  about the paper's target, started at t = 20 s (after the set-point approach), flown for 120 s
  with and without eq. (10)'s feed-forward ``dx_ed``; RMS and maximum EE position error over
  20-120 s, and the CLIK's own error ``x_ed - x_er`` (the references' EE pose), which isolates eq. (10)
  from the inner loops.  With ``--gains``, a second gain set (e.g. amv-tune's ``tuned_gains.toml``).
  Also with ``[controller] reference_rates = true`` (beyond the paper).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"
CENTER = (0.77587, 0.5, 1.3816)


def trajectories():
    from amv_codegen.spec.trajectory import CircleTrajectory, LissajousTrajectory

    return {
        "circle": CircleTrajectory(center=CENTER, radius=0.2, period=20.0, start=20.0),
        "lissajous": LissajousTrajectory(center=CENTER, amplitude=(0.2, 0.2, 0.1), frequency=(0.05, 0.1, 0.05),
                                         start=20.0),
    }


def timing(reps: int = 7, log=print) -> dict:
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    model = load_model()
    circle = trajectories()["circle"]
    sim.run(model=model, duration=0.1)
    sim.run(model=model, duration=0.1, trajectory=circle)  # compile and warm outside the timing
    sp, tr = [], []
    for _ in range(reps):  # interleaved
        t = time.perf_counter()
        sim.run(model=model)
        sp.append(time.perf_counter() - t)
        t = time.perf_counter()
        sim.run(model=model, trajectory=circle)
        tr.append(time.perf_counter() - t)
        log(f"  set point {sp[-1]:.3f} s, circle {tr[-1]:.3f} s")
    ratios = [b / a for a, b in zip(sp, tr)]
    return {"set_point_s": sp, "circle_s": tr, "ratio_median": statistics.median(ratios),
            "ratio_of_medians": statistics.median(tr) / statistics.median(sp)}


def _clik_error(model, res) -> np.ndarray:
    """``||p_ed - p_er||`` per row: the EE position of the CLIK references (gamma_r with the measured sigma_b)."""
    from amv_codegen.laws.clik import chi_from_gamma

    out = np.empty(res.t.size)
    for k in range(res.t.size):
        p, _ = model.ee_pose(chi_from_gamma(res.gamma_r[k], res.chi[k, 4:6]))
        out[k] = np.linalg.norm(res.reference[k, :3] - p)
    return out


def tracking(gain_sets: dict, log=print) -> list[dict]:
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    model = load_model()
    rows = []
    for gname, gains in gain_sets.items():
        for kind, tr in trajectories().items():
            for ff, rr in ((True, False), (False, False), (True, True)):
                r = sim.run(model=model, trajectory=replace(tr, feedforward=ff), gains=gains,
                            options={"reference_rates": rr})
                seg = r.summary()["tracking_segments"][-1]
                mask = r.t >= 20.0
                clik = _clik_error(model, r)[mask]
                row = {"gains": gname, "trajectory": kind, "feedforward": ff, "reference_rates": rr, "status": r.status,
                       "saturated_periods": r.summary()["saturated_periods"],
                       "ee_pos_err_rms_m": seg["ee_pos_err_rms_m"], "ee_pos_err_max_m": seg["ee_pos_err_max_m"],
                       "ee_euler_err_rms_rad": seg["ee_euler_err_rms_rad"],
                       "clik_pos_err_rms_m": float(np.sqrt(np.mean(clik ** 2))), "clik_pos_err_max_m": float(clik.max())}
                rows.append(row)
                log(f"  {gname} {kind} ff={ff} rr={rr}: EE RMS {row['ee_pos_err_rms_m']:.4f} m, max "
                    f"{row['ee_pos_err_max_m']:.4f} m; CLIK RMS {row['clik_pos_err_rms_m']:.2e} m")
    return rows


def markdown(res: dict) -> str:
    t = res["timing"]
    sp, cc = t["set_point_s"], t["circle_s"]
    lines = [
        "The paper's 120 s scenario at 1 kHz in the compiled loop (`sim.run`, reference sampling included), "
        f"interleaved, {len(sp)} runs each: set point median {statistics.median(sp):.3f} s "
        f"[{min(sp):.3f}, {max(sp):.3f}], 0.2 m circle median {statistics.median(cc):.3f} s "
        f"[{min(cc):.3f}, {max(cc):.3f}]; ratio (median of per-pair ratios) {t['ratio_median']:.2f}x (target <= 1.2x). "
        f"Load average at start {res['loadavg_start']}, at end {res['loadavg_end']} (2 cores" + ("; above 2: contended)." if max(res['loadavg_start'][0], res['loadavg_end'][0]) > 2.0 else "; quiet)."),
        "",
        "Tracking from t = 20 s to 120 s (the references start at 20 s, after the set-point approach; "
        "`python -m bench.trajectory`). *EE*: the end effector's error against the reference; "
        "*CLIK*: the error of eq. (10)'s own state, `p_ed - p_er` (the references' EE pose), which "
        "the feed-forward drives to `de = -K e`. *reference rates*: `[controller] reference_rates = true` "
        "(beyond the paper: the derivative terms of eq. (12)-(15) on the rate error); *saturated*: control "
        "periods (of 120 001) in which a limit clipped (with the published x-y gains the tilt demand does).",
        "",
        "| gains | trajectory | feed-forward | reference rates | EE RMS (m) | EE max (m) | CLIK RMS (m) | CLIK max (m) "
        "| saturated |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["tracking"]:
        lines.append(f"| {r['gains']} | {r['trajectory']} | {'yes' if r['feedforward'] else 'no'} | "
                     f"{'yes' if r.get('reference_rates') else 'no'} | "
                     f"{r['ee_pos_err_rms_m']:.4f} | {r['ee_pos_err_max_m']:.4f} | {r['clik_pos_err_rms_m']:.2e} | "
                     f"{r['clik_pos_err_max_m']:.2e} | {r.get('saturated_periods', '')} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.trajectory", description=__doc__)
    p.add_argument("--gains", default=None, help="a second gains file to compare with the paper's")
    p.add_argument("--reps", type=int, default=7)
    args = p.parse_args(argv)
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    res = {"loadavg_start": [round(x, 2) for x in os.getloadavg()]}
    log("120 s: set point vs circle, compiled loop ...")
    res["timing"] = timing(args.reps, log=log)
    gain_sets = {"paper": None}
    if args.gains:
        gain_sets[Path(args.gains).name] = args.gains
    log("tracking errors ...")
    res["tracking"] = tracking(gain_sets, log=log)
    res["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "trajectory.json").write_text(json.dumps(res, indent=2) + "\n")
    md = markdown(res)
    (RESULTS / "trajectory.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
