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

__all__ = ["Allocation", "allocate", "desaturation_gain"]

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


def allocate(rotors: RotorSet, command) -> Allocation:
    """Rotor thrusts for the command ``[T, tau_x, tau_y, tau_z]`` (N, N m in B); see the module docstring.

    Parameters
    ----------
    rotors : RotorSet
    command : array_like, shape (4,)

    Returns
    -------
    Allocation
    """
    c = np.asarray(command, dtype=float).reshape(4)
    A, lo, hi = rotors.allocation, rotors.thrust_min, rotors.thrust_max
    raw = A @ c
    saturated = sum(1 << i for i, (x, l, h) in enumerate(zip(raw.tolist(), lo.tolist(), hi.tolist())) if x < l or x > h)
    aT, ar, ap, ay = A[:, 0], A[:, 1], A[:, 2], A[:, 3]
    f = aT * c[0] + ar * c[1] + ap * c[2]
    f = _desaturate(f, aT, lo, hi, reduce_only=True)
    f = _desaturate(f, ar, lo, hi)
    f = _desaturate(f, ap, lo, hi)
    f = f + ay * c[3]
    f = _desaturate(f, ay, lo, hi + YAW_HEADROOM * (hi - lo))
    f = _desaturate(f, aT, lo, hi, reduce_only=True)
    f = np.minimum(np.maximum(f, lo), hi)
    return Allocation(f, saturated, rotors.wrench_matrix @ f)
