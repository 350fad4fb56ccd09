"""Real conditions of a run: ``[wind]``, ``[drag]``, ``[sensing]``, ``[motor]`` and ``[[fault]]`` (docs/conditions.md).

Frozen, validated dataclasses; every default is "off", so a configuration without these
sections flies the still-air, perfectly measured, fault-free loop of the paper bit for bit.
The per-period arrays the loops read are made from them by :mod:`amv_codegen.sim.conditions`
(the wind series, the noise, the fault schedule), seeded and deterministic.

Units: SI; vectors in the world frame I unless said (drag coefficients: body axes of B).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Mapping

import numpy as np

from amv_codegen.spec import files
from amv_codegen.spec.validate import ConfigError, build, check, dataclass_values

__all__ = [
    "WIND_KINDS",
    "FAULT_KINDS",
    "FAULT_POINTS",
    "SENSING_CHANNELS",
    "SENSING_KEYS",
    "Wind",
    "Drag",
    "Sensing",
    "Fault",
    "Motor",
    "MAX_MOTOR_TIME_CONSTANT",
    "Conditions",
    "conditions_from_dict",
    "read_wind_file",
    "MIN_DRYDEN_ALTITUDE",
    "MAX_DRYDEN_ALTITUDE",
]

#: ``[wind] kind`` values
WIND_KINDS = ("none", "constant", "sinusoid", "dryden", "file")
#: ``[[fault]] kind`` values
FAULT_KINDS = ("force", "impulse", "joint_lock", "joint_torque_limit", "rotor")
#: Where a ``force`` or ``impulse`` fault acts: the base at B's origin, or the end effector at E's origin.
FAULT_POINTS = ("base", "end_effector")
#: ``[sensing]`` noise channels: (key, what it perturbs in [chi, dchi], unit)
SENSING_CHANNELS = (
    ("position", "x, y, z", "m"),
    ("attitude", "psi, theta, phi", "rad"),
    ("joint", "q", "rad or m"),
    ("velocity", "dx, dy, dz", "m/s"),
    ("angular_rate", "dpsi, dtheta, dphi (Euler-angle rates, what the controller measures)", "rad/s"),
    ("joint_rate", "dq", "rad/s or m/s"),
)
#: The MIL-F-8785C low-altitude model's range (10 ft to 1000 ft), m.
MIN_DRYDEN_ALTITUDE = 10 * 0.3048
MAX_DRYDEN_ALTITUDE = 1000 * 0.3048

_Z3 = (0.0, 0.0, 0.0)
#: Largest ``[motor] time_constant``, s (the model file's ``[[rotor]] time_constant`` bound).
MAX_MOTOR_TIME_CONSTANT = 10.0


def _vec3(src, name, v, **kw):
    """A number (the same on the three axes) or three numbers."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        x = check.number(src, name, v, **kw)
        return (x, x, x)
    return check.vector(src, name, v, 3, **kw)


