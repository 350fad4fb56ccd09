"""The scalar operations of the laws, for numbers and for CasADi symbols.

The control laws of this package are written once, over scalars: the
Python reference controller evaluates them on floats (``math``, exactly as
before), and :mod:`amv_codegen.analysis.stability` evaluates the same
functions on CasADi ``SX`` symbols to linearise the closed loop.  Only
these few operations differ between the two: each dispatches on its
argument's type.
"""

from __future__ import annotations

import math
from numbers import Real

__all__ = ["is_number", "cos", "sin", "wrap_to_pi", "saturate", "length"]


def is_number(x) -> bool:
    """True for a real number (float, int, numpy scalar); False for a CasADi symbol or expression."""
    return type(x) is float or isinstance(x, Real)


def cos(x):
    """``cos x``: ``math.cos`` for a number, ``casadi.cos`` for a symbol."""
    if is_number(x):
        return math.cos(x)
    import casadi

    return casadi.cos(x)


def sin(x):
    """``sin x``: ``math.sin`` for a number, ``casadi.sin`` for a symbol."""
    if is_number(x):
        return math.sin(x)
    import casadi

    return casadi.sin(x)


def wrap_to_pi(a):
    """An angle (rad) wrapped to (-pi, pi], the controller's form.

    For a number: ``fmod(a + pi, 2 pi) - pi`` with -pi mapped to pi, the
    operation the generated C performs (``amv_<model>_wrap_angle``), so the
    Python and C controllers agree bit for bit.  For a symbol:
    ``atan2(sin a, cos a)``, the same function on (-pi, pi) and differentiable
    (what a linearisation needs).  The log's angle errors use
    :func:`amv_codegen.laws.rotations.wrap_angle`, which also returns angles
    already inside (-pi, pi) exactly.
    """
    if is_number(a):
        w = math.fmod(a + math.pi, 2.0 * math.pi)
        if w < 0.0:
            w += 2.0 * math.pi
        w -= math.pi
        return math.pi if w == -math.pi else w
    import casadi

    return casadi.atan2(casadi.sin(a), casadi.cos(a))


def saturate(x: float, lo: float, hi: float) -> float:
    """``x`` limited to ``[lo, hi]`` (``lo <= hi``); a NaN ``x`` stays NaN (as the C's ``amv_<model>_saturate``)."""
    return min(max(x, lo), hi)


def length(v) -> int:
    """Number of entries of a sequence, numpy array or CasADi column."""
    return int(v.numel()) if hasattr(v, "numel") else len(v)
