"""The simulated task (``[scenario]``): duration, step, integrator, initial state, end-effector target.
Defaults are the paper's task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from amv_codegen.spec import integrators
from amv_codegen.spec.validate import ConfigError, check, dataclass_values, section_from_dict

__all__ = ["Scenario", "scenario_from_dict", "check_pose_target", "MAX_POSITION"]


@dataclass(frozen=True)
class Scenario:
    """The simulated task; defaults are the paper's (SIMULATION section).

    Attributes
    ----------
    duration : float
        Simulated time, s (> 0).
    dt : float
        Integration step, s (> 0).  The control period is ``control_every * dt``.
    base_position0 : tuple of 3 floats
        Initial ``p_b``, m, world frame.
    ee_position_desired : tuple of 3 floats
        ``p_e,d``, m, world frame (constant target).
    ee_euler_desired : tuple of 3 floats
        ``phi_e,d`` = ZYX angles ``[yaw, pitch, roll]``, rad.
    base_euler0 : tuple of 3 floats
        Initial ``phi_b = [psi, theta, phi]``, rad; default zeros.
    q0 : tuple of floats or None
        Initial joint coordinates (n,), rad or m; ``None`` = zeros.
    dchi0 : tuple of floats or None
        Initial ``d(chi)/dt`` (6 + n,); ``None`` = zeros (hover).
    integrator : str
        A name of :data:`amv_codegen.spec.integrators.NAMES`; default ``"rk4"``.
    control_every : int
        Integration steps per control period (>= 1); default 1.
    name : str
        Label of the scenario (run-directory names); default ``"paper"``.
    """

    duration: float = 120.0
    dt: float = 0.001
    base_position0: tuple[float, float, float] = (0.0, 0.0, 2.0)
    ee_position_desired: tuple[float, float, float] = (0.77587, 0.5, 1.3816)
    ee_euler_desired: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_euler0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q0: tuple[float, ...] | None = None
    dchi0: tuple[float, ...] | None = None
    integrator: str = "rk4"
    control_every: int = 1
    name: str = "paper"

    def __post_init__(self):
        _validate_scenario(self, None)

    @property
    def control_period(self) -> float:
        """``control_every * dt``, s."""
        return self.control_every * self.dt

    @property
    def n_periods(self) -> int:
        """Rows of a run: the control periods ``k = 0 .. K``, ``K = floor(duration / control_period)``."""
        return int(math.floor(self.duration / self.control_period + 1e-9)) + 1

    def as_dict(self) -> dict:
        """Plain-dict form (``[scenario]`` layout)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclass_values(self).items()}


#: Positions of a scenario (initial base position, EE target) are within this many metres of the
#: world origin (the simulator's divergence bound on |chi_i| is 1e3 too).
MAX_POSITION = 1.0e3


def check_pose_target(src, name: str, position, euler) -> None:
    """A reachable EE target: ``|p| <= MAX_POSITION`` m, the ZYX pitch strictly inside (-pi/2, pi/2).

    ZYX angles cover every attitude with the pitch in [-pi/2, pi/2]; a pitch outside it names
    an attitude the error of eq. (10) can never reach (it is measured in that range).  Yaw and
    roll may be any angle within ``MAX_POSITION`` rad: the controller refuses a target entry beyond
    that bound (``contract.constants``), so the specification refuses it first.
    """
    if any(abs(x) > MAX_POSITION for x in position):
        raise ConfigError(src, f"{name}", list(position), f"outside the physical range: |x|, |y|, |z| <= {MAX_POSITION:g} m")
    if not abs(euler[1]) < math.pi / 2 or any(abs(a) > MAX_POSITION for a in euler):
        raise ConfigError(src, f"{name}", list(euler),
                          f"the ZYX pitch must be in (-pi/2, pi/2) rad, yaw and roll within +-{MAX_POSITION:g} rad")


def _validate_scenario(s: Scenario, src) -> None:
    def put(k, v):
        object.__setattr__(s, k, v)

    put("duration", check.number(src, "scenario.duration", s.duration, positive=True))
    put("dt", check.number(src, "scenario.dt", s.dt, positive=True))
    for k in ("base_position0", "ee_position_desired", "ee_euler_desired", "base_euler0"):
        put(k, check.vector(src, f"scenario.{k}", getattr(s, k), 3))
    for k in ("q0", "dchi0"):
        if getattr(s, k) is not None:
            put(k, check.vector_any(src, f"scenario.{k}", getattr(s, k)))
    check_pose_target(src, "scenario.ee_position_desired", s.ee_position_desired, (0.0, 0.0, 0.0))
    check_pose_target(src, "scenario.ee_euler_desired", (0.0, 0.0, 0.0), s.ee_euler_desired)
    check_pose_target(src, "scenario.base_position0", s.base_position0, (0.0, 0.0, 0.0))
    if not isinstance(s.integrator, str) or s.integrator not in integrators.INTEGRATORS:
        raise ConfigError(src, "scenario.integrator", s.integrator, f"unknown integrator (allowed: {', '.join(integrators.NAMES)})")
    ce = s.control_every
    if isinstance(ce, float) and ce.is_integer():
        ce = int(ce)
    if not isinstance(ce, int) or isinstance(ce, bool) or ce < 1:
        raise ConfigError(src, "scenario.control_every", s.control_every, "expected an integer >= 1")
    put("control_every", ce)
    if not isinstance(s.name, str) or not s.name.strip():
        raise ConfigError(src, "scenario.name", s.name, "expected a non-empty string")
    if s.dt * s.control_every > s.duration:
        raise ConfigError(src, "scenario.dt", s.dt, f"control period dt * control_every exceeds duration = {s.duration}")




def scenario_from_dict(data: Mapping, *, source: str | Path | None = None, base: Scenario | None = None) -> Scenario:
    """Build a :class:`Scenario` from a ``[scenario]`` table.

    Parameters
    ----------
    data : mapping
        Keys of :class:`Scenario`; missing keys keep the value of ``base``.
    source : str or Path, optional
        File name for error messages.
    base : Scenario, optional
        Defaults (the paper's task when omitted).

    Raises
    ------
    ConfigError
    """
    return section_from_dict(Scenario, "scenario", data, source=source, base=base if base is not None else Scenario())