def read_wind_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A wind CSV: rows ``t, wx, wy, wz`` (s, m/s world), ``#`` comments and one header line allowed.

    Returns ``(t (M,), w (M, 3))``; the times must increase strictly.  A regular file of at most
    :data:`~amv_codegen.spec.files.TABLE_FILE_LIMIT` bytes, parsed in C a chunk at a time (a
    chunk with a bad row is read again line by line, to name it).

    Raises
    ------
    ConfigError
        Unreadable file, not a regular file or too large, a bad row, fewer than 1 row,
        non-increasing or non-finite times.
    """
    path = Path(path)
    try:
        raw = files.read_input(path, field="wind.file", limit=files.TABLE_FILE_LIMIT)
    except files.InputFileError as exc:
        raise ConfigError(path, "wind.file", str(path), exc.problem) from None
    except OSError as exc:
        raise ConfigError(path, "wind.file", str(path), f"cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    blocks = []
    first = True  # the first non-comment line may be a header
    comments = b"#" in raw
    for start, lines in files.line_chunks(raw):
        kept = [line.split(b"#", 1)[0] for line in lines] if comments else lines
        kept = [line for line in kept if line.strip()]
        header = first and bool(kept)
        if header:
            first = False
            try:
                [float(p) for p in kept[0].split(b",")]
            except ValueError:
                kept = kept[1:]
        block = files.numeric_rows(kept, 4)
        if block is None or not np.isfinite(block).all():
            block = _wind_rows(path, start, lines, header=header)
        blocks.append(block)
    a = np.concatenate(blocks) if blocks else np.empty((0, 4))
    if not a.shape[0]:
        raise ConfigError(path, "wind.file", str(path), "no data rows (expected lines t, wx, wy, wz)")
    if np.any(np.diff(a[:, 0]) <= 0.0):
        raise ConfigError(path, "wind.file", str(path), "the times (first column) must increase strictly")
    return a[:, 0].copy(), a[:, 1:].copy()


def _wind_rows(path: Path, start: int, lines: list, *, header: bool) -> np.ndarray:
    """The rows of one chunk of a wind file, line by line: what names the first bad line (ConfigError)."""
    rows = []
    first = header  # the file's first non-comment line may be a header
    for lineno, raw in enumerate(lines, start=start):
        try:
            line = raw.decode("utf-8").split("#", 1)[0].strip()
        except UnicodeDecodeError:
            raise ConfigError(path, f"line {lineno}", raw[:80], "not UTF-8 text") from None
        if not line:
            continue
        try:
            vals = [float(p) for p in line.split(",")]
        except ValueError:
            if first:
                first = False
                continue
            raise ConfigError(path, f"line {lineno}", line, "expected 4 numbers: t, wx, wy, wz") from None
        first = False
        if len(vals) != 4 or not all(math.isfinite(x) for x in vals):
            raise ConfigError(path, f"line {lineno}", line, "expected 4 finite numbers: t, wx, wy, wz")
        rows.append(vals)
    return np.array(rows, dtype=float).reshape(-1, 4)


@dataclass(frozen=True)
class Wind:
    """The air's velocity over the run (world frame, m/s), sampled at each control period's start.

    Attributes
    ----------
    kind : str
        ``"none"``, ``"constant"``, ``"sinusoid"``, ``"dryden"`` or ``"file"``.
    velocity : tuple of 3 float
        m/s.  ``constant``: the wind; ``sinusoid``: its mean; ``dryden``: the mean wind.
    amplitude, period, phase : tuple of 3 float
        ``sinusoid``: ``w_i(t) = velocity_i + amplitude_i sin(2 pi t / period_i + phase_i)`` (m/s, s, rad).
    intensity : tuple of 3 float
        ``dryden``: the turbulence intensities ``sigma_u, sigma_v, sigma_w`` (m/s; longitudinal
        along the mean wind's heading, lateral, vertical).
    altitude : float
        ``dryden``: height above ground, m (the scale lengths, MIL-F-8785C low altitude).
    airspeed : float or None
        ``dryden``: the speed at which the frozen turbulence passes the vehicle, m/s; default
        the mean wind's speed.
    seed : int
        ``dryden``: seed of the white noise (numpy ``default_rng``).
    file : str or None
        ``file``: CSV ``t, wx, wy, wz``, linearly interpolated, held beyond its ends
        (a relative path is relative to the scenario file).
    """

    kind: str = "none"
    velocity: tuple = _Z3
    amplitude: tuple = _Z3
    period: tuple = (1.0, 1.0, 1.0)
    phase: tuple = _Z3
    intensity: tuple = _Z3
    altitude: float = 10.0
    airspeed: float | None = None
    seed: int = 0
    file: str | None = None

    def __post_init__(self):
        src = None
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        if self.kind not in WIND_KINDS:
            raise ConfigError(src, "wind.kind", self.kind, f"unknown wind (allowed: {', '.join(WIND_KINDS)})")
        put("velocity", _vec3(src, "wind.velocity", self.velocity))
        put("amplitude", _vec3(src, "wind.amplitude", self.amplitude))
        put("period", _vec3(src, "wind.period", self.period, positive=True))
        put("phase", _vec3(src, "wind.phase", self.phase))
        put("intensity", _vec3(src, "wind.intensity", self.intensity, nonneg=True))
        put("altitude", check.number(src, "wind.altitude", self.altitude, positive=True))
        if self.airspeed is not None:
            put("airspeed", check.number(src, "wind.airspeed", self.airspeed, positive=True))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(src, "wind.seed", self.seed, "expected an integer >= 0")
        if self.kind == "dryden":
            if not MIN_DRYDEN_ALTITUDE <= self.altitude <= MAX_DRYDEN_ALTITUDE:
                raise ConfigError(src, "wind.altitude", self.altitude,
                                  f"the MIL-F-8785C low-altitude model needs {MIN_DRYDEN_ALTITUDE:.4g} m <= altitude "
                                  f"<= {MAX_DRYDEN_ALTITUDE:.4g} m (10 to 1000 ft)")
            if any(self.intensity) and self.turbulence_airspeed <= 0.0:
                raise ConfigError(src, "wind.airspeed", self.airspeed,
                                  "Dryden turbulence needs an airspeed > 0: give a mean wind (velocity) or airspeed")
        if self.kind == "file":
            if self.file is None:
                raise ConfigError(src, "wind.file", None, "kind = \"file\" needs file = \"<csv path>\"")
            check.string(src, "wind.file", self.file)

    @property
    def turbulence_airspeed(self) -> float:
        """The Dryden filters' speed V, m/s: ``airspeed`` or the mean wind's speed."""
        return self.airspeed if self.airspeed is not None else math.sqrt(sum(v * v for v in self.velocity))


@dataclass(frozen=True)
class Drag:
    """Quadratic parasitic drag of the base (RotorPy's ``c_Dx, c_Dy, c_Dz``).

    ``f_b = -|v| C v`` (RotorPy's law), ``C = diag(coefficients)``, with ``v = R_b^T (dp_b/dt - wind)`` the base's velocity relative to the
    air in body axes; the force acts at B's origin.

    Attributes
    ----------
    coefficients : tuple of 3 float
        N/(m/s)^2, body axes x, y, z of B (>= 0).
    rotor : float
        N/(m/s), >= 0: the rotor drag (the H-force) of every ``[[rotor]]`` at hover speed,
        ``F_i = -rotor sqrt(f_i / f_h) v_i,perp`` (RotorPy's, scaled by the rotor speed) with
        ``v_i,perp`` the air-relative velocity of the rotor's hub projected on its rotor plane, at
        the hub, ``f_i`` its thrust and ``f_h`` the hover thrust (models with rotors only; 0 = none).
    links : float or tuple
        N/(m/s)^2, >= 0: quadratic drag of each arm link at its centre of mass, ``F_i = -c_i |v_i| v_i``
        with ``v_i`` the CoM's velocity relative to the air (a number for every link, or one per link).
    """

    coefficients: tuple = _Z3
    rotor: float = 0.0
    links: float | tuple = 0.0

    def __post_init__(self):
        object.__setattr__(self, "coefficients", _vec3(None, "drag.coefficients", self.coefficients, nonneg=True))
        object.__setattr__(self, "rotor", check.number(None, "drag.rotor", self.rotor, nonneg=True))
        object.__setattr__(self, "links", check.number_or_vector(None, "drag.links", self.links, nonneg=True))

    @property
    def active(self) -> bool:
        return any(self.coefficients) or self.rotor > 0.0 or bool(np.any(np.asarray(self.links) > 0.0))


@dataclass(frozen=True)
class Sensing:
    """What the controller measures: the true ``[chi, dchi]`` delayed, with Gaussian noise, quantised.

    ``y_k = Q(x_(max(k - delay, 0)) + n_k)``, ``n_k ~ N(0, diag(std^2))`` drawn per control period
    (numpy ``default_rng(seed)``), ``Q(y) = q floor(y / q + 1/2)`` per entry with ``q > 0``.

    Attributes
    ----------
    position, attitude, joint, velocity, angular_rate, joint_rate : float or tuple
        Standard deviations of the channels of :data:`SENSING_CHANNELS` (a number for every axis,
        or one per axis / joint).
    density : mapping
        Channel -> continuous-time noise density (the channel's unit / sqrt(Hz)), given in a scenario
        as ``<channel>_density`` keys: the standard deviation per control period is then
        ``density / sqrt(T_control)``.  A channel takes a standard deviation or a density, not both.
    delay : int
        Control periods (>= 0).
    quantum : mapping
        Channel -> quantisation step (a number or one per axis), 0 = none.
    seed : int
    """

    position: float | tuple = 0.0
    attitude: float | tuple = 0.0
    joint: float | tuple = 0.0
    velocity: float | tuple = 0.0
    angular_rate: float | tuple = 0.0
    joint_rate: float | tuple = 0.0
    delay: int = 0
    quantum: Mapping = field(default_factory=dict)
    seed: int = 0
    density: Mapping = field(default_factory=dict)

    def __post_init__(self):
        src = None
        for name, _, _ in SENSING_CHANNELS:
            object.__setattr__(self, name, check.number_or_vector(src, f"sensing.{name}", getattr(self, name),
                                                                  nonneg=True))
        dens = check.table(src, "sensing.density", self.density)
        check.keys(src, "sensing.density", dens, [c for c, _, _ in SENSING_CHANNELS])
        dens = {k: check.number_or_vector(src, f"sensing.{k}_density", v, nonneg=True) for k, v in dens.items()}
        for k, v in dens.items():
            if np.any(np.asarray(getattr(self, k)) > 0):
                raise ConfigError(src, f"sensing.{k}_density", v,
                                  f"sensing.{k} already gives this channel's standard deviation: give one of the two")
        object.__setattr__(self, "density", dens)
        d = self.delay
        if isinstance(d, float) and d.is_integer():
            d = int(d)
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= 10**6:
            raise ConfigError(src, "sensing.delay", self.delay, "expected an integer number of control periods in [0, 1e6]")
        object.__setattr__(self, "delay", d)
        q = check.table(src, "sensing.quantum", self.quantum)
        check.keys(src, "sensing.quantum", q, [c for c, _, _ in SENSING_CHANNELS])
        object.__setattr__(self, "quantum", {k: check.number_or_vector(src, f"sensing.quantum.{k}", v, nonneg=True)
                                             for k, v in q.items()})
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(src, "sensing.seed", self.seed, "expected an integer >= 0")

    @property
    def active(self) -> bool:
        noisy = any(np.any(np.asarray(getattr(self, c)) > 0) for c, _, _ in SENSING_CHANNELS)
        noisy = noisy or any(np.any(np.asarray(v) > 0) for v in self.density.values())
        return noisy or self.delay > 0 or any(np.any(np.asarray(v) > 0) for v in self.quantum.values())


@dataclass(frozen=True)
class Fault:
    """One event of ``[[fault]]``.

    Attributes
    ----------
    kind : str
        ``"force"``: an external force and moment on the base at B's origin (world frame), from
        ``t`` for ``duration``; ``"impulse"``: ``impulse`` (N s) and ``angular_impulse`` (N m s)
        delivered over the one control period starting at ``t``; ``"joint_lock"``: ``joint`` stops
        at ``t`` and stays locked (for ``duration``); ``"joint_torque_limit"``: from ``t`` the joint
        applies at most ``limit`` in magnitude; ``"rotor"``: from ``t`` (for ``duration``) rotor
        ``rotor`` gives ``effectiveness`` times its thrust (0: stopped; rotor actuation only; the
        allocation is not told unless ``known``).
    at : str
        ``"base"`` (default) or ``"end_effector"``: where a ``force`` or ``impulse`` acts.  At the end
        effector the force acts at E's origin and the moment on E (world frame); the base feels
        ``[F; (p_e - p_b) x F + M]`` and the joints ``J_eb^T [F; M]`` (virtual work).
    t : float
        s; the event starts with the first control period starting at or after ``t``.
    duration : float
        s (``force``, ``joint_lock``, ``joint_torque_limit``); default for the rest of the run.
    force, moment : tuple of 3 float
        N, N m (world), ``force``.
    impulse, angular_impulse : tuple of 3 float
        N s, N m s (world), ``impulse``.
    joint : int
        1-based arm joint (``joint_lock``, ``joint_torque_limit``).
    limit : float
        N m (or N), ``joint_torque_limit``.
    rotor : int
        1-based rotor (the order of the ``[[rotor]]`` tables; column ``rotor - 1`` of the rotor logs), ``rotor``.
    effectiveness : float
        In [0, 1], ``rotor``: the share of its thrust the rotor still produces (0: stopped).
    known : bool
        ``rotor``: the controller is told (fault detection): from ``t + detection_delay`` to the end
        of the fault plus the same delay, the allocation re-solves with the rotor's effectiveness
        (docs/rotors.md).  Default False: the allocation is never told.
    detection_delay : float
        s, >= 0, ``known`` faults: how long the detection takes (0: told at once).
    """

    kind: str = "force"
    at: str = "base"
    t: float = 0.0
    duration: float = math.inf
    force: tuple = _Z3
    moment: tuple = _Z3
    impulse: tuple = _Z3
    angular_impulse: tuple = _Z3
    joint: int = 1
    limit: float = 0.0
    rotor: int = 1
    effectiveness: float = 0.0
    known: bool = False
    detection_delay: float = 0.0

    def __post_init__(self):
        src = None
        put = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        if self.kind not in FAULT_KINDS:
            raise ConfigError(src, "fault.kind", self.kind, f"unknown fault (allowed: {', '.join(FAULT_KINDS)})")
        if self.at not in FAULT_POINTS:
            raise ConfigError(src, "fault.at", self.at, f"expected one of {', '.join(FAULT_POINTS)}")
        if self.at != "base" and self.kind not in ("force", "impulse"):
            raise ConfigError(src, "fault.at", self.at, f"only a force or an impulse acts at a point (kind {self.kind!r})")
        put("t", check.number(src, "fault.t", self.t, nonneg=True))
        if not (isinstance(self.duration, (int, float)) and not isinstance(self.duration, bool)
                and self.duration > 0 and not math.isnan(self.duration)):
            raise ConfigError(src, "fault.duration", self.duration, "expected a number > 0 (s)")
        put("duration", float(self.duration))
        for k in ("force", "moment", "impulse", "angular_impulse"):
            put(k, check.vector(src, f"fault.{k}", getattr(self, k), 3))
        if isinstance(self.joint, bool) or not isinstance(self.joint, int) or self.joint < 1:
            raise ConfigError(src, "fault.joint", self.joint, "expected an arm joint number >= 1")
        put("limit", check.number(src, "fault.limit", self.limit, nonneg=True))
        if isinstance(self.rotor, bool) or not isinstance(self.rotor, int) or self.rotor < 1:
            raise ConfigError(src, "fault.rotor", self.rotor, "expected a rotor number >= 1 (the order of the [[rotor]] tables)")
        put("effectiveness", check.number(src, "fault.effectiveness", self.effectiveness, nonneg=True))
        if self.effectiveness > 1.0:
            raise ConfigError(src, "fault.effectiveness", self.effectiveness,
                              "expected a share of the rotor's thrust in [0, 1] (0: stopped)")
        if not isinstance(self.known, bool):
            raise ConfigError(src, "fault.known", self.known, "expected true or false")
        if self.known and self.kind != "rotor":
            raise ConfigError(src, "fault.known", self.known, f"only a rotor fault can be known to the allocation (kind {self.kind!r})")
        put("detection_delay", check.number(src, "fault.detection_delay", self.detection_delay, nonneg=True))
        if self.detection_delay > 0.0 and not self.known:
            raise ConfigError(src, "fault.detection_delay", self.detection_delay,
                              "a detection delay needs known = true (an unknown fault is never detected)")


@dataclass(frozen=True)
class Motor:
    """The motors of the rotor plant as flown, where they differ from the model file's ``[[rotor]]`` tables.

    Attributes
    ----------
    time_constant : float or None
        s, in ``[0, MAX_MOTOR_TIME_CONSTANT]``: every rotor's first-order lag ``df/dt = (f_cmd - f) /
        time_constant`` in place of the tables' ``time_constant`` (0: no lag, the thrust is its command).
        None (the default): the tables'.  Rotor actuation only; the controller is not told (it never
        models the motor lag).
    """

    time_constant: float | None = None

    def __post_init__(self):
        if self.time_constant is not None:
            v = check.number(None, "motor.time_constant", self.time_constant, nonneg=True)
            if v > MAX_MOTOR_TIME_CONSTANT:
                raise ConfigError(None, "motor.time_constant", v,
                                  f"expected a time constant in [0, {MAX_MOTOR_TIME_CONSTANT:g}] s")
            object.__setattr__(self, "time_constant", v)

    @property
    def active(self) -> bool:
        return self.time_constant is not None


@dataclass(frozen=True)
class Conditions:
    """Wind, drag, sensing and faults of a run; the default is the ideal loop.

    Attributes
    ----------
    wind : Wind
    drag : Drag
    sensing : Sensing
    motor : Motor
        The rotor plant's motors as flown (their time constant; default the model file's).
    faults : tuple of Fault
    base_dir : str or None
        Directory for a relative ``wind.file`` (the scenario file's).
    """

    wind: Wind = field(default_factory=Wind)
    drag: Drag = field(default_factory=Drag)
    sensing: Sensing = field(default_factory=Sensing)
    faults: tuple = ()
    motor: Motor = field(default_factory=Motor)
    base_dir: str | None = field(default=None, compare=False)

    @property
    def active(self) -> bool:
        """Anything given off the ideal loop (what a run's summary records)."""
        return (self.wind.kind != "none" or self.drag.active or self.sensing.active
                or bool(self.faults) or self.motor.active)

    @property
    def effective(self) -> bool:
        """Anything that changes the flight: the loops then take their conditions path, else the ideal
        loop's (so conditions that are all zero fly bit for bit as none).  The wind acts only through
        the drag, so a wind without ``[drag]`` changes nothing."""
        return self.drag.active or self.sensing.active or bool(self.faults) or self.motor.active


_SECTION_KEYS = {"wind": Wind, "drag": Drag, "sensing": Sensing, "motor": Motor}


_DENSITY_KEYS = {f"{c}_density": c for c, _, _ in SENSING_CHANNELS}
#: the keys a ``[sensing]`` table accepts (the density table is given as ``<channel>_density`` keys)
SENSING_KEYS = tuple(f.name for f in fields(Sensing) if f.name != "density") + tuple(_DENSITY_KEYS)


def _section(cls, name, data, source, base):
    data = check.table(source, name, data)
    if cls is not Sensing:
        check.keys(source, name, data, [f.name for f in fields(cls)])
        vals = dataclass_values(base)
        vals.update(data)
        return build(cls, vals, source)
    # [sensing]: <channel>_density keys fill the density table; within one layer a channel takes a
    # standard deviation or a density, and a density here replaces the base's standard deviation
    check.keys(source, name, data, SENSING_KEYS)
    data = dict(data)
    dens = {_DENSITY_KEYS[k]: data.pop(k) for k in list(data) if k in _DENSITY_KEYS}
    vals = dataclass_values(base)
    vals["density"] = {k: v for k, v in dict(base.density).items() if k not in data}
    for c in dens:
        if c not in data:
            vals[c] = 0.0
    vals.update(data)
    vals["density"].update(dens)
    return build(cls, vals, source)


def conditions_from_dict(data: Mapping, *, source=None, base: Conditions | None = None) -> Conditions:
    """Conditions from a document's ``wind``, ``drag``, ``sensing``, ``motor`` tables and ``fault`` array of tables.

    Missing sections keep ``base``'s; a ``fault`` array replaces ``base``'s faults.  Other keys of
    ``data`` are ignored (the caller checks the document's sections).

    Raises
    ------
    ConfigError
        Names ``source``, the field and the value.
    """
    base = base if base is not None else Conditions()
    out = {}
    for name, cls in _SECTION_KEYS.items():
        out[name] = _section(cls, name, data[name], source, getattr(base, name)) if name in data else getattr(base, name)
    faults = base.faults
    if "fault" in data:
        raw = data["fault"]
        if not isinstance(raw, list):
            raise ConfigError(source, "fault", raw, "expected an array of tables ([[fault]])")
        faults = []
        for i, f in enumerate(raw):
            f = check.table(source, f"fault[{i}]", f)
            check.keys(source, f"fault[{i}]", f, [x.name for x in fields(Fault)])
            try:
                faults.append(Fault(**f))
            except ConfigError as exc:
                raise ConfigError(source, exc.field.replace("fault.", f"fault[{i}].", 1), exc.value, exc.problem) from None
        faults = tuple(faults)
    base_dir = str(Path(source).resolve().parent) if source is not None and Path(str(source)).exists() else base.base_dir
    return replace(base, faults=faults, base_dir=base_dir, **out)
