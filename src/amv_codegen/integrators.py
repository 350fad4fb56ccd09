"""Fixed-step integrators for ``(chi, dchi)`` with the control held over the step (zero-order hold).

Each integrator advances the second-order system ``d(chi)/dt = dchi``,
``d(dchi)/dt = accel(chi, dchi)`` by one step ``h``: ``step(accel, (chi, dchi),
h=h) -> (chi, dchi)``; ``accel`` closes over the
held commands (e.g. ``lambda chi, dchi: model.forward_dynamics(chi, dchi,
model.input_matrix(chi) @ c)``).

* ``rk4`` -- classical Runge-Kutta, 4th order (default); 4 ``accel`` calls.
* ``euler`` -- explicit Euler, 1st order: ``chi+ = chi + h dchi``, ``dchi+ = dchi + h a(chi, dchi)``.
* ``semi_implicit_euler`` -- symplectic Euler, 1st order: velocity first,
  ``dchi+ = dchi + h a(chi, dchi)``, then ``chi+ = chi + h dchi+``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["INTEGRATORS", "rk4_step", "euler_step", "semi_implicit_euler_step", "get_integrator", "integrate"]

Accel = Callable[[np.ndarray, np.ndarray], np.ndarray]


def rk4_step(accel: Accel, state, *, h: float, a0=None):
    """One classical RK4 step.

    Parameters
    ----------
    accel : callable
        ``accel(chi, dchi) -> ddchi``, each shape (nq,).
    state : tuple of numpy.ndarray
        ``(chi, dchi)``, each shape (nq,), at the start of the step.
    h : float
        Step, s.
    a0 : numpy.ndarray, shape (nq,), optional
        ``accel(chi, dchi)`` if the caller already has it (saves one call).

    Returns
    -------
    tuple of numpy.ndarray
        ``(chi, dchi)`` at the end of the step (new arrays).
    """
    chi, dchi = state
    a1 = accel(chi, dchi) if a0 is None else a0
    h2 = 0.5 * h
    c2, v2 = chi + h2 * dchi, dchi + h2 * a1
    a2 = accel(c2, v2)
    c3, v3 = chi + h2 * v2, dchi + h2 * a2
    a3 = accel(c3, v3)
    c4, v4 = chi + h * v3, dchi + h * a3
    a4 = accel(c4, v4)
    h6 = h / 6.0
    return chi + h6 * (dchi + 2.0 * (v2 + v3) + v4), dchi + h6 * (a1 + 2.0 * (a2 + a3) + a4)


def euler_step(accel: Accel, state, *, h: float, a0=None):
    """One explicit Euler step (see :func:`rk4_step` for the arguments)."""
    chi, dchi = state
    return chi + h * dchi, dchi + h * (accel(chi, dchi) if a0 is None else a0)


def semi_implicit_euler_step(accel: Accel, state, *, h: float, a0=None):
    """One semi-implicit (symplectic) Euler step: velocity first, then position with the new velocity."""
    chi, dchi = state
    v = dchi + h * (accel(chi, dchi) if a0 is None else a0)
    return chi + h * v, v


#: name -> step function
INTEGRATORS = {"rk4": rk4_step, "euler": euler_step, "semi_implicit_euler": semi_implicit_euler_step}


def get_integrator(name: str):
    """The step function called ``name``.

    Raises
    ------
    ValueError
        Unknown name (the message lists the allowed ones).
    """
    try:
        return INTEGRATORS[name]
    except KeyError:
        raise ValueError(f"unknown integrator {name!r} (allowed: {', '.join(INTEGRATORS)})") from None


def integrate(accel: Accel, state0, *, h: float, steps: int, method: str = "rk4"):
    """Integrate ``steps`` fixed steps (no control; for tests and open-loop use).

    Parameters
    ----------
    accel : callable
        ``accel(chi, dchi) -> ddchi``.
    state0 : tuple of array_like
        ``(chi0, dchi0)``, each shape (nq,).
    h : float
        Step, s.
    steps : int
    method : str
        Key of :data:`INTEGRATORS`.

    Returns
    -------
    tuple of numpy.ndarray
        Final ``(chi, dchi)``.
    """
    step = get_integrator(method)
    state = (np.array(state0[0], dtype=float), np.array(state0[1], dtype=float))
    for _ in range(int(steps)):
        state = step(accel, state, h=h)
    return state
