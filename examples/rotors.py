"""Tutorial "Rotors": the benchmark on a quadrotor X, the wrench allocated to four rotors with motor lag.

    python examples/rotors.py [--out DIR] [--quick]
"""

from _common import report, setup

out, quick = setup("rotors", __doc__)

import matplotlib.pyplot as plt
import numpy as np

from amv_codegen import load_model, sim

model = load_model("pelican_2dof_quadx")  # a bundled model by name: [[rotor]] tables, rotor actuation by default
duration = 20.0 if quick else None
rotors = sim.run(model=model, duration=duration)
ideal = sim.run(model=model, duration=duration, actuation="ideal")  # the wrench applied as commanded

fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
early = rotors.t <= 5.0
for i in range(rotors.rotor_thrust.shape[1]):
    ax1.plot(rotors.t[early], rotors.rotor_thrust[early, i], label=f"rotor {i + 1}")
ax1.set_ylabel("thrust [N]")
ax1.set_title("Rotor thrusts (first 5 s) and the EE error, rotors vs ideal actuation")
ax1.legend(fontsize=8, ncol=4)
ax2.semilogy(rotors.t[early], np.linalg.norm(rotors.ee_pos_err[early], axis=1), label="rotors")
ax2.semilogy(ideal.t[early], np.linalg.norm(ideal.ee_pos_err[early], axis=1), "--", label="ideal")
ax2.set_xlabel("t [s]")
ax2.set_ylabel("|EE error| [m]")
ax2.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "rotor_thrusts.png", dpi=100)

s = rotors.summary()
report(out, {
    "status": s["status"],
    "converged": s["converged"],
    "rotor_count": model.rotor_count,
    "hover_thrust_per_rotor_n": float(model.total_mass * model.gravity_accel / model.rotor_count),
    "final_rotor_thrust_n": rotors.rotor_thrust[-1].tolist(),
    "time_below_1cm_s": s["time_below_1cm_s"],
    "ideal_time_below_1cm_s": ideal.summary()["time_below_1cm_s"],
}, quick=quick)
