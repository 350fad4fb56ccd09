"""Tutorial "Import a URDF": derive Borinot from its URDF (a model file naming it), fly it, write its replay page.

Needs the `derive` extra (pip install 'amv-codegen[derive]').

    python examples/urdf_import.py [--out DIR] [--quick]
"""

from _common import report, setup

out, quick = setup("urdf_import", __doc__)

import filecmp
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import amv_codegen
from amv_codegen import load_model, sim
from amv_codegen.replay import write_replay
from amv_codegen.sim import rundir

model_file = Path(amv_codegen.__file__).parent / "models" / "borinot.toml"  # urdf = "borinot/borinot_flying_arm_2.urdf"
t0 = time.perf_counter()
subprocess.run([sys.executable, "-m", "derive", str(model_file), "--out", str(out / "generated"), "--quiet"], check=True)
derive_s = time.perf_counter() - t0

model = load_model(out / "generated" / "borinot")
bundled = load_model("borinot")
# the derivation is deterministic: the same files as the bundled model's
same = all(filecmp.cmp(bundled.directory / f, model.directory / f, shallow=False)
           for f in sorted(p.name for p in model.directory.iterdir() if p.suffix in (".c", ".h")))

result = sim.run(model=model, duration=10.0 if quick else None)  # the model file's task: 0.5 m in 60 s
s = result.summary()
run_dir = out / "run"
rundir.write_run(result, run_dir)
write_replay(run_dir, result, model=model)  # drawn with the URDF's visual meshes

fig, ax = plt.subplots(figsize=(6.4, 3.6))
ax.plot(result.t, np.degrees(result.chi[:, 6:]), label=[f"q{i + 1}" for i in range(model.n_joints)])
ax.set_xlabel("t [s]")
ax.set_ylabel("joint angle [deg]")
ax.set_title("Borinot's arm joints on its reach task")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "borinot_joints.png", dpi=100)

report(out, {
    "status": s["status"],
    "converged": s["converged"],
    "nq": model.nq,
    "rotor_count": model.rotor_count,
    "same_c_as_bundled": same,
    "derive_wall_s": derive_s,
    "time_below_1cm_s": s["time_below_1cm_s"],
    "replay_page_mb": (run_dir / "replay.html").stat().st_size / 1e6,
}, quick=quick)
