"""Simulator configuration: gains, scenario, actuator limits, controller options.

Four frozen, validated dataclasses mirror the simulator's sections of a
model TOML file (``[gains]``, ``[scenario]``, ``[limits]``, ``[controller]``,
passed through untouched by :mod:`amv_codegen.spec.model` in
``ModelSpec.extra``):

* :class:`Gains` -- the paper's gains, eqs. (10)-(15); the defaults are the
  published values (SIMULATION section, ``shared/benchmark/pelican_2dof.toml``).
* :class:`Scenario` -- the task: duration, step, initial state, EE target.
  The defaults are the paper's task.
* :class:`Limits` -- optional actuator/reference limits; all off by default so
  that the paper's case is reproduced exactly.
* :class:`ControllerOptions` -- choices the paper leaves open: arm gravity
  compensation (off, as published) and the CLIK damped-least-squares switch.

Missing keys take the default (or the value of a ``base`` configuration);
unknown keys are rejected.  Every problem raises :class:`ConfigError`, whose
message names the file, the field and the offending value and lists the
allowed keys or values.

Loaders: :func:`config_from_spec` (a model's own sections),
:func:`load_config` (a scenario file: any of the four sections, model
sections ignored), :func:`load_gains` (a gains file: ``[gains]`` or its
sub-tables at top level) and the ``*_from_dict`` functions;
:func:`gains_to_toml` writes a gains file that :func:`load_gains` reads back.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

from amv_codegen.spec import integrators

__all__ = [
    "ConfigError",
    "per_joint",
    "RollPitchGains",
    "YawGains",
    "XYGains",
    "ZGains",
    "JointGains",
    "ClikGains",
    "Gains",
    "GainEntry",
    "GAIN_LAYOUT",
    "Scenario",
    "Limits",
    "ControllerOptions",
    "SimConfig",
    "gains_from_dict",
    "scenario_from_dict",
    "limits_from_dict",
    "options_from_dict",
    "config_from_dict",
    "config_from_spec",
    "load_config",
    "load_gains",
    "gains_to_toml",
]


_MODEL_SECTIONS = {"name", "base", "joint", "link", "end_effector", "environment"}
_SIM_SECTIONS = ("scenario", "gains", "limits", "controller")


def per_joint(value, n: int, name: str):
    """A number or one value per joint as an array of shape (n,); ValueError naming ``name`` otherwise."""
    import numpy as np

    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected a number or {n} values (one per joint), got {arr.tolist()}")
    return arr.copy()


class ConfigError(ValueError):
    """A configuration value is invalid; the message names file, field and value.

    Attributes
    ----------
    path : str
        The file (``"<config>"`` when the values did not come from a file).
    field : str
        Dotted field name, e.g. ``"gains.xy.kp"``.
    value : object
        The offending value.
    problem : str
        What is wrong, with the allowed keys or values where that helps.
    """

    def __init__(self, path: str | Path | None, field_name: str, value: Any, problem: str):
        self.path = str(path) if path is not None else "<config>"
        self.field = field_name
        self.value = value
        self.problem = problem
        super().__init__(f"{self.path}: field '{field_name}' = {value!r}: {problem}")


# --------------------------------------------------------------------------- checks


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _num(src, name, v, *, positive=False, nonneg=False) -> float:
    if not _is_number(v):
        raise ConfigError(src, name, v, "expected a number")
    x = float(v)
    if not math.isfinite(x):
        raise ConfigError(src, name, v, "must be finite")
    if positive and x <= 0.0:
        raise ConfigError(src, name, v, "must be > 0")
    if nonneg and x < 0.0:
        raise ConfigError(src, name, v, "must be >= 0")
    return x


def _vec(src, name, v, n, **kw) -> tuple[float, ...]:
    if isinstance(v, tuple):
        v = list(v)
    if hasattr(v, "tolist") and not isinstance(v, list):  # numpy arrays
        v = v.tolist()
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(src, name, v, f"expected a list of {n} numbers")
    return tuple(_num(src, f"{name}[{i}]", x, **kw) for i, x in enumerate(v))


def _vec_any(src, name, v, **kw) -> tuple[float, ...]:
    """A list of any length >= 0 (checked against the model later)."""
    if isinstance(v, tuple):
        v = list(v)
    if hasattr(v, "tolist") and not isinstance(v, list):
        v = v.tolist()
    if not isinstance(v, list):
        raise ConfigError(src, name, v, "expected a list of numbers")
    return tuple(_num(src, f"{name}[{i}]", x, **kw) for i, x in enumerate(v))


def _scalar_or_vec(src, name, v, **kw):
    """A number (same for every joint/axis) or a list of numbers."""
    if _is_number(v):
        return _num(src, name, v, **kw)
    return _vec_any(src, name, v, **kw)


def _table(src, name, v) -> Mapping:
    if not isinstance(v, Mapping):
        raise ConfigError(src, name, v, "expected a table")
    return v


def _check_keys(src, prefix, table: Mapping, allowed) -> None:
    allowed = list(allowed)
    for k in table:
        if k not in allowed:
            raise ConfigError(
                src, f"{prefix}.{k}" if prefix else k, table[k], f"unknown key (allowed: {', '.join(allowed)})"
            )


def _values(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def _validate_fields(obj, prefix, check) -> None:
    """Check (and normalise, e.g. list -> tuple) every field of a frozen dataclass."""
    for f in fields(obj):
        object.__setattr__(obj, f.name, check(None, f"{prefix}.{f.name}", getattr(obj, f.name)))


def _build(cls, vals: dict, source):
    """``cls(**vals)`` with a ConfigError re-labelled with the file name."""
    try:
        return cls(**vals)
    except ConfigError as exc:
        raise ConfigError(source, exc.field, exc.value, exc.problem) from None


# --------------------------------------------------------------------------- gains


@dataclass(frozen=True)
class RollPitchGains:
    """Roll/pitch PD, eq. (11): ``U = kp (eps - kd dTheta)``; the same for roll and pitch.

    Attributes
    ----------
    kp : float
        N m / rad.
    kd : float
        s (multiplies the Euler-angle rate, rad/s).
    """

    kp: float = 5.0
    kd: float = 5.0

    def __post_init__(self):
        _validate_fields(self, "gains.roll_pitch", _num)


@dataclass(frozen=True)
class YawGains:
    """Yaw PID, eq. (12): ``U_yaw = kp (eps + ki int eps - kd Omega_z)``, ``tau_z = -U_yaw``.

    Attributes
    ----------
    kp : float
        N m / rad (the published value is negative, see CONVENTIONS.md).
    ki : float
        1/s.
    kd : float
        s (multiplies the body yaw rate, rad/s).
    """

    kp: float = -3.0
    ki: float = 0.001
    kd: float = 0.01

    def __post_init__(self):
        _validate_fields(self, "gains.yaw", _num)


@dataclass(frozen=True)
class XYGains:
    """x-y position PID, eq. (13), ``[x -> pitch demand, y -> roll demand]``, each shape (2,).

    Attributes
    ----------
    kp : tuple of 2 floats
        rad / m.
    ki : tuple of 2 floats
        1/s.
    kd : tuple of 2 floats
        s.
    kdd : tuple of 2 floats
        s^2.
    """

    kp: tuple[float, float] = (10.0, -10.0)
    ki: tuple[float, float] = (0.1, 0.1)
    kd: tuple[float, float] = (7.0, 7.0)
    kdd: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self):
        _validate_fields(self, "gains.xy", lambda src, name, v: _vec(src, name, v, 2))


@dataclass(frozen=True)
class ZGains:
    """z PID, eq. (14): ``thrust = m_total g + kp (eps + ki int eps - kd v_z - kdd dv_z)``.

    Attributes
    ----------
    kp : float
        N / m.
    ki : float
        1/s.
    kd : float
        s.
    kdd : float
        s^2.
    """

    kp: float = 10.0
    ki: float = 0.1
    kd: float = 5.0
    kdd: float = 1.0

    def __post_init__(self):
        _validate_fields(self, "gains.z", _num)


@dataclass(frozen=True)
class JointGains:
    """Joint PD, eq. (15): ``U_m = kp (kp1 (q* - q) - kd dq)``.

    Each gain is a number (the same for every joint, as in the paper) or a
    tuple with one value per joint (checked against the model by the
    simulator).

    Attributes
    ----------
    kp : float or tuple of floats
        dimensionless.
    kp1 : float or tuple of floats
        N m / rad.
    kd : float or tuple of floats
        rad/s -> rad (multiplies dq inside the bracket).
    """

    kp: float | tuple[float, ...] = 1.0
    kp1: float | tuple[float, ...] = 50.0
    kd: float | tuple[float, ...] = 0.1

    def __post_init__(self):
        _validate_fields(self, "gains.joint", _scalar_or_vec)


@dataclass(frozen=True)
class ClikGains:
    """CLIK gain, eq. (10): ``K = diag(k)``, symmetric positive definite.

    Attributes
    ----------
    k : tuple of 6 floats, each > 0
        1/s, ``[x, y, z, yaw, pitch, roll]`` of the EE pose error.
    """

    k: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)

    def __post_init__(self):
        _validate_fields(self, "gains.clik", lambda src, name, v: _vec(src, name, v, 6, positive=True))


@dataclass(frozen=True)
class Gains:
    """All controller gains; defaults are the paper's (SIMULATION section).

    Attributes
    ----------
    roll_pitch : RollPitchGains
    yaw : YawGains
    xy : XYGains
    z : ZGains
    joint : JointGains
    clik : ClikGains
    """

    roll_pitch: RollPitchGains = field(default_factory=RollPitchGains)
    yaw: YawGains = field(default_factory=YawGains)
    xy: XYGains = field(default_factory=XYGains)
    z: ZGains = field(default_factory=ZGains)
    joint: JointGains = field(default_factory=JointGains)
    clik: ClikGains = field(default_factory=ClikGains)

    def __post_init__(self):
        for sect, cls in _GAIN_SECTIONS.items():
            val = getattr(self, sect)
            if not isinstance(val, cls):
                raise ConfigError(None, f"gains.{sect}", val, f"expected a {cls.__name__}")

    def as_dict(self) -> dict:
        """The gains as nested plain dicts (TOML/JSON layout of ``[gains]``)."""
        out = {}
        for sect in _GAIN_SECTIONS:
            out[sect] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in _values(getattr(self, sect)).items()}
        return out


_GAIN_SECTIONS = {
    "roll_pitch": RollPitchGains,
    "yaw": YawGains,
    "xy": XYGains,
    "z": ZGains,
    "joint": JointGains,
    "clik": ClikGains,
}


@dataclass(frozen=True)
class GainEntry:
    """One gain of :class:`Gains` in the packed order shared by the C parameters and the analyses.

    Attributes
    ----------
    section : str
        Attribute of :class:`Gains` (``"xy"``).
    key : str
        Attribute of the section (``"kdd"``).
    size : int or str
        Number of values: an int, or ``"nj"`` (one per arm joint).
    unit : str
        Unit, for the generated header.
    doc : str
        One-line meaning with the paper's equation number, for the generated header.
    """

    section: str
    key: str
    size: int | str
    unit: str
    doc: str

    @property
    def c_field(self) -> str:
        """Name of the C parameter (``xy_kdd``)."""
        return f"{_C_SECTION[self.section]}_{self.key}"

    @property
    def path(self) -> str:
        """Dotted name in a model or gains file (``gains.xy.kdd``)."""
        return f"gains.{self.section}.{self.key}"

    def value(self, gains: "Gains", n: int):
        """The gain of ``gains``: a float (size 1), a tuple (fixed size) or an array of shape (n,) (per joint)."""
        v = getattr(getattr(gains, self.section), self.key)
        if self.size == "nj":
            return per_joint(v, n, self.path)
        return v


_C_SECTION = {"roll_pitch": "rp", "yaw": "yaw", "xy": "xy", "z": "z", "joint": "joint", "clik": "clik"}

#: Every gain in packed order: the one layout read by the C parameters
#: (:data:`amv_codegen.contract.layouts.PARAMS_FIELDS`, :func:`amv_codegen.contract.params.params_values`)
#: and the stability analysis' gain vector.
GAIN_LAYOUT = (
    GainEntry("roll_pitch", "kp", 1, "N m / rad", "roll/pitch PD (11) proportional gain kp"),
    GainEntry("roll_pitch", "kd", 1, "s", "roll/pitch PD (11) derivative gain kd (multiplies the Euler-angle rate)"),
    GainEntry("yaw", "kp", 1, "N m / rad", "yaw PID (12) kp (the published -3 is stabilizing with tau_z = -U_yaw)"),
    GainEntry("yaw", "ki", 1, "1/s", "yaw PID (12) ki"),
    GainEntry("yaw", "kd", 1, "s", "yaw PID (12) kd (multiplies the body yaw rate Omega_z)"),
    GainEntry("xy", "kp", 2, "rad / m", "x-y PID (13) kp, [x -> pitch demand, y -> roll demand], heading frame"),
    GainEntry("xy", "ki", 2, "1/s", "x-y PID (13) ki"),
    GainEntry("xy", "kd", 2, "s", "x-y PID (13) kd"),
    GainEntry("xy", "kdd", 2, "s^2", "x-y PID (13) kdd (acceleration feedback, solved algebraic loop)"),
    GainEntry("z", "kp", 1, "N / m", "z PID (14) kp"),
    GainEntry("z", "ki", 1, "1/s", "z PID (14) ki"),
    GainEntry("z", "kd", 1, "s", "z PID (14) kd"),
    GainEntry("z", "kdd", 1, "s^2", "z PID (14) kdd (acceleration feedback, solved algebraic loop)"),
    GainEntry("joint", "kp", "nj", "1", "joint PD (15) kp, per joint"),
    GainEntry("joint", "kp1", "nj", "N m / rad (N / m prismatic)", "joint PD (15) kp1, per joint"),
    GainEntry("joint", "kd", "nj", "s", "joint PD (15) kd, per joint (multiplies dq inside the bracket)"),
    GainEntry("clik", "k", 6, "1/s", "CLIK (10) gain K = diag(k), [x, y, z, yaw, pitch, roll]"),
)


def gains_from_dict(data: Mapping, *, source: str | Path | None = None, base: Gains | None = None) -> Gains:
    """Build :class:`Gains` from a ``[gains]`` table.

    Parameters
    ----------
    data : mapping
        ``{"roll_pitch": {"kp": ..}, "xy": {..}, ...}``; missing sections or
        keys keep the value of ``base``.
    source : str or Path, optional
        File name for error messages.
    base : Gains, optional
        Defaults (the paper's gains when omitted).

    Raises
    ------
    ConfigError
        Unknown section or key, wrong type, wrong length, non-finite value,
        or a CLIK gain <= 0.
    """
    base = base if base is not None else Gains()
    data = _table(source, "gains", data)
    _check_keys(source, "gains", data, _GAIN_SECTIONS)
    sections = {}
    for sect, cls in _GAIN_SECTIONS.items():
        cur = getattr(base, sect)
        if sect not in data:
            sections[sect] = cur
            continue
        t = _table(source, f"gains.{sect}", data[sect])
        _check_keys(source, f"gains.{sect}", t, [f.name for f in fields(cls)])
        vals = _values(cur)
        vals.update(t)
        sections[sect] = _build(cls, vals, source)
    return Gains(**sections)


# --------------------------------------------------------------------------- scenario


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
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in _values(self).items()}


def _validate_scenario(s: Scenario, src) -> None:
    def put(k, v):
        object.__setattr__(s, k, v)

    put("duration", _num(src, "scenario.duration", s.duration, positive=True))
    put("dt", _num(src, "scenario.dt", s.dt, positive=True))
    for k in ("base_position0", "ee_position_desired", "ee_euler_desired", "base_euler0"):
        put(k, _vec(src, f"scenario.{k}", getattr(s, k), 3))
    for k in ("q0", "dchi0"):
        if getattr(s, k) is not None:
            put(k, _vec_any(src, f"scenario.{k}", getattr(s, k)))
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


_SCENARIO_KEYS = [f.name for f in fields(Scenario)]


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
    base = base if base is not None else Scenario()
    data = _table(source, "scenario", data)
    _check_keys(source, "scenario", data, _SCENARIO_KEYS)
    vals = _values(base)
    vals.update(data)
    return _build(Scenario, vals, source)


# --------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class Limits:
    """Optional limits; every one is ``None`` (off) by default.

    When a limit is on, the command or reference is clipped and the period is
    flagged ``saturated`` in the log.  Limits on commands that enter the
    acceleration-feedback loop (thrust, ``tau_x``, ``tau_y``, tilt demand)
    are handled inside the exact loop solve (active set), so the logged
    acceleration stays consistent with the applied commands.

    Attributes
    ----------
    thrust : tuple (min, max) or None
        Thrust range, N, ``min < max``.
    body_moment : float, tuple of 3 floats, or None
        Bound on ``|tau_x|, |tau_y|, |tau_z|``, N m (> 0).
    tilt : float or None
        Bound on the roll and pitch demands ``|phi*|, |theta*|`` of eq. (13), rad, in (0, pi/2).
    joint_torque : float, tuple of floats (n,), or None
        Bound on ``|tau_i|``, N m (or N for prismatic joints), > 0.
    joint_position : tuple (lower, upper), tuple of n such pairs, or None
        Range of the joint references ``q*`` (the CLIK state is clipped), rad or m.
    """

    thrust: tuple[float, float] | None = None
    body_moment: float | tuple[float, float, float] | None = None
    tilt: float | None = None
    joint_torque: float | tuple[float, ...] | None = None
    joint_position: tuple | None = None

    def __post_init__(self):
        _validate_limits(self, None)

    @property
    def any(self) -> bool:
        """True when at least one limit is on."""
        return any(getattr(self, f.name) is not None for f in fields(self))

    def joint_position_bounds(self, n: int):
        """``(lower, upper)`` bounds on the joint references q* (rad or m), each (n,), or None when off."""
        import numpy as np

        jp = self.joint_position
        if jp is None or not n:
            return None
        if isinstance(jp[0], tuple):
            if len(jp) != n:
                raise ValueError(f"limits.joint_position: expected {n} [lower, upper] pairs, got {len(jp)}")
            return np.array([p[0] for p in jp]), np.array([p[1] for p in jp])
        return np.full(n, jp[0]), np.full(n, jp[1])

    def as_dict(self) -> dict:
        """Plain-dict form; limits that are off are omitted."""
        out = {}
        for k, v in _values(self).items():
            if v is None:
                continue
            if isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            out[k] = v
        return out


def _validate_limits(lim: Limits, src) -> None:
    def put(k, v):
        object.__setattr__(lim, k, v)

    if lim.thrust is not None:
        t = _vec(src, "limits.thrust", lim.thrust, 2)
        if not t[0] < t[1]:
            raise ConfigError(src, "limits.thrust", lim.thrust, "expected [min, max] with min < max")
        put("thrust", t)
    if lim.body_moment is not None:
        v = lim.body_moment
        put("body_moment", _num(src, "limits.body_moment", v, positive=True) if _is_number(v) else _vec(src, "limits.body_moment", v, 3, positive=True))
    if lim.tilt is not None:
        t = _num(src, "limits.tilt", lim.tilt, positive=True)
        if t >= math.pi / 2:
            raise ConfigError(src, "limits.tilt", lim.tilt, "must be in (0, pi/2) rad")
        put("tilt", t)
    if lim.joint_torque is not None:
        v = lim.joint_torque
        put("joint_torque", _num(src, "limits.joint_torque", v, positive=True) if _is_number(v) else _vec_any(src, "limits.joint_torque", v, positive=True))
    if lim.joint_position is not None:
        v = lim.joint_position
        if isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_number(x) for x in v):
            pairs = (_vec(src, "limits.joint_position", v, 2),)
            single = True
        elif isinstance(v, (list, tuple)) and all(isinstance(x, (list, tuple)) for x in v):
            pairs = tuple(_vec(src, f"limits.joint_position[{i}]", x, 2) for i, x in enumerate(v))
            single = False
        else:
            raise ConfigError(src, "limits.joint_position", v, "expected [lower, upper] or a list of [lower, upper] per joint")
        for i, (lo, hi) in enumerate(pairs):
            if not lo < hi:
                raise ConfigError(src, "limits.joint_position" + ("" if single else f"[{i}]"), [lo, hi], "expected lower < upper")
        put("joint_position", pairs[0] if single else pairs)


_LIMIT_KEYS = [f.name for f in fields(Limits)]


def limits_from_dict(data: Mapping, *, source: str | Path | None = None, base: Limits | None = None) -> Limits:
    """Build :class:`Limits` from a ``[limits]`` table (missing keys keep ``base``, default off).

    Raises
    ------
    ConfigError
    """
    base = base if base is not None else Limits()
    data = _table(source, "limits", data)
    _check_keys(source, "limits", data, _LIMIT_KEYS)
    vals = _values(base)
    vals.update(data)
    return _build(Limits, vals, source)


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class ControllerOptions:
    """Controller choices that the paper leaves open.

    Attributes
    ----------
    gravity_compensation : bool
        Add the arm rows of ``g(chi)`` (eq. 8) to the joint torques of eq. (15).
        Off by default: the paper's PD (15) has none, which leaves a steady
        joint sag (on the benchmark ~0.8 mm EE position, ~-2.9 mrad EE pitch).
    dls_threshold : float
        ``epsilon`` (> 0): when the smallest singular value ``s_min`` of
        ``J_gamma`` is below it, the CLIK (10) replaces the pseudo-inverse by
        damped least squares ``J^T (J J^T + lambda^2 I)^-1`` with
        ``lambda^2 = dls_damping^2 (1 - (s_min / epsilon)^2)`` (numerical
        filtering; continuous at the switch).  Default ``1e-3``.
    dls_damping : float
        ``lambda_max`` (> 0), the damping at an exact singularity; default ``1e-2``.
    """

    gravity_compensation: bool = False
    dls_threshold: float = 1e-3
    dls_damping: float = 1e-2

    def __post_init__(self):
        _validate_options(self, None)

    def as_dict(self) -> dict:
        """Plain-dict form (``[controller]`` layout)."""
        return _values(self)


def _validate_options(o: ControllerOptions, src) -> None:
    if not isinstance(o.gravity_compensation, bool):
        raise ConfigError(src, "controller.gravity_compensation", o.gravity_compensation, "expected true or false")
    object.__setattr__(o, "dls_threshold", _num(src, "controller.dls_threshold", o.dls_threshold, positive=True))
    object.__setattr__(o, "dls_damping", _num(src, "controller.dls_damping", o.dls_damping, positive=True))


_OPTION_KEYS = [f.name for f in fields(ControllerOptions)]


def options_from_dict(
    data: Mapping, *, source: str | Path | None = None, base: ControllerOptions | None = None
) -> ControllerOptions:
    """Build :class:`ControllerOptions` from a ``[controller]`` table.

    Raises
    ------
    ConfigError
    """
    base = base if base is not None else ControllerOptions()
    data = _table(source, "controller", data)
    _check_keys(source, "controller", data, _OPTION_KEYS)
    vals = _values(base)
    vals.update(data)
    return _build(ControllerOptions, vals, source)


# --------------------------------------------------------------------------- bundles


@dataclass(frozen=True)
class SimConfig:
    """Scenario, gains, limits and options together.

    Attributes
    ----------
    scenario : Scenario
    gains : Gains
    limits : Limits
    options : ControllerOptions
    """

    scenario: Scenario = field(default_factory=Scenario)
    gains: Gains = field(default_factory=Gains)
    limits: Limits = field(default_factory=Limits)
    options: ControllerOptions = field(default_factory=ControllerOptions)


def config_from_dict(data: Mapping, *, source: str | Path | None = None, base: SimConfig | None = None) -> SimConfig:
    """Build a :class:`SimConfig` from a document with ``scenario``/``gains``/``limits``/``controller`` tables.

    Model sections (``base``, ``joint``, ``link``, ``end_effector``,
    ``environment``, ``name``) are ignored, so a model file is also a valid
    scenario file; any other top-level key is rejected.

    Parameters
    ----------
    data : mapping
    source : str or Path, optional
        File name for error messages.
    base : SimConfig, optional
        Values for what the document leaves out (the paper's defaults when omitted).

    Raises
    ------
    ConfigError
    """
    base = base if base is not None else SimConfig()
    data = _table(source, "", data)
    for k in data:
        if k not in _SIM_SECTIONS and k not in _MODEL_SECTIONS:
            raise ConfigError(
                source, k, data[k], f"unknown section (allowed: {', '.join(_SIM_SECTIONS)}; model sections are ignored)"
            )
    return SimConfig(
        scenario=scenario_from_dict(data.get("scenario", {}), source=source, base=base.scenario),
        gains=gains_from_dict(data.get("gains", {}), source=source, base=base.gains),
        limits=limits_from_dict(data.get("limits", {}), source=source, base=base.limits),
        options=options_from_dict(data.get("controller", {}), source=source, base=base.options),
    )


def config_from_spec(spec, *, base: SimConfig | None = None) -> SimConfig:
    """The simulator sections of a model (``ModelSpec.extra``) over the paper's defaults.

    Parameters
    ----------
    spec : amv_codegen.spec.model.ModelSpec
    base : SimConfig, optional

    Raises
    ------
    ConfigError
        Names ``spec.source`` as the file.
    """
    return config_from_dict(dict(spec.extra), source=spec.source, base=base)


def _read_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(path, "<file>", str(path), f"cannot read: {exc.strerror}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "<toml>", path.name, f"not valid TOML: {exc}") from None


def load_config(path: str | Path, *, base: SimConfig | None = None) -> SimConfig:
    """Read a scenario file.

    The file holds any of ``[scenario]``, ``[gains]``, ``[limits]``,
    ``[controller]`` (a model TOML qualifies; its model sections are
    ignored).  A file without any table, only keys at top level
    (``duration = ...``), is read as a bare ``[scenario]``.

    Parameters
    ----------
    path : str or Path
    base : SimConfig, optional
        Values for what the file leaves out (the paper's defaults when omitted).

    Raises
    ------
    ConfigError
    """
    data = _read_toml(path)
    if data and not any(isinstance(v, dict) for v in data.values()) and not any(k in data for k in _MODEL_SECTIONS):
        data = {"scenario": data}
    cfg = config_from_dict(data, source=path, base=base)
    if "scenario" in data and "name" not in data["scenario"]:
        cfg = replace(cfg, scenario=replace(cfg.scenario, name=Path(path).stem))
    return cfg


def load_gains(path: str | Path, *, base: Gains | None = None) -> Gains:
    """Read a gains file: a ``[gains]`` table, or its sub-tables (``[xy]``, ``[z]``, ...) at top level.

    Parameters
    ----------
    path : str or Path
    base : Gains, optional
        Values for what the file leaves out (the paper's gains when omitted).

    Raises
    ------
    ConfigError
    """
    data = _read_toml(path)
    if "gains" in data:
        for k in data:
            if k != "gains" and k not in _MODEL_SECTIONS and k not in _SIM_SECTIONS:
                raise ConfigError(path, k, data[k], "unknown section (allowed: gains)")
        data = data["gains"]
    return gains_from_dict(data, source=path, base=base)


def gains_to_toml(gains: Gains, *, comment: str | None = None) -> str:
    """A gains file (``[gains.<section>]`` tables) holding exactly ``gains``.

    :func:`load_gains` reads the text back to an equal :class:`Gains`: every
    value is written with ``repr`` (the shortest text of the same float64),
    a per-joint tuple as a list and a common per-joint value as a number.

    Parameters
    ----------
    gains : Gains
    comment : str, optional
        Written first, each of its lines as a ``#`` comment.

    Returns
    -------
    str
        TOML text ending with a newline.
    """
    lines = [f"# {c}".rstrip() for c in comment.splitlines()] if comment else []
    for sect, vals in gains.as_dict().items():
        lines.append(f"[gains.{sect}]")
        for key, v in vals.items():
            if isinstance(v, (list, tuple)):
                lines.append(f"{key} = [{', '.join(repr(float(x)) for x in v)}]")
            else:
                lines.append(f"{key} = {float(v)!r}")
    return "\n".join(lines) + "\n"
