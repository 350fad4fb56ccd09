"""Hover feasibility of a rotor vehicle after rotor failures: the thrust margin of a linear programme.

At hover, level and at rest, the rotors must supply the wrench that holds the whole vehicle (base,
arm at its configuration, payload) against gravity, about B's origin and in B's axes:

``w_hover = [m g e_z; p_CoM x (m g e_z)]``                                              (6,)

with ``m`` the total mass and ``p_CoM`` the vehicle's centre of mass in B (the base's and every
link's, from the ``link_points`` kernel at the joint angles ``q``).  Leaving the moment out (the
hover wrench ``[m g, 0, 0, 0]``) is wrong whenever the CoM is off B: on Borinot it is 5.85 / -3.07 mm
off, and that moment decides which single failures a controller can survive.

The margin of the rotors ``f`` (N) with effectiveness ``e`` (0: stopped) is the linear programme

``max s  s.t.  W_r (e * f) = w_r,  e_i f_min,i + s <= e_i f_i <= e_i f_max,i - s  (e_i > 0),  f_i = 0 (e_i = 0)``

over ``(f, s)``, ``W`` the rotor wrench matrix (:func:`amv_codegen.spec.model.rotor_wrench_matrix`) and
``r`` its rows that are not zero (a coplanar vehicle has no x_B, y_B force rows).  ``s`` (N) is how
far every working rotor's produced thrust stays from its limits: ``s > 0`` hovers with room to
control, ``s < 0`` says how much the limits would have to widen (infeasible), ``-inf`` that the
working rotors cannot produce the wrench's direction at all.  Solved twice: with the yaw moment row
(the vehicle holds its heading) and without it (yaw given up: it spins, but hovers).

The programme is solved by HiGHS through CasADi's conic interface (a plugin shipped in the casadi
wheel); the runtime does not need SciPy (the tests cross-check it against ``scipy.optimize.linprog``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["Margin", "FailureCase", "vehicle_com", "hover_wrench", "hover_margin", "failure_table",
           "format_table"]

#: Bound on |s| (N) inside the programme (s is otherwise free; a larger |s| is never a vertex of interest).
_S_BOUND = 1e6


@dataclass(frozen=True)
class Margin:
    """The thrust margin of one programme.

    Attributes
    ----------
    s : float
        N; > 0 feasible with room, < 0 infeasible by that much, ``-inf`` the rows cannot be met.
    thrusts : numpy.ndarray or None
        (nr,) N: the produced thrusts ``e * f`` at the optimum (None when ``s = -inf``).
    """

    s: float
    thrusts: np.ndarray | None

    @property
    def feasible(self) -> bool:
        return self.s > 0.0


@dataclass(frozen=True)
class FailureCase:
    """Rotors lost (1-based) and the margins with and without the yaw moment row."""

    lost: tuple
    with_yaw: Margin
    without_yaw: Margin

    @property
    def verdict(self) -> str:
        """``"holds"`` (yaw kept), ``"spins"`` (hover only with yaw given up) or ``"lost"``."""
        if self.with_yaw.feasible:
            return "holds"
        return "spins" if self.without_yaw.feasible else "lost"


def vehicle_com(model, q=None) -> np.ndarray:
    """The whole vehicle's centre of mass in B (3,), m, at joint coordinates ``q`` (n,; default zeros).

    The base's CoM (``[base] com``) and each link's (the ``link_points`` kernel, in B) weighted by the
    model file's masses (baked inertial parameters; a payload is not included: :func:`hover_wrench`
    reads the gravity kernel, which includes it).
    """
    spec = model.spec
    n = int(model.n_joints)
    q = np.zeros(n) if q is None else np.asarray(q, dtype=float).reshape(n)
    total = float(spec.base.mass) * np.asarray(spec.base.com, dtype=float)
    mass = float(spec.base.mass)
    if n:
        c, _ = model.link_points(np.concatenate((np.zeros(6), q)))
        c = np.asarray(c, dtype=float).reshape(3, n)
        for i, link in enumerate(spec.links):
            total = total + float(link.mass) * c[:, i]
            mass += float(link.mass)
    return total / mass


def hover_wrench(model, q=None) -> np.ndarray:
    """``[m g e_z; p_CoM x (m g e_z)]`` (6,): the body wrench about B's origin the rotors supply at a level hover.

    Read from the model's gravity kernel ``g(chi)`` (eq. (8)'s gravity term, ``dV/dchi``) at
    ``chi = [0, q]``: its position rows are the weight ``m g e_z`` and its angle rows are
    ``T^T (p_CoM x m g e_z)`` with ``T`` the ZYX rate map, which at zero attitude sends
    ``[dpsi, dtheta, dphi]`` to ``omega = [dphi, dtheta, dpsi]``; so the moment is ``[g_phi, g_theta, g_psi]``.
    The payload and a parametric model's inertial parameters are included; :func:`vehicle_com`
    gives the same moment from the model file's masses (tests/test_feasibility.py).
    """
    n = int(model.n_joints)
    q = np.zeros(n) if q is None else np.asarray(q, dtype=float).reshape(n)
    g = np.asarray(model.gravity(np.concatenate((np.zeros(6), q))), dtype=float).reshape(-1)
    return np.array([g[0], g[1], g[2], g[5], g[4], g[3]])


def _solve_lp(c, A, lba, uba, lbx, ubx):
    """``min c^T x`` s.t. ``lba <= A x <= uba``, ``lbx <= x <= ubx``: ``x`` or None (infeasible), HiGHS via CasADi."""
    import casadi as ca

    A = ca.DM(np.asarray(A, dtype=float))
    solver = ca.conic("feasibility_lp", "highs", {"a": A.sparsity()},
                      {"error_on_fail": False, "highs": {"output_flag": False}})
    sol = solver(g=ca.DM(c), a=A, lba=ca.DM(lba), uba=ca.DM(uba), lbx=ca.DM(lbx), ubx=ca.DM(ubx))
    if not solver.stats().get("success", False):
        return None
    return np.asarray(sol["x"], dtype=float).reshape(-1)


def hover_margin(W, wrench, *, thrust_min, thrust_max, effectiveness=None, yaw: bool = True) -> Margin:
    """The thrust margin ``s`` (N) of rotors with wrench matrix ``W`` (6, nr) producing ``wrench`` (6,).

    Parameters
    ----------
    W : array_like, (6, nr)
        Body wrench per newton of each rotor (rows fx, fy, fz, mx, my, mz).
    wrench : array_like, (6,)
        The wrench to produce (:func:`hover_wrench`).
    thrust_min, thrust_max : array_like, (nr,)
        N, each motor's thrust limits.
    effectiveness : array_like, (nr,), optional
        The share of its thrust each rotor produces (0: stopped); default all 1.
    yaw : bool
        Keep the yaw moment row (False: yaw given up).

    Returns
    -------
    Margin
    """
    W = np.asarray(W, dtype=float)
    w = np.asarray(wrench, dtype=float).reshape(6)
    nr = W.shape[1]
    e = np.ones(nr) if effectiveness is None else np.asarray(effectiveness, dtype=float).reshape(nr)
    lo, hi = e * np.asarray(thrust_min, dtype=float), e * np.asarray(thrust_max, dtype=float)
    rows = [r for r in range(6) if (yaw or r != 5) and (np.any(W[r] != 0.0) or w[r] != 0.0)]
    work = np.flatnonzero(e > 0.0)
    # variables x = [u (nr): the produced thrusts e f; s]
    A_eq = np.hstack((W[rows], np.zeros((len(rows), 1))))
    A_lo = np.zeros((work.size, nr + 1))
    A_hi = np.zeros((work.size, nr + 1))
    for k, i in enumerate(work):
        A_lo[k, i], A_lo[k, nr] = 1.0, -1.0  # u_i - s >= lo_i
        A_hi[k, i], A_hi[k, nr] = 1.0, 1.0  # u_i + s <= hi_i
    A = np.vstack((A_eq, A_lo, A_hi))
    lba = np.concatenate((w[rows], lo[work], np.full(work.size, -np.inf)))
    uba = np.concatenate((w[rows], np.full(work.size, np.inf), hi[work]))
    free = np.where(e > 0.0, np.inf, 0.0)
    lbx = np.concatenate((-free, [-_S_BOUND]))
    ubx = np.concatenate((free, [_S_BOUND]))
    cost = np.zeros(nr + 1)
    cost[nr] = -1.0
    x = _solve_lp(cost, A, lba, uba, lbx, ubx)
    if x is None:
        return Margin(-math.inf, None)
    return Margin(float(x[nr]), x[:nr].copy())


def failure_table(model, q=None, *, max_failures: int = 2) -> list[FailureCase]:
    """Every set of up to ``max_failures`` stopped rotors and its hover margins (with and without yaw).

    Parameters
    ----------
    model : amv_codegen.runtime.model.Model
        A model with ``[[rotor]]`` tables.
    q : array_like, optional
        (n,) joint coordinates of the arm (rad or m); default zeros.
    max_failures : int
        1: single failures; 2: single and double.

    Raises
    ------
    ValueError
        The model has no rotors.
    """
    rotors = model.rotors
    if rotors is None or not model.rotor_count:
        raise ValueError(f"model {model.name!r} has no [[rotor]] tables: no rotor failure to analyse")
    W = model.rotor_wrench_matrix()
    w = hover_wrench(model, q)
    nr = W.shape[1]
    out = []
    for k in range(0, max_failures + 1):
        for lost in itertools.combinations(range(nr), k):
            e = np.ones(nr)
            e[list(lost)] = 0.0
            limits = {"thrust_min": rotors.thrust_min, "thrust_max": rotors.thrust_max, "effectiveness": e}
            out.append(FailureCase(tuple(i + 1 for i in lost), hover_margin(W, w, yaw=True, **limits),
                                   hover_margin(W, w, yaw=False, **limits)))
    return out


def _fmt(s: float) -> str:
    return "infeasible (rank)" if s == -math.inf else f"{s:+.4f}"


def format_table(cases: Sequence[FailureCase], *, model_name: str = "", com=None, wrench=None) -> str:
    """The failure table as Markdown."""
    lines = []
    if model_name:
        lines.append(f"# Hover feasibility after rotor failures: {model_name}\n")
    if com is not None:
        lines.append(f"Centre of mass in B: [{', '.join(f'{1e3 * c:.3f}' for c in com)}] mm")
    if wrench is not None:
        lines.append(f"Hover wrench [fx, fy, fz, mx, my, mz] (N, N m): [{', '.join(f'{x:.5g}' for x in wrench)}]")
    lines.append("")
    lines.append("Margin s (N): every working rotor's thrust stays s from its limits (s < 0: infeasible).")
    lines.append("")
    lines.append("| rotors lost | margin with yaw (N) | margin, yaw given up (N) | verdict |")
    lines.append("|---|---|---|---|")
    for c in cases:
        lost = ", ".join(str(i) for i in c.lost) or "none"
        lines.append(f"| {lost} | {_fmt(c.with_yaw.s)} | {_fmt(c.without_yaw.s)} | {c.verdict} |")
    return "\n".join(lines) + "\n"
