"""Control allocation: the controller's ``[T, tau_x, tau_y, tau_z]`` to rotor thrusts within their limits.

The reference implementation of the strategy documented in ``docs/rotors.md``
(after PX4's sequential desaturation with airmode off; no code copied):

1. ``f = A[:, :3] [T, tau_x, tau_y]`` -- thrust, roll and pitch first, no yaw
   (``A`` = :attr:`amv_codegen.contract.actuators.RotorSet.allocation`, the exact
   inverse of the ``[fz, mx, my, mz]`` rows of ``W`` for 4 rotors, their
   pseudo-inverse otherwise, fixed at load time);
2. desaturate along the thrust column, reducing thrust only (airmode off: the
   thrust is never raised to make room);
3. desaturate along the roll column, then along the pitch column (the moments
   are reduced only when lowering the thrust did not suffice);
4. add yaw ``A[:, 3] tau_z`` and desaturate along the yaw column against
   ``thrust_max`` raised by :data:`~amv_codegen.contract.actuators.YAW_HEADROOM`
   of the range (yaw gives way first: roll and pitch are not touched again);
5. desaturate along the thrust column again, reducing only (the yaw headroom is
   taken from the thrust);
6. clip to ``[thrust_min, thrust_max]``: the result never exceeds a limit.

A desaturation along a column ``v`` moves ``f`` by ``k v``, with ``k`` the sum of
the most negative and the most positive step that brings each violating rotor
to its bound, and repeats once with half of the new step (two passes converge
in the usual cases; the final clip covers the rest).  Within limits every step
is the identity, so an unsaturated command is allocated exactly: ``W4 f = c``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amv_codegen.contract.actuators import YAW_HEADROOM, RotorSet

__all__ = ["Allocation", "allocate", "desaturation_gain", "fault_aware_columns"]

#: Column entries below this magnitude do not move a rotor (PX4 uses the same guard).
_EPS = 1e-9


@dataclass(frozen=True)
class Allocation:
    """One allocation.

    Attributes
    ----------
    thrust : numpy.ndarray, shape (nr,)
        Rotor thrust commands, N, each within ``[thrust_min, thrust_max]``.
    saturated : int
        Bit ``i`` set when rotor ``i``'s unconstrained thrust ``(A c)_i`` lay outside its limits.
    wrench : numpy.ndarray, shape (6,)
        The body wrench of ``thrust``, ``W f`` (N, N m): what the rotors deliver once they reach it.
    """

    thrust: np.ndarray
    saturated: int
    wrench: np.ndarray


def desaturation_gain(v: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The step ``k`` along ``v`` that brings the thrusts ``f`` (nr,) towards ``[lo, hi]``.

    ``k = k_min + k_max``: the most negative and the most positive of the steps
    ``(bound - f_i) / v_i`` of the rotors outside their range (0 when none is).
    """
    k_min = k_max = 0.0
    for vi, fi, l, h in zip(v.tolist(), f.tolist(), lo.tolist(), hi.tolist()):
        if abs(vi) < _EPS:
            continue
        if fi < l:
            k = (l - fi) / vi
        elif fi > h:
            k = (h - fi) / vi
        else:
            continue
        k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


def _desaturate(f, v, lo, hi, *, reduce_only: bool = False):
    """``f`` moved along ``v`` by the desaturation gain, then by half of it again; ``reduce_only``: no positive steps."""
    for share in (1.0, 0.5):
        k = desaturation_gain(v, f, lo, hi)
        if k == 0.0 or (reduce_only and k > 0.0):  # nothing to move (a second pass would add 0 as well)
            return f
        f = f + share * k * v
    return f


