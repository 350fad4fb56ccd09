"""Tutorial "Reach a target": the paper's task on the bundled benchmark, its error and the run directory.

    python examples/reach.py [--out DIR] [--quick]
"""

from _common import report, setup

out, quick = setup("reach", __doc__)

import matplotlib.pyplot as plt
import numpy as np

from amv_codegen import sim
from amv_codegen.sim import rundir

result = sim.run(duration=20.0 if quick else None)  # the paper's 120 s task at 1 kHz, in generated C
s = result.summary()
rundir.write_run(result, out / "run", figures=True)  # log.npz, summary.json, the paper's figures 4 and 5

err = np.linalg.norm(result.ee_pos_err, axis=1)
fig, ax = plt.subplots(figsize=(6.4, 3.6))
ax.semilogy(result.t, err)
ax.axhline(0.01, color="grey", ls="--", lw=0.8, label="1 cm")
ax.axhline(0.001, color="grey", ls=":", lw=0.8, label="1 mm")
ax.set_xlabel("t [s]")
ax.set_ylabel("|p_ed - p_e| [m]")
ax.set_title("End-effector position error, the paper's task")
ax.legend()
fig.tight_layout()
fig.savefig(out / "reach_error.png", dpi=100)

report(out, {
    "status": s["status"],
    "converged": s["converged"],
    "time_below_1cm_s": s["time_below_1cm_s"],
    "time_below_1mm_s": s["time_below_1mm_s"],
    "final_ee_pos_err_mm": 1e3 * s["final_ee_pos_err_norm_m"],
    "peak_tilt_deg": float(np.degrees(s["peak_tilt_rad"])),
}, quick=quick)
