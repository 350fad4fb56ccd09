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

The free-flyer plant (``[base] coordinates = "freeflyer"``) integrates ``(q, v)`` on SE(3) x R^n with
each integrator's Lie-group form (``Integrator.lie_step``): RKMK4 for ``rk4``, ``q exp(h v)`` for the
two Euler methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Integrator", "REGISTRY", "INTEGRATORS", "NAMES", "rk4_step", "euler_step", "semi_implicit_euler_step", "rkmk4_step", "lie_euler_step",
           "lie_semi_implicit_euler_step", "get_integrator", "integrate"]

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


def rkmk4_step(accel: Accel, state, *, h: float, group, a0=None):
    """One Runge-Kutta-Munthe-Kaas step of 4th order (RKMK4) on a Lie group: the free-flyer plant's RK4.

    ``dq/dt = q xi(v)`` (body trivialisation, ``xi = v``), ``dv/dt = accel(q, v)``.  The classical RK4
    tableau is applied to ``theta`` in the tangent space, ``q = q0 exp(theta)``, with
    ``d theta/dt = dexp^-1_{-theta}(v)`` truncated to 4th order (``group.dexpinv``), and to ``v`` as is;
    ``q1 = q0 exp(theta_1)`` (Munthe-Kaas 1999; Iserles et al., Acta Numerica 2000, sec. 5).  On a
    vector space (brackets zero) it is :func:`rk4_step`.

    Parameters
    ----------
    accel : callable
        ``accel(q, v) -> dv``, shapes (nq,), (nv,) -> (nv,).
    state : tuple of numpy.ndarray
        ``(q, v)`` at the start of the step.
    h : float
        Step, s.
    group : object
        ``group.exp(q, theta) -> q exp(theta)`` and ``group.dexpinv(theta, xi)``
        (:data:`amv_codegen.laws.rotations.FREEFLYER_GROUP`).
    a0 : numpy.ndarray, shape (nv,), optional
        ``accel(q, v)`` if the caller already has it.

    Returns
    -------
    tuple of numpy.ndarray
        ``(q, v)`` at the end of the step (new arrays).
    """
    q, v = state
    a1 = accel(q, v) if a0 is None else a0
    h2 = 0.5 * h
    k1 = v  # dexp^-1_0(v) = v
    t2, v2 = h2 * k1, v + h2 * a1
    a2 = accel(group.exp(q, t2), v2)
    k2 = group.dexpinv(t2, v2)
    t3, v3 = h2 * k2, v + h2 * a2
    a3 = accel(group.exp(q, t3), v3)
    k3 = group.dexpinv(t3, v3)
    t4, v4 = h * k3, v + h * a3
    a4 = accel(group.exp(q, t4), v4)
    k4 = group.dexpinv(t4, v4)
    h6 = h / 6.0
    return group.exp(q, h6 * (k1 + 2.0 * (k2 + k3) + k4)), v + h6 * (a1 + 2.0 * (a2 + a3) + a4)


def lie_euler_step(accel: Accel, state, *, h: float, group, a0=None):
    """One explicit Euler step on the group: ``q+ = q exp(h v)``, ``v+ = v + h a(q, v)`` (see :func:`rkmk4_step`)."""
    q, v = state
    return group.exp(q, h * v), v + h * (accel(q, v) if a0 is None else a0)


def lie_semi_implicit_euler_step(accel: Accel, state, *, h: float, group, a0=None):
    """One semi-implicit Euler step on the group: ``v+ = v + h a(q, v)``, then ``q+ = q exp(h v+)``."""
    q, v = state
    v = v + h * (accel(q, v) if a0 is None else a0)
    return group.exp(q, h * v), v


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
    lie_step : callable or None
        The same method on a Lie group (the free-flyer plant, SE(3) x R^n):
        ``lie_step(accel, (q, v), h=h, group=group, a0=None) -> (q, v)``; None: the integrator
        flies only the ZYX plant.
    lie_formula : str
        One line of the Lie-group form.
    lie_c_body : str
        Its C body inside ``ff_step()`` of ``plants/freeflyer.c.j2`` (a Jinja2 snippet: ``q`` (7 + nx),
        ``v`` (6 + nx), ``a1``, ``Rq`` (R of q, row-major), ``h``, ``i``, ``nx``, ``acc(p, ctx, q, v, a)``,
        ``ff_exp``, ``ff_dexpinv`` and ``M``/``p`` are in scope).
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
    lie_step: Callable | None = None
    lie_formula: str = ""
    lie_c_body: str = ""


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

