"""Closed-loop inverse kinematics, eq. (10).

``dgamma_r = J_gamma^+ T_A(phi_er) (dx_ed + K e) - J_gamma^+ J_sigma dsigma_b``,
with both Jacobians evaluated at ``(sigma_b, gamma_r)`` (measured
``sigma_b = [theta, phi]``, reference ``gamma_r = [p_b; psi; q]``) and
``e = x_ed - x_er``, ``x_er`` the EE pose of ``(gamma_r, sigma_b)``; the
orientation part of ``e`` is the difference of ZYX angles wrapped to
(-pi, pi] (CONVENTIONS.md).

``J_gamma^+`` is the Moore-Penrose pseudo-inverse.  When the smallest
singular value ``s_min`` of ``J_gamma`` drops below ``threshold``, damped
least squares ``J^T (J J^T + lambda^2 I)^-1`` is used instead, with the
numerical-filtering damping ``lambda^2 = damping^2 (1 - (s_min/threshold)^2)``
(zero at the switch, ``damping^2`` at an exact singularity), and the flag
``dls_active`` is raised.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..rotations import T_A, matrix_to_euler_zyx, wrap_angle

__all__ = ["ClikResult", "damped_pinv", "chi_from_gamma", "gamma_from_chi", "clik_rate"]


class ClikResult(NamedTuple):
    """Output of :func:`clik_rate`.

    Attributes
    ----------
    dgamma_r : numpy.ndarray, shape (4 + n,)
        ``d(gamma_r)/dt``: m/s for ``p_b``, rad/s for ``psi``, rad/s (or m/s) for ``q``.
    dls_active : bool
        True when damped least squares replaced the pseudo-inverse.
    sigma_min : float
        Smallest singular value of ``J_gamma(sigma_b, gamma_r)``.
    error : numpy.ndarray, shape (6,)
        ``e = x_ed - x_er`` (m, rad; angles wrapped).
    """

    dgamma_r: np.ndarray
    dls_active: bool
    sigma_min: float
    error: np.ndarray


def damped_pinv(J, *, threshold: float = 1e-3, damping: float = 1e-2):
    """Pseudo-inverse with a damped-least-squares fallback near singularities.

    Parameters
    ----------
    J : array_like, shape (m, k)
    threshold : float
        ``epsilon``: damped least squares when ``s_min < epsilon``.
    damping : float
        ``lambda_max``; ``lambda^2 = lambda_max^2 (1 - (s_min/epsilon)^2)``.

    Returns
    -------
    J_inv : numpy.ndarray, shape (k, m)
        ``V diag(s / (s^2 + lambda^2)) U^T`` (``lambda = 0``: the pseudo-inverse).
    dls_active : bool
    sigma_min : float
        Smallest of the ``min(m, k)`` singular values.
    """
    J = np.asarray(J, dtype=float)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    s_min = float(s[-1]) if s.size else 0.0
    if s_min >= threshold:
        inv_s = 1.0 / s
        active = False
    else:
        lam2 = damping * damping * (1.0 - (s_min / threshold) ** 2)
        inv_s = s / (s * s + lam2)
        active = True
    return (Vt.T * inv_s) @ U.T, active, s_min


def chi_from_gamma(gamma, sigma_b) -> np.ndarray:
    """Assemble ``chi = [x, y, z, psi, theta, phi, q]`` from ``gamma = [p_b; psi; q]`` and ``sigma_b = [theta, phi]``.

    Parameters
    ----------
    gamma : array_like, shape (4 + n,)
    sigma_b : array_like, shape (2,)

    Returns
    -------
    numpy.ndarray, shape (6 + n,)
    """
    gamma = np.asarray(gamma, dtype=float)
    return np.concatenate((gamma[:4], np.asarray(sigma_b, dtype=float)[:2], gamma[4:]))


def gamma_from_chi(chi) -> np.ndarray:
    """The controlled variables ``gamma = [p_b; psi; q]`` of ``chi``, shape (4 + n,)."""
    chi = np.asarray(chi, dtype=float)
    return np.concatenate((chi[:4], chi[6:]))


def clik_rate(model, gamma_r, *, sigma_b, dsigma_b, x_ed, dx_ed=None, k=(1.0,) * 6,
              threshold: float = 1e-3, damping: float = 1e-2) -> ClikResult:
    """Eq. (10): the rate of the CLIK references.

    Parameters
    ----------
    model : Model
        Runtime model (``jacobians``, ``ee_pose``).
    gamma_r : array_like, shape (4 + n,)
        Current references ``[p_b*; psi*; q*]`` (m, rad, rad or m).
    sigma_b : array_like, shape (2,)
        Measured ``[theta, phi]``, rad.
    dsigma_b : array_like, shape (2,)
        Measured ``[dtheta, dphi]``, rad/s.
    x_ed : array_like, shape (6,)
        Desired EE pose ``[p_ed (m); phi_ed (ZYX, rad)]``.
    dx_ed : array_like, shape (6,), optional
        Its rate ``[dp_ed; dphi_ed]`` (default zero: a set point).
    k : array_like, shape (6,)
        Diagonal of ``K`` (1/s).
    threshold, damping : float
        See :func:`damped_pinv`.

    Returns
    -------
    ClikResult
    """
    chi_r = chi_from_gamma(gamma_r, sigma_b)
    p, R = model.ee_pose(chi_r)
    phi_er = matrix_to_euler_zyx(R)
    x_ed = np.asarray(x_ed, dtype=float)
    e = np.empty(6)
    e[:3] = x_ed[:3] - p
    e[3:] = wrap_angle(x_ed[3:] - phi_er)
    w = np.asarray(k, dtype=float) * e
    if dx_ed is not None:
        w = w + np.asarray(dx_ed, dtype=float)
    J_g, J_s = model.jacobians(chi_r)
    J_inv, active, s_min = damped_pinv(J_g, threshold=threshold, damping=damping)
    v = T_A(phi_er) @ w - J_s @ np.asarray(dsigma_b, dtype=float)
    return ClikResult(J_inv @ v, active, s_min, e)
