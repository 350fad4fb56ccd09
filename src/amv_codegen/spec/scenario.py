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
    base_quaternion0 : tuple of 4 floats or None
        Initial attitude ``R_b`` as a unit quaternion ``[qx, qy, qz, qw]`` (normalised here; refused if
        zero or non-finite), in place of ``base_euler0`` (which must then stay zeros).  ``None``: from
        the Euler angles.
    base_rotation0 : tuple of 3 tuples of 3 floats or None
        Initial attitude ``R_b`` as a rotation matrix (rows; orthonormal with determinant 1 to 1e-6),
        exclusive with ``base_quaternion0`` and ``base_euler0``.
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
    base_quaternion0: tuple[float, float, float, float] | None = None
    base_rotation0: tuple[tuple[float, float, float], ...] | None = None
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
        return {k: ([list(r) if isinstance(r, tuple) else r for r in v] if isinstance(v, tuple) else v)
                for k, v in dataclass_values(self).items()}

    @property
    def base_attitude0(self) -> tuple[tuple[float, ...], ...] | None:
        """The initial ``R_b`` (3 rows) given as a quaternion or a matrix; None: from ``base_euler0``."""
        if self.base_rotation0 is not None:
            return self.base_rotation0
        if self.base_quaternion0 is None:
            return None
        x, y, z, w = self.base_quaternion0
        return ((1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)),
                (2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)),
                (2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)))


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
    _validate_attitude(s, src, put)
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




def _validate_attitude(s: Scenario, src, put) -> None:
    """``base_quaternion0`` normalised (not zero, finite), ``base_rotation0`` a rotation to 1e-6, one attitude given."""
    if s.base_quaternion0 is not None:
        quat = check.vector(src, "scenario.base_quaternion0", s.base_quaternion0, 4)
        norm = math.sqrt(sum(c * c for c in quat))
        if not (math.isfinite(norm) and norm > 1e-9):
            raise ConfigError(src, "scenario.base_quaternion0", list(quat),
                              "expected a non-zero quaternion [qx, qy, qz, qw]")
        put("base_quaternion0", tuple(c / norm for c in quat))
    if s.base_rotation0 is not None:
        R = s.base_rotation0
        if hasattr(R, "tolist"):
            R = R.tolist()
        if not isinstance(R, (list, tuple)) or len(R) != 3:
            raise ConfigError(src, "scenario.base_rotation0", R, "expected 3 rows of 3 numbers")
        rows = tuple(check.vector(src, f"scenario.base_rotation0[{i}]", r, 3) for i, r in enumerate(R))
        # R R^T = I and det R = +1 to 1e-6 (a rotation, not a reflection)
        gram = max(abs(sum(rows[i][k] * rows[j][k] for k in range(3)) - (1.0 if i == j else 0.0))
                   for i in range(3) for j in range(3))
        (a, b, c), (d, e, f), (g, h, i_) = rows
        det = a * (e * i_ - f * h) - b * (d * i_ - f * g) + c * (d * h - e * g)
        if not (gram <= 1e-6 and abs(det - 1.0) <= 1e-6):
            raise ConfigError(src, "scenario.base_rotation0", [list(r) for r in rows],
                              "expected a rotation matrix (orthonormal rows, determinant +1, to 1e-6)")
        put("base_rotation0", rows)
    if s.base_quaternion0 is not None and s.base_rotation0 is not None:
        raise ConfigError(src, "scenario.base_rotation0", [list(r) for r in s.base_rotation0],
                          "give one initial attitude: base_quaternion0 or base_rotation0, not both")
    if (s.base_quaternion0 is not None or s.base_rotation0 is not None) and any(s.base_euler0):
        name = "base_quaternion0" if s.base_quaternion0 is not None else "base_rotation0"
        raise ConfigError(src, "scenario.base_euler0", list(s.base_euler0),
                          f"give one initial attitude: base_euler0 or {name}, not both")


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


