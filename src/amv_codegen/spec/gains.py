"""The controller gains of eqs. (10)-(15): one frozen, validated dataclass per loop, their packed
layout (:data:`GAIN_LAYOUT`), the ``[gains]`` reader and writer.  Defaults are the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Mapping

from amv_codegen.spec.validate import ConfigError, build, check, dataclass_values, per_joint, validate_fields

__all__ = ["RollPitchGains", "YawGains", "XYGains", "ZGains", "JointGains", "ClikGains", "Gains", "GainEntry", "GAIN_LAYOUT", "gains_from_dict", "gains_to_toml"]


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
        validate_fields(self, "gains.roll_pitch", check.number)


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
        validate_fields(self, "gains.yaw", check.number)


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
        validate_fields(self, "gains.xy", lambda src, name, v: check.vector(src, name, v, 2))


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
        validate_fields(self, "gains.z", check.number)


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
        validate_fields(self, "gains.joint", check.number_or_vector)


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
        validate_fields(self, "gains.clik", lambda src, name, v: check.vector(src, name, v, 6, positive=True))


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
            out[sect] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclass_values(getattr(self, sect)).items()}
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
    data = check.table(source, "gains", data)
    check.keys(source, "gains", data, _GAIN_SECTIONS)
    sections = {}
    for sect, cls in _GAIN_SECTIONS.items():
        cur = getattr(base, sect)
        if sect not in data:
            sections[sect] = cur
            continue
        t = check.table(source, f"gains.{sect}", data[sect])
        check.keys(source, f"gains.{sect}", t, [f.name for f in fields(cls)])
        vals = dataclass_values(cur)
        vals.update(t)
        sections[sect] = build(cls, vals, source)
    return Gains(**sections)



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
