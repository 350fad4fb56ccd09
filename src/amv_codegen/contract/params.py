"""The one mapping from gains, limits and options to the generated C controller's parameters.

:func:`params_values` gives the values by field name of
:data:`amv_codegen.contract.layouts.PARAMS_FIELDS`; the runtime packs them for
a run (:func:`amv_codegen.runtime.loop.pack_params`) and the generator writes
them as ``amv_<model>_params_default`` (``derive/closed_loop.py``).
"""

from __future__ import annotations

import numpy as np

from amv_codegen.contract.actuators import IdealWrench
from amv_codegen.spec.config import GAIN_LAYOUT, ControllerOptions, Gains, Limits
from amv_codegen.spec.limits import TASK_COORDINATES

__all__ = ["params_values"]


def params_values(n: int, gains: Gains | None = None, *, dt: float, limits: Limits | None = None,
                  options: ControllerOptions | None = None, m_total: float, gravity: float, payload,
                  inertial=(), actuator=None) -> dict:
    """The controller parameters by field name of :data:`amv_codegen.contract.layouts.PARAMS_FIELDS`.

    The one mapping from gains, limits and options to the C controller's
    parameters: :func:`pack_params` packs it for a run, ``derive/closed_loop.py``
    writes it as ``amv_<model>_params_default``.

    Parameters
    ----------
    n : int
        Arm joints.
    m_total : float
        kg, for the z loop's gravity feed-forward (eq. 14).
    gravity : float
        m/s^2.
    payload : array_like, shape (4,)
        ``[m, cx, cy, cz]`` (kg, m, end-effector frame).
    inertial : array_like
        Inertial parameters of a ``--parametric-inertia`` model, else empty.
    actuator : Actuator, optional
        Maps ``[limits]`` to the command bounds (default: the ideal wrench).
    """
    gains = gains if gains is not None else Gains()
    lim = limits if limits is not None else Limits()
    o = options if options is not None else ControllerOptions()
    inertial = np.asarray(inertial, dtype=float)
    lo, hi = (actuator if actuator is not None else IdealWrench()).command_bounds(lim, n)
    q_bounds = lim.joint_position_bounds(n)
    has_q = q_bounds is not None
    q_lo, q_hi = q_bounds if has_q else (np.full(n, -np.inf), np.full(n, np.inf))
    values = {
        "dt": dt,
        **{e.c_field: e.value(gains, n) for e in GAIN_LAYOUT},
        "gravity_compensation": float(bool(o.gravity_compensation)),
        "dls_threshold": o.dls_threshold,
        "dls_damping": o.dls_damping,
        "reference_rates": float(bool(o.reference_rates)),
        "task": np.array([float(c in o.task) for c in TASK_COORDINATES]),
        "has_limits": float(lim.any),
        "cmd_lo": lo,
        "cmd_hi": hi,
        "tilt": np.inf if lim.tilt is None else lim.tilt,
        "has_q_limits": float(has_q),
        "q_lo": q_lo,
        "q_hi": q_hi,
        "m_total": float(m_total),
        "gravity": float(gravity),
        "payload": np.asarray(payload, dtype=float),
        "inertial": inertial,
    }
    return values