def fault_aware_columns(rotors: RotorSet, known) -> tuple[np.ndarray, np.ndarray]:
    """The allocation's columns for rotors of known effectiveness ``known`` (nr,; 0: stopped).

    With ``W_e = W4 diag(known)`` (the ``[fz, mx, my, mz]`` rows of the produced wrench per motor
    newton) and ``W3``, ``m`` its ``[fz, mx, my]`` rows and its yaw row:

    * ``A3 = W3^T (W3 W3^T)^-1`` (nr, 3): the least-norm thrusts of ``[T, tau_x, tau_y]``, whatever
      yaw moment they make as a by-product (the 3 x 3 inverse by its adjugate; a singular ``W3 W3^T``,
      fewer than 3 independent rotors, is regularised by 1e-12 of its trace);
    * ``v = N m^T / (m N m^T)``, ``N = I - A3 W3``: per N m of yaw, in the null space of ``W3`` (no
      thrust, roll or pitch), zero when the working rotors have no yaw authority left.

    ``A3 c3 + v (tau_z - m A3 c3)`` is the least-norm solution of ``W_e f = c`` (the pseudo-inverse),
    and the desaturation can give the yaw up along ``v`` without touching thrust, roll or pitch.
    The stopped rotors' rows are 0.  Returns ``(A3, v)``.  The same arithmetic as the C's
    ``rotor_known_columns``.
    """
    W = rotors.wrench_matrix
    e = np.asarray(known, dtype=float)
    nr = e.size
    We = [[W[2 + r, i] * e[i] for i in range(nr)] for r in range(4)]
    G = [[sum(We[a][i] * We[b][i] for i in range(nr)) for b in range(3)] for a in range(3)]
    eps = 1e-12 * (G[0][0] + G[1][1] + G[2][2])
    for a in range(3):
        G[a][a] += eps
    adj = [[G[1][1] * G[2][2] - G[1][2] * G[2][1], G[0][2] * G[2][1] - G[0][1] * G[2][2], G[0][1] * G[1][2] - G[0][2] * G[1][1]],
           [G[1][2] * G[2][0] - G[1][0] * G[2][2], G[0][0] * G[2][2] - G[0][2] * G[2][0], G[0][2] * G[1][0] - G[0][0] * G[1][2]],
           [G[1][0] * G[2][1] - G[1][1] * G[2][0], G[0][1] * G[2][0] - G[0][0] * G[2][1], G[0][0] * G[1][1] - G[0][1] * G[1][0]]]
    det = G[0][0] * adj[0][0] + G[0][1] * adj[1][0] + G[0][2] * adj[2][0]
    A3 = np.zeros((nr, 3))
    for i in range(nr):
        for b in range(3):
            A3[i, b] = (We[0][i] * adj[0][b] + We[1][i] * adj[1][b] + We[2][i] * adj[2][b]) / det
    # n = N m^T = m^T - A3 (W3 m^T)
    Wm = [sum(We[a][i] * We[3][i] for i in range(nr)) for a in range(3)]
    n = np.array([We[3][i] - (A3[i, 0] * Wm[0] + A3[i, 1] * Wm[1] + A3[i, 2] * Wm[2]) for i in range(nr)])
    mn = sum(We[3][i] * n[i] for i in range(nr))
    yaw_eps = 1e-12 * sum(We[3][i] * We[3][i] for i in range(nr))
    v = n / mn if mn > yaw_eps else np.zeros(nr)
    return A3, v


def _is_whole(known) -> bool:
    return known is None or all(x == 1.0 for x in np.asarray(known, dtype=float).tolist())


def allocate(rotors: RotorSet, command, *, known=None) -> Allocation:
    """Rotor thrusts for the command ``[T, tau_x, tau_y, tau_z]`` (N, N m in B); see the module docstring.

    Parameters
    ----------
    rotors : RotorSet
    command : array_like, shape (4,)
    known : array_like, shape (nr,), optional
        The effectiveness of each rotor the controller is told (``[[fault]] known = true``; 0: stopped).
        ``None`` or all 1: the fixed allocation ``A``.  Otherwise the allocation re-solves for the
        working rotors (:func:`fault_aware_columns`): thrust, roll and pitch by their least-norm
        thrusts, then yaw in their null space, so the desaturation gives the yaw up first
        (docs/rotors.md).  The thrusts returned are motor commands (a rotor produces ``known`` times
        its motor's thrust); ``wrench`` is then ``W (known * thrust)``.

    Returns
    -------
    Allocation
    """
    c = np.asarray(command, dtype=float).reshape(4)
    lo, hi = rotors.thrust_min, rotors.thrust_max
    if _is_whole(known):
        A = rotors.allocation
        aT, ar, ap, ay = A[:, 0], A[:, 1], A[:, 2], A[:, 3]
        no_yaw = aT * c[0] + ar * c[1] + ap * c[2]
        yaw = ay * c[3]
        raw = A @ c
        e = None
    else:
        e = np.asarray(known, dtype=float)
        A3, ay = fault_aware_columns(rotors, e)
        aT, ar, ap = A3[:, 0], A3[:, 1], A3[:, 2]
        no_yaw = aT * c[0] + ar * c[1] + ap * c[2]
        m = rotors.wrench_matrix[5] * e
        yaw = ay * (c[3] - float(sum((m * no_yaw).tolist())))
        raw = no_yaw + yaw
    saturated = sum(1 << i for i, (x, l, h) in enumerate(zip(raw.tolist(), lo.tolist(), hi.tolist())) if x < l or x > h)
    f = _desaturate(no_yaw, aT, lo, hi, reduce_only=True)
    f = _desaturate(f, ar, lo, hi)
    f = _desaturate(f, ap, lo, hi)
    if e is None:
        f = f + yaw
    else:  # the yaw that the desaturated thrust, roll and pitch leave to correct
        f = f + ay * (c[3] - float(sum((m * f).tolist())))
    f = _desaturate(f, ay, lo, hi + YAW_HEADROOM * (hi - lo))
    f = _desaturate(f, aT, lo, hi, reduce_only=True)
    f = np.minimum(np.maximum(f, lo), hi)
    produced = f if e is None else e * f
    return Allocation(f, saturated, rotors.wrench_matrix @ produced)
