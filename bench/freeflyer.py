"""The free-flyer base (issue 25): cost of the paper's 120 s run on the free-flyer plant against the ZYX plant.

``python -m bench.freeflyer [--reps N]`` writes ``bench/results/freeflyer.json`` and ``bench/results/freeflyer.md``.

The paper's scenario (pelican_2dof, 120 s at 1 kHz, RK4) in the compiled loop, ``sim.run(coordinates="zyx")``
against ``sim.run(coordinates="freeflyer")`` (RKMK4 on SE(3) x R^n, the ff kernels, the ZYX view each period),
interleaved in one process, wall time of ``sim.run``; the ratio is the median of the per-pair ratios
(target <= 1.2x).  Also the largest EE position difference of the two runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"


def timing(reps: int = 9, log=print) -> dict:
    from amv_codegen import sim
    from amv_codegen.runtime.model import load_model

    model = load_model()
    for coords in ("zyx", "freeflyer"):  # compile and warm outside the timing
        sim.run(model=model, duration=0.1, coordinates=coords)
    load0 = list(os.getloadavg())
    zyx, ff = [], []
    for _ in range(reps):  # interleaved
        t = time.perf_counter()
        rz = sim.run(model=model, coordinates="zyx")
        zyx.append(time.perf_counter() - t)
        t = time.perf_counter()
        rf = sim.run(model=model, coordinates="freeflyer")
        ff.append(time.perf_counter() - t)
        log(f"  zyx {zyx[-1]:.3f} s, freeflyer {ff[-1]:.3f} s")
    return {"zyx_s": zyx, "freeflyer_s": ff, "ratio_median": statistics.median(b / a for a, b in zip(zyx, ff)),
            "ee_pos_max_diff_m": float(np.abs(rf.ee_pos - rz.ee_pos).max()),
            "load_start": load0, "load_end": list(os.getloadavg())}


def markdown(r: dict) -> str:
    def med(xs):
        return f"{statistics.median(xs):.3f} s [{min(xs):.3f}, {max(xs):.3f}]"

    return (f"The paper's 120 s scenario at 1 kHz (pelican_2dof, RK4) in the compiled loop, `sim.run(coordinates=...)`, "
            f"interleaved, {len(r['zyx_s'])} runs each: ZYX plant median {med(r['zyx_s'])}, free-flyer plant (RKMK4 on "
            f"SE(3) x R^n) median {med(r['freeflyer_s'])}; ratio (median of per-pair ratios) {r['ratio_median']:.2f}x "
            f"(target <= 1.2x). The two EE trajectories differ by at most {r['ee_pos_max_diff_m']:.1e} m. Command: "
            f"`python -m bench.freeflyer --reps {len(r['zyx_s'])}`. Load average "
            f"at start {[round(x, 2) for x in r['load_start']]}, at end {[round(x, 2) for x in r['load_end']]} (2 cores).\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.freeflyer", description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=9)
    args = ap.parse_args(argv)
    r = timing(args.reps)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "freeflyer.json").write_text(json.dumps(r, indent=2) + "\n")
    md = markdown(r)
    (RESULTS / "freeflyer.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
