"""Numerical constants shared by the Python reference and the generated C: one home each.

The generator renders them into the C (``derive/closed_loop.py``), the Python
controller and simulator read them from here, and
:func:`amv_codegen.contract.digest.contract_digest` covers them, so a change
here without a regeneration is caught when a generated directory is loaded.
"""

from __future__ import annotations

__all__ = ["MAX_ABS_COORDINATE", "MAX_ABS_RATE", "MAX_ACTIVE_SET_ITERATIONS", "CRAMER_DET_THRESHOLD", "MAX_RUN_LOG_BYTES",
           "CONSTANTS"]

#: Divergence bound on every ``|chi_i|`` (m or rad): a run whose state leaves it has diverged.
MAX_ABS_COORDINATE = 1.0e3

#: Divergence bound on every ``|dchi_i|`` (m/s or rad/s).
MAX_ABS_RATE = 1.0e3

#: Iterations of the active-set loop solve of the ``kdd`` terms when limits are on
#: (eq. 13-14 with the acceleration feedback; a consistent active set is found in
#: at most 2^3 tries for the three commands that depend on the base acceleration).
MAX_ACTIVE_SET_ITERATIONS = 8

#: The 3x3 ``kdd`` loop system is solved by Cramer's rule when
#: ``|det| > CRAMER_DET_THRESHOLD * (sum |M_ij|)^3`` (well conditioned), by LU otherwise.
CRAMER_DET_THRESHOLD = 1e-6

#: Largest full-rate log of one run (``sim.run``), bytes: a longer run is refused before anything is
#: allocated (the log is held in memory; 4 GiB is about 14 million control periods, ~4 h at 1 kHz).
MAX_RUN_LOG_BYTES = 4 * 2**30

#: Name -> value, for the generator's template context and the contract digest.
CONSTANTS = {
    "max_abs_coordinate": MAX_ABS_COORDINATE,
    "max_abs_rate": MAX_ABS_RATE,
    "max_active_set_iterations": MAX_ACTIVE_SET_ITERATIONS,
    "cramer_det_threshold": CRAMER_DET_THRESHOLD,
}