# The Lie-group forms in C (the free-flyer base, derive/templates/plants/freeflyer.c.j2's ff_step): q (7 + nx),
# v (6 + nx), a1 (the acceleration at the start), h, i, nx, acc(p, ctx, q, v, a) and the group's
# ff_exp(q, Rq, theta, nx, out) (Rq: R of q, computed once per step) / ff_dexpinv(theta, xi, nx, out) are in scope.
_RKMK4_C = """\
        double t[{{ M }}FF_NV_MAX], qs[{{ M }}FF_NV_MAX + 1], vs[{{ M }}FF_NV_MAX], a2[{{ M }}FF_NV_MAX];
        double a3[{{ M }}FF_NV_MAX], a4[{{ M }}FF_NV_MAX], k2[{{ M }}FF_NV_MAX], k3[{{ M }}FF_NV_MAX], k4[{{ M }}FF_NV_MAX];
        const double h2 = 0.5 * h, h6 = h / 6.0;
        const int nv = 6 + nx;
        for (i = 0; i < nv; ++i) {
            t[i] = h2 * v[i];
            vs[i] = v[i] + h2 * a1[i];
        }
        {{ p }}ff_exp(q, Rq, t, nx, qs);
        if (acc(p, ctx, qs, vs, a2)) return -1;
        {{ p }}ff_dexpinv(t, vs, nx, k2);
        for (i = 0; i < nv; ++i) {
            t[i] = h2 * k2[i];
            vs[i] = v[i] + h2 * a2[i];
        }
        {{ p }}ff_exp(q, Rq, t, nx, qs);
        if (acc(p, ctx, qs, vs, a3)) return -1;
        {{ p }}ff_dexpinv(t, vs, nx, k3);
        for (i = 0; i < nv; ++i) {
            t[i] = h * k3[i];
            vs[i] = v[i] + h * a3[i];
        }
        {{ p }}ff_exp(q, Rq, t, nx, qs);
        if (acc(p, ctx, qs, vs, a4)) return -1;
        {{ p }}ff_dexpinv(t, vs, nx, k4);
        for (i = 0; i < nv; ++i) t[i] = h6 * (v[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
        {{ p }}ff_exp(q, Rq, t, nx, qs);
        for (i = 0; i < nv + 1; ++i) q[i] = qs[i];
        for (i = 0; i < nv; ++i) v[i] = v[i] + h6 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]);
"""

_LIE_EULER_C = """\
        double t[{{ M }}FF_NV_MAX], qs[{{ M }}FF_NV_MAX + 1];
        for (i = 0; i < 6 + nx; ++i) t[i] = h * v[i];
        {{ p }}ff_exp(q, Rq, t, nx, qs);
        for (i = 0; i < 7 + nx; ++i) q[i] = qs[i];
        for (i = 0; i < 6 + nx; ++i) v[i] = v[i] + h * a1[i];
"""

_LIE_SEMI_IMPLICIT_EULER_C = """\
        double t[{{ M }}FF_NV_MAX], qs[{{ M }}FF_NV_MAX + 1];
        for (i = 0; i < 6 + nx; ++i) {
            v[i] = v[i] + h * a1[i];
            t[i] = h * v[i];
        }
        {{ p }}ff_exp(q, Rq, t, nx, qs);
        for (i = 0; i < 7 + nx; ++i) q[i] = qs[i];
"""

#: The integrators, in code order: the one registry (validation, CLI choices, the C rollout, stability).
REGISTRY = (
    Integrator("rk4", 0, 4, rk4_step, "classical Runge-Kutta, 4 stages", _RK4_C, rkmk4_step,
               "Runge-Kutta-Munthe-Kaas: RK4 in the tangent space, dexp^-1 to 4th order", _RKMK4_C),
    Integrator("euler", 1, 1, euler_step, "chi+ = chi + h dchi, dchi+ = dchi + h a(chi, dchi)", _EULER_C,
               lie_euler_step, "q+ = q exp(h v), v+ = v + h a(q, v)", _LIE_EULER_C),
    Integrator("semi_implicit_euler", 2, 1, semi_implicit_euler_step,
               "dchi+ = dchi + h a(chi, dchi), chi+ = chi + h dchi+", _SEMI_IMPLICIT_EULER_C,
               lie_semi_implicit_euler_step, "v+ = v + h a(q, v), q+ = q exp(h v+)", _LIE_SEMI_IMPLICIT_EULER_C),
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
