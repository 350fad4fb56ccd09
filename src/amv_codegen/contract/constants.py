"""Numerical constants shared by the Python reference and the generated C: one home each.

The generator renders them into the C (``derive/closed_loop.py``), the Python
controller and simulator read them from here, and
:func:`amv_codegen.contract.digest.contract_digest` covers them, so a change
here without a regeneration is caught when a generated directory is loaded.
"""

from __future__ import annotations

import math

__all__ = ["MAX_ABS_COORDINATE", "MAX_ABS_RATE", "MAX_MEASURED_COORDINATE", "MAX_MEASURED_RATE",
           "MIN_MEASURED_COS_TILT", "MAX_TARGET_PITCH", "MAX_ACTIVE_SET_ITERATIONS", "CRAMER_DET_THRESHOLD",
           "MAX_RUN_LOG_BYTES", "MIN_DESIRED_FORCE", "MIN_HEADING_SINE", "CONSTANTS"]

#: Divergence bound on every ``|chi_i|`` (m or rad): a run whose state leaves it has diverged.
MAX_ABS_COORDINATE = 1.0e3

#: Divergence bound on every ``|dchi_i|`` (m/s or rad/s).
MAX_ABS_RATE = 1.0e3

# Input validation of one control period (the C ``ctrl_step`` and ``HierarchicalController.step``):
# a measurement or target outside these bounds is refused before anything touches the controller
# state, and the period returns the safe command with status AMV_<MODEL>_STATUS_BAD_MEASUREMENT or
# _BAD_TARGET (contract/layouts.CTRL_STATUS).  The measurement bounds are the simulator's divergence
# bounds on purpose: the controller accepts exactly the states a run counts as not diverged
# (sim/result.check_state, the rollout's stop tests), so a simulated run never meets a refusal and
# valid input keeps the commands of before bit for bit.  NaN and inf fail every bound.

#: Every ``|chi_i|`` of a measurement (m or rad) must be <= this (= ``MAX_ABS_COORDINATE``).
MAX_MEASURED_COORDINATE = MAX_ABS_COORDINATE

#: Every ``|dchi_i|`` of a measurement (m/s or rad/s) must be <= this (= ``MAX_ABS_RATE``).
MAX_MEASURED_RATE = MAX_ABS_RATE

#: A measurement needs ``cos(theta) cos(phi) >`` this: a tilt below 90 deg (thrust with an upward
#: component; the divergence test of the simulator is the same).  Roll 172 deg is refused.
MIN_MEASURED_COS_TILT = 0.0

#: A target needs ``|pitch_ed| <`` this (rad, pi/2: the ZYX angles are singular at +-pi/2); its other
#: entries ``|x_ed_i| <= MAX_MEASURED_COORDINATE`` and, with a rate, ``|dx_ed_i| <= MAX_MEASURED_RATE``.
MAX_TARGET_PITCH = 0.5 * math.pi

#: Iterations of the active-set loop solve of the ``kdd`` terms when limits are on
#: (eq. 13-14 with the acceleration feedback; a consistent active set is found in
#: at most 2^3 tries for the three commands that depend on the base acceleration).
MAX_ACTIVE_SET_ITERATIONS = 8

#: The 3x3 ``kdd`` loop system is solved by Cramer's rule when
#: ``|det| > CRAMER_DET_THRESHOLD * (sum |M_ij|)^3`` (well conditioned), by LU otherwise.
CRAMER_DET_THRESHOLD = 1e-6

#: ``[controller] attitude = "geometric"``: the desired force needs ``|F_d| >`` this (N) to give the thrust
#: axis ``b3d = F_d / |F_d|``; below it the period returns the safe command with status
#: ``no_thrust_direction`` (contract/layouts.CTRL_STATUS), the state unchanged.
MIN_DESIRED_FORCE = 1e-6

#: ... and ``|b3d x b1c| >`` this (``b1c`` the CLIK's heading, horizontal): otherwise ``b1d`` is undefined
#: (the thrust axis horizontal along the heading), the same refusal.
MIN_HEADING_SINE = 1e-6

#: Largest full-rate log of one run (``sim.run``), bytes: a longer run is refused before anything is
#: allocated (the log is held in memory; 4 GiB is about 14 million control periods, ~4 h at 1 kHz).
MAX_RUN_LOG_BYTES = 4 * 2**30

#: Name -> value, for the generator's template context and the contract digest.
CONSTANTS = {
    "max_abs_coordinate": MAX_ABS_COORDINATE,
    "max_abs_rate": MAX_ABS_RATE,
    "max_measured_coordinate": MAX_MEASURED_COORDINATE,
    "max_measured_rate": MAX_MEASURED_RATE,
    "min_measured_cos_tilt": MIN_MEASURED_COS_TILT,
    "max_target_pitch": MAX_TARGET_PITCH,
    "max_active_set_iterations": MAX_ACTIVE_SET_ITERATIONS,
    "cramer_det_threshold": CRAMER_DET_THRESHOLD,
    "min_desired_force": MIN_DESIRED_FORCE,
    "min_heading_sine": MIN_HEADING_SINE,
}
