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

from amv_codegen.laws.ops import cos, sin, wrap_to_pi
from amv_codegen.spec.limits import TASK_COORDINATES


#: Compute the exact smallest singular value even on the fast path (slower; for diagnostics).
_EXACT_SIGMA = False

__all__ = ["ClikResult", "damped_pinv", "chi_from_gamma", "gamma_from_chi", "clik_rate", "pose_error", "T_A_times",
           "T_A_inv_times", "task_rows"]


class ClikResult(NamedTuple):
    """Output of :func:`clik_rate`.

    Attributes
    ----------
    dgamma_r : numpy.ndarray, shape (4 + n,)
        ``d(gamma_r)/dt``: m/s for ``p_b``, rad/s for ``psi``, rad/s (or m/s) for ``q``.
    dls_active : bool
        True when damped least squares replaced the pseudo-inverse.
    sigma_min : float
        Smallest singular value of ``J_gamma(sigma_b, gamma_r)`` (or the
        lower bound of :func:`damped_pinv` when that clears the threshold).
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
        Smallest of the ``min(m, k)`` singular values.  For a square ``J``
        whose bound ``1 / ||J^-1||_F`` (<= s_min) already clears the
        threshold, that bound is returned instead (no SVD is computed).
    """
    J = np.asarray(J, dtype=float)
    m, k = J.shape
    if m == k:
        # Fast path: s_min >= 1 / ||J^-1||_F, so if that bound clears the
        # threshold the pseudo-inverse is the inverse and no SVD is needed.
        try:
            J_inv = np.linalg.inv(J)
        except np.linalg.LinAlgError:
            J_inv = None
        if J_inv is not None:
            flat = J_inv.ravel()
            fro = math.sqrt(float(flat @ flat))
            if math.isfinite(fro) and fro > 0.0 and 1.0 / fro >= threshold:
                s_min = float(np.linalg.svd(J, compute_uv=False)[-1]) if _EXACT_SIGMA else 1.0 / fro
                return J_inv, False, s_min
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


def pose_error(p, phi, x_ed) -> list:
    """The CLIK error of eq. (10), ``e = x_ed - x_er`` (6 entries: m, then rad wrapped to (-pi, pi]).

    ``p`` (3) and ``phi`` (3, ZYX) are the pose at the references; floats or
    CasADi expressions (:mod:`amv_codegen.laws.ops`).
    """
    return [x_ed[0] - p[0], x_ed[1] - p[1], x_ed[2] - p[2]] + [wrap_to_pi(x_ed[3 + i] - phi[i]) for i in range(3)]


def T_A_times(phi, w) -> list:
    """``T_A(phi) w`` of eqs. (5)-(6) for ZYX angles ``phi`` (6 entries), floats or CasADi expressions."""
    cs, ss = cos(phi[0]), sin(phi[0])
    ct, st = cos(phi[1]), sin(phi[1])
    w3, w4, w5 = w[3], w[4], w[5]
    return [w[0], w[1], w[2], -ss * w4 + cs * ct * w5, cs * w4 + ss * ct * w5, w3 - st * w5]


def T_A_inv_times(phi, omega) -> list:
    """``T_A(phi)^-1 [v; omega]`` of eqs. (5)-(6): the ZYX angle rates ``(yaw, pitch, roll)`` of the angular
    velocity ``omega`` (world), after the 3 linear entries unchanged (6 entries, floats or CasADi expressions).

    Singular at ``cos(pitch) = 0``, as the ZYX angles themselves.
    """
    cs, ss = cos(phi[0]), sin(phi[0])
    ct, st = cos(phi[1]), sin(phi[1])
    ox, oy, oz = omega[3], omega[4], omega[5]
    droll = (cs * ox + ss * oy) / ct
    return [omega[0], omega[1], omega[2], oz + st * droll, -ss * ox + cs * oy, droll]


def task_rows(task) -> tuple | None:
    """The rows of ``x_ed`` a ``[controller] task`` selects (indices into ``x, y, z, yaw, pitch, roll``),
    or ``None`` for all six (the paper's CLIK, computed as before)."""
    rows = tuple(i for i, c in enumerate(TASK_COORDINATES) if c in task)
    return None if len(rows) == 6 else rows


def _euler_zyx(R) -> list:
    """ZYX angles of a rotation matrix (as :func:`amv_codegen.laws.rotations.matrix_to_euler_zyx`), list of 3."""
    (r00, _, _), (r10, _, _), (r20, r21, r22) = R.tolist()
    return [math.atan2(r10, r00), math.asin(max(-1.0, min(1.0, -r20))), math.atan2(r21, r22)]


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
              threshold: float = 1e-3, damping: float = 1e-2, rows: tuple | None = None) -> ClikResult:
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
    rows : tuple of int, optional
        The task's rows of ``x_ed`` (:func:`task_rows`); ``None``: all six, ``J_gamma^+ (T_A w - J_sigma
        dsigma_b)`` as eq. (10).  With a selection the CLIK works in the analytic (ZYX-rate) coordinates:
        ``dgamma_r = (S J_A)^+ S (w - T_A^-1 J_sigma dsigma_b)``, ``J_A = T_A^-1 J_gamma`` (6, 4 + n) and
        ``S`` the selected rows, so an EE coordinate left out is neither controlled nor a singular row.

    Returns
    -------
    ClikResult
        ``sigma_min`` is that of the selected rows' Jacobian.
    """
    gamma_r = np.asarray(gamma_r, dtype=float)
    chi_r = np.concatenate((gamma_r[:4], np.asarray(sigma_b, dtype=float), gamma_r[4:]))
    p, R = model.ee_pose(chi_r)
    phi_er = _euler_zyx(R)
    xd = np.asarray(x_ed, dtype=float).tolist()
    pl = p.tolist()
    e = pose_error(pl, phi_er, xd)
    kl = k.tolist() if isinstance(k, np.ndarray) else list(k)
    w = [kl[i] * e[i] for i in range(6)]
    if dx_ed is not None:
        dl = np.asarray(dx_ed, dtype=float).tolist()
        w = [w[i] + dl[i] for i in range(6)]
    J_g, J_s = model.jacobians(chi_r)
    if rows is not None:
        J_a = np.array(T_A_inv_times(phi_er, J_g)).reshape(6, -1)
        v = np.asarray(w) - np.array(T_A_inv_times(phi_er, (J_s @ np.asarray(dsigma_b, dtype=float)).tolist()))
        sel = list(rows)
        J_inv, active, s_min = damped_pinv(J_a[sel], threshold=threshold, damping=damping)
        return ClikResult(J_inv @ v[sel], active, s_min, np.array(e))
    J_inv, active, s_min = damped_pinv(J_g, threshold=threshold, damping=damping)
    v = np.array(T_A_times(phi_er, w)) - J_s @ np.asarray(dsigma_b, dtype=float)
    return ClikResult(J_inv @ v, active, s_min, np.array(e))
