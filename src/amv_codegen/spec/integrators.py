"""The integrator registry: fixed-step integrators for ``(chi, dchi)`` with the control held over the step (zero-order hold).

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

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Integrator", "REGISTRY", "INTEGRATORS", "NAMES", "rk4_step", "euler_step", "semi_implicit_euler_step", "get_integrator", "integrate"]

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


@dataclass(frozen=True)
class Integrator:
    """One fixed-step integrator: the single record every layer reads.

    Attributes
    ----------
    name : str
        What a scenario, ``--integrator`` and ``run(integrator=...)`` say.
    code : int
        ``rollout_config.integrator`` of the generated C (``AMV_<MODEL>_<NAME>``).
    order : int
        Order of accuracy.
    step : callable
        The Python step ``step(accel, (chi, dchi), h=h, a0=None) -> (chi, dchi)``;
        generic over the array type (numpy in the Python loop, CasADi in
        :mod:`amv_codegen.analysis.stability`'s sampled map).
    formula : str
        One line for the generated header and ``--help``.
    c_body : str
        The C body of one step inside ``integrate()`` of ``rollout.c.j2``
        (a Jinja2 snippet: ``chi``, ``dchi``, ``a1`` (the acceleration at the
        start), ``h``, ``i``, ``e`` (the period's conditions, for ``stage_fd``: a
        stage's accelerations are ``{{ p }}stage_fd(p, e, chi, sc, dchi, c, a)``)
        and the template's ``M``/``p`` are in scope).
    """

    name: str
    code: int
    order: int
    step: Callable
    formula: str
    c_body: str


_RK4_C = """\
        double c2[{{ M }}NQ], v2[{{ M }}NQ], a2[{{ M }}NQ], c3[{{ M }}NQ], v3[{{ M }}NQ], a3[{{ M }}NQ];
        double c4[{{ M }}NQ], v4[{{ M }}NQ], a4[{{ M }}NQ], scs[{{ M }}NSC];
        const double h2 = 0.5 * h, h6 = h / 6.0;
        for (i = 0; i < {{ M }}NQ; ++i) {
            c2[i] = chi[i] + h2 * dchi[i];
            v2[i] = dchi[i] + h2 * a1[i];
        }
        {{ p }}stage_sc(chi, sc, c2, scs);
        if ({{ p }}stage_fd(p, e, c2, scs, v2, c, a2)) return -1;
        for (i = 0; i < {{ M }}NQ; ++i) {
            c3[i] = chi[i] + h2 * v2[i];
            v3[i] = dchi[i] + h2 * a2[i];
        }
        {{ p }}stage_sc(chi, sc, c3, scs);
        if ({{ p }}stage_fd(p, e, c3, scs, v3, c, a3)) return -1;
        for (i = 0; i < {{ M }}NQ; ++i) {
            c4[i] = chi[i] + h * v3[i];
            v4[i] = dchi[i] + h * a3[i];
        }
        {{ p }}stage_sc(chi, sc, c4, scs);
        if ({{ p }}stage_fd(p, e, c4, scs, v4, c, a4)) return -1;
        for (i = 0; i < {{ M }}NQ; ++i) {
            chi[i] = chi[i] + h6 * (dchi[i] + 2.0 * (v2[i] + v3[i]) + v4[i]);
            dchi[i] = dchi[i] + h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]);
        }
"""

_EULER_C = """\
        for (i = 0; i < {{ M }}NQ; ++i) {
            chi[i] = chi[i] + h * dchi[i];
            dchi[i] = dchi[i] + h * a1[i];
        }
"""

_SEMI_IMPLICIT_EULER_C = """\
        for (i = 0; i < {{ M }}NQ; ++i) {
            dchi[i] = dchi[i] + h * a1[i];
            chi[i] = chi[i] + h * dchi[i];
        }
"""

#: The integrators, in code order: the one registry (validation, CLI choices, the C rollout, stability).
REGISTRY = (
    Integrator("rk4", 0, 4, rk4_step, "classical Runge-Kutta, 4 stages", _RK4_C),
    Integrator("euler", 1, 1, euler_step, "chi+ = chi + h dchi, dchi+ = dchi + h a(chi, dchi)", _EULER_C),
    Integrator("semi_implicit_euler", 2, 1, semi_implicit_euler_step,
               "dchi+ = dchi + h a(chi, dchi), chi+ = chi + h dchi+", _SEMI_IMPLICIT_EULER_C),
)

#: name -> :class:`Integrator`
INTEGRATORS = {i.name: i for i in REGISTRY}

#: The names, in code order (``--integrator`` choices, ``Scenario.integrator``).
NAMES = tuple(INTEGRATORS)


def get_integrator(name: str) -> Integrator:
    """The :class:`Integrator` called ``name``.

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
    step = get_integrator(method).step
    state = (np.array(state0[0], dtype=float), np.array(state0[1], dtype=float))
    for _ in range(int(steps)):
        state = step(accel, state, h=h)
    return state
