"""Tutorial "Firmware": the float C99 controller of generated/<model>/firmware/ flown in the loop.

The plant stays double (Python, RK4); the controller is the firmware build, compiled for the
host as it would be for a flight controller (float, no heap, no globals).

    python examples/firmware.py [--out DIR] [--quick]
"""

from _common import report, setup

out, quick = setup("firmware", __doc__)

import matplotlib.pyplot as plt
import numpy as np

from amv_codegen import load_model, sim
from amv_codegen.sim.firmware import run_with_firmware

model = load_model()
duration = 2.0 if quick else 10.0  # the Python plant runs at ~8x real time
reference = sim.run(model=model, duration=duration, backend="python")  # the double controller of src/amv_codegen/laws
flown = run_with_firmware(model=model, duration=duration)  # the float firmware controller

diff = np.linalg.norm(flown.ee_pos - reference.ee_pos, axis=1)
fig, ax = plt.subplots(figsize=(6.4, 3.6))
ax.semilogy(flown.t[1:], np.maximum(diff[1:], 1e-12))
ax.set_xlabel("t [s]")
ax.set_ylabel("|p_e(float firmware) - p_e(double)| [m]")
ax.set_title("The float firmware controller against the double reference")
fig.tight_layout()
fig.savefig(out / "firmware_vs_double.png", dpi=100)

files = sorted(p.name for p in (model.directory / "firmware").iterdir())
report(out, {
    "status": [reference.status, flown.status],
    "max_ee_difference_um": 1e6 * float(diff.max()),
    "final_ee_err_mm": [1e3 * float(np.linalg.norm(r.ee_pos_err[-1])) for r in (reference, flown)],
    "firmware_files": files,
}, quick=quick)
