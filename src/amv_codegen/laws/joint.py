"""Joint loop, eq. (15): ``U_m = kp (kp1 (q* - q) - kd dq)``, optionally plus gravity compensation."""

from __future__ import annotations

import numpy as np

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
    numpy.ndarray, shape (n,)
        Joint torques ``tau``, N m (N for prismatic joints).
    """
    q_ref = np.asarray(q_ref, dtype=float)
    tau = np.asarray(kp, dtype=float) * (np.asarray(kp1, dtype=float) * (q_ref - np.asarray(q, dtype=float))
                                         - np.asarray(kd, dtype=float) * np.asarray(dq, dtype=float))
    if tau.shape != q_ref.shape:
        tau = np.full(q_ref.shape, float(tau))
    if gravity is not None:
        tau = tau + np.asarray(gravity, dtype=float)
    return tau
