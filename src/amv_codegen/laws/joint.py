"""Joint loop, eq. (15): ``U_m = kp (kp1 (q* - q) - kd dq)``, optionally plus gravity compensation."""

from __future__ import annotations

import numpy as np

from amv_codegen.laws.ops import is_number, length

__all__ = ["joint_pd"]


def joint_pd(q_ref, q, *, dq, kp, kp1, kd, gravity=None) -> np.ndarray:
    """Eq. (15), per joint.

    Parameters
    ----------
    q_ref : array_like, shape (n,)
        References ``q*`` from the CLIK, rad (m for prismatic joints).
    q : array_like, shape (n,)
        Measured joint coordinates.
    dq : array_like, shape (n,)
        Measured joint rates.
    kp, kp1, kd : float or array_like, shape (n,)
        Gains (dimensionless, N m / rad, s).
    gravity : array_like, shape (n,), optional
        Arm rows of ``g(chi)`` of eq. (8) (``model.gravity(chi)[6:]``), added
        as gravity compensation; ``None`` (the paper) adds nothing.

    Returns
    -------
    numpy.ndarray, shape (n,), or list of CasADi expressions
        Joint torques ``tau``, N m (N for prismatic joints); a list when any
        input is symbolic (:mod:`amv_codegen.laws.ops`).
    """
    n = length(q_ref)
    kp, kp1, kd = ([v] * n if is_number(v) else v for v in (kp, kp1, kd))
    # elementwise, so that the same lines serve floats and CasADi symbols (laws/ops.py);
    # each entry rounds exactly as the vectorized numpy expression did
    tau = [kp[i] * (kp1[i] * (q_ref[i] - q[i]) - kd[i] * dq[i]) for i in range(n)]
    if gravity is not None:
        tau = [tau[i] + gravity[i] for i in range(n)]
    return np.array(tau, dtype=float) if all(is_number(t) for t in tau) else tau
