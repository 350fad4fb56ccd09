"""Tutorial "Stability and tuning": the stability report of the published gains (eq. 16-22), then a gain search.

    python examples/stability_tuning.py [--out DIR] [--quick]

The quick mode (the test suite's) analyses a 20 s run and skips the gain search.
"""

from _common import report, setup

out, quick = setup("stability_tuning", __doc__)

import json
import shutil

from amv_codegen.cli import stability, tune

code = stability.main(["--out", str(out / "stability"), "--stride", "20", "--quiet",
                       *(["--duration", "20"] if quick else [])])
if code != 0:
    raise SystemExit(code)
shutil.copy(out / "stability" / "poles.png", out / "poles.png")
st = json.loads((out / "stability" / "stability.json").read_text())
numbers = {
    "whole_loop_stable": st["whole_loop"]["locally_asymptotically_stable"],
    "eq22_negative_definite": st["composite_eq22"]["negative_definite"],
    "ee_time_constant_s": st["whole_loop"]["ee_visible_dominant"]["time_constant_s"],
    "ee_slowest_state": st["whole_loop"]["ee_visible_dominant"]["state"],
    "stable_step_rk4_ms": 1e3 * st["step_bounds"]["by_integrator"]["rk4"]["dt_max_s"],
}
if not quick:  # the search: the default budget of simulated candidates on the nominal model (no robust corners)
    shutil.rmtree(out / "tune", ignore_errors=True)
    code = tune.main(["--robust", "0", "--no-stability-report", "--quiet", "--out", str(out / "tune")])
    if code == 0:
        tj = json.loads((out / "tune" / "tune.json").read_text())
        numbers["published_time_below_1cm_s"] = tj["published"]["figures"].get("time_below_1cm_s")
        numbers["tuned_time_below_1cm_s"] = tj["tuned"]["figures"].get("time_below_1cm_s")
    numbers["tune_exit_status"] = code
report(out, numbers, quick=quick)
