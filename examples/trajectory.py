"""Tutorial "Fly a trajectory": a 0.2 m circle after the set-point approach, with and without reference rates.

    python examples/trajectory.py [--out DIR] [--quick]
"""

from _common import report, setup

out, quick = setup("trajectory", __doc__)

import matplotlib.pyplot as plt
import numpy as np

from amv_codegen import sim

# the paper's target is the circle's centre; the circle starts at 20 s, after the approach
circle = {"kind": "circle", "center": [0.77587, 0.5, 1.3816], "radius": 0.2, "period": 20.0, "start": 20.0}
duration = 60.0 if quick else 120.0
paper = sim.run(trajectory=circle, duration=duration)
rates = sim.run(trajectory=circle, duration=duration, options={"reference_rates": True})

fig, ax = plt.subplots(figsize=(5.2, 5.2))
after = paper.t >= circle["start"]
ax.plot(paper.ee_pos_ref[after, 0], paper.ee_pos_ref[after, 1], "k--", lw=1, label="reference")
ax.plot(paper.ee_pos[after, 0], paper.ee_pos[after, 1], label="published gains")
ax.plot(rates.ee_pos[after, 0], rates.ee_pos[after, 1], label="reference_rates = true")
ax.set_aspect("equal")
ax.set_xlabel("x [m]")
ax.set_ylabel("y [m]")
ax.set_title("End effector on the circle (top view, t >= 20 s)")
ax.legend(loc="upper right", fontsize=8)
fig.tight_layout()
fig.savefig(out / "trajectory_top_view.png", dpi=100)


def circle_rms(r) -> float:
    """RMS EE position error on the circle's segment (after its start), m."""
    return r.summary()["tracking_segments"][-1]["ee_pos_err_rms_m"]


report(out, {
    "status": [paper.status, rates.status],
    "circle_rms_published_m": circle_rms(paper),
    "circle_rms_reference_rates_m": circle_rms(rates),
    "saturated_fraction_reference_rates": float(np.count_nonzero(rates.saturated) / rates.t.size),
}, quick=quick)
