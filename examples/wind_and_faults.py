"""Tutorial "Wind and faults": Dryden gusts, drag, sensor noise and a rotor losing 30 % of its thrust.

    python examples/wind_and_faults.py [--out DIR] [--quick]
"""

from _common import report, setup

out, quick = setup("wind_and_faults", __doc__)

import matplotlib.pyplot as plt
import numpy as np

from amv_codegen import sim

conditions = {
    # a 2 m/s mean wind along x with gusts (MIL-F-8785C Dryden, 10 m altitude), seeded
    "wind": {"kind": "dryden", "velocity": [2.0, 0.0, 0.0], "intensity": [0.5, 0.5, 0.25], "seed": 7},
    "drag": {"coefficients": [0.1, 0.1, 0.2], "rotor": 0.05},  # RotorPy-like parasitic and rotor drag
    "sensing": {"position": 0.002, "attitude": 0.002, "seed": 3},  # what the controller measures
    # from 80 s on, rotor 2 gives 70 % of the thrust its motor makes; the allocation is not told
    "fault": [{"kind": "rotor", "rotor": 2, "effectiveness": 0.7, "t": 80.0}],
}
duration = 20.0 if quick else 120.0
if quick:
    conditions["fault"][0]["t"] = 10.0
calm = sim.run(model="pelican_2dof_quadx", duration=duration)
windy = sim.run(model="pelican_2dof_quadx", duration=duration, conditions=conditions)

fig, ax = plt.subplots(figsize=(6.4, 3.6))
ax.semilogy(calm.t, np.linalg.norm(calm.ee_pos_err, axis=1), label="still air")
ax.semilogy(windy.t, np.linalg.norm(windy.ee_pos_err, axis=1), label="wind, drag, noise, rotor fault", lw=0.8)
ax.axvline(conditions["fault"][0]["t"], color="grey", ls=":", lw=0.8)
ax.set_xlabel("t [s]")
ax.set_ylabel("|EE error| [m]")
ax.set_title("The quadrotor X in gusts, with a rotor fault (dotted line)")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "wind_and_faults.png", dpi=100)

last = windy.t >= 0.9 * duration  # the last 10 % of the run
after = windy.t >= conditions["fault"][0]["t"]
report(out, {
    "status": [calm.status, windy.status],
    "still_air_final_err_mm": 1e3 * float(np.linalg.norm(calm.ee_pos_err[-1])),
    "windy_rms_err_last_10pct_mm": 1e3 * float(np.sqrt(np.mean(np.sum(windy.ee_pos_err[last] ** 2, axis=1)))),
    "windy_peak_err_after_fault_m": float(np.max(np.linalg.norm(windy.ee_pos_err[after], axis=1))),
    "windy_max_err_last_10pct_mm": 1e3 * float(np.max(np.linalg.norm(windy.ee_pos_err[last], axis=1))),
    "faulty_rotor_final_thrust_n": float(windy.rotor_thrust[-1, 1]),
}, quick=quick)
