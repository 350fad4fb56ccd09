"""Limits (``[limits]``) and the controller options the paper leaves open (``[controller]``:
gravity compensation, the CLIK's damped least squares).

A model's limits default to :func:`default_limits`: the thrust within
``[0, DEFAULT_THRUST_TO_WEIGHT m_total g]`` and the tilt demands within
``DEFAULT_TILT``, values every multirotor of this class can honour.  They do
not bind in the paper's scenario (its thrust stays within 20.1-21.2 N of
the 41.4 N bound, its base tilt below 0.5 deg), which is therefore flown
bit for bit as without them.  A ``[limits]`` key set to ``false`` turns
that limit off.  :class:`Limits` itself holds absolute values, ``None`` for
off; ``Limits()`` is "everything off".

The options are the registry :data:`CONTROLLER_OPTIONS`, one :class:`OptionEntry` per
``[controller]`` key; :class:`ControllerOptions` is made from it (docs/architecture.md,
"A new law variant").
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass, field, fields, make_dataclass
from pathlib import Path
from typing import Callable, Mapping

from amv_codegen.spec.validate import ConfigError, check, dataclass_values, is_number, section_from_dict

__all__ = ["Limits", "ControllerOptions", "OptionEntry", "OptionKind", "CONTROLLER_OPTIONS", "OPTION_KINDS",
           "default_limits", "limits_from_dict", "options_from_dict", "DEFAULT_THRUST_TO_WEIGHT", "DEFAULT_TILT",
           "TASK_COORDINATES"]

#: Default thrust bound as a multiple of the vehicle's weight m_total g: rotors only push (minimum 0),
#: and a thrust-to-weight ratio of 2 is the usual lower end for a multirotor that must manoeuvre
#: (PX4 assumes hover at half thrust, MPC_THR_HOVER = 0.5).
DEFAULT_THRUST_TO_WEIGHT = 2.0
#: Default bound on the roll and pitch demands of eq. (13), rad: PX4's MPC_TILTMAX_AIR default, 45 deg.
DEFAULT_TILT = math.pi / 4
#: The EE coordinates of ``[controller] task``, in the order of ``x_ed = [p_ed; phi_ed (ZYX)]``.
TASK_COORDINATES = ("x", "y", "z", "yaw", "pitch", "roll")
#: The EE coordinates of ``[controller] task``, in the order of ``x_ed = [p_ed; phi_ed (ZYX)]``.
TASK_COORDINATES = ("x", "y", "z", "yaw", "pitch", "roll")


@dataclass(frozen=True)
class Limits:
    """Limits; every one is ``None`` (off) unless given (a model's defaults: :func:`default_limits`).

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
        for k, v in dataclass_values(self).items():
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
        t = check.vector(src, "limits.thrust", lim.thrust, 2)
        if not t[0] < t[1]:
            raise ConfigError(src, "limits.thrust", lim.thrust, "expected [min, max] with min < max")
        put("thrust", t)
    if lim.body_moment is not None:
        v = lim.body_moment
        put("body_moment", check.number(src, "limits.body_moment", v, positive=True) if is_number(v) else check.vector(src, "limits.body_moment", v, 3, positive=True))
    if lim.tilt is not None:
        t = check.number(src, "limits.tilt", lim.tilt, positive=True)
        if t >= math.pi / 2:
            raise ConfigError(src, "limits.tilt", lim.tilt, "must be in (0, pi/2) rad")
        put("tilt", t)
    if lim.joint_torque is not None:
        v = lim.joint_torque
        put("joint_torque", check.number(src, "limits.joint_torque", v, positive=True) if is_number(v) else check.vector_any(src, "limits.joint_torque", v, positive=True))
    if lim.joint_position is not None:
        v = lim.joint_position
        if isinstance(v, (list, tuple)) and len(v) == 2 and all(is_number(x) for x in v):
            pairs = (check.vector(src, "limits.joint_position", v, 2),)
            single = True
        elif isinstance(v, (list, tuple)) and all(isinstance(x, (list, tuple)) for x in v):
            pairs = tuple(check.vector(src, f"limits.joint_position[{i}]", x, 2) for i, x in enumerate(v))
            single = False
        else:
            raise ConfigError(src, "limits.joint_position", v, "expected [lower, upper] or a list of [lower, upper] per joint")
        for i, (lo, hi) in enumerate(pairs):
            if not lo < hi:
                raise ConfigError(src, "limits.joint_position" + ("" if single else f"[{i}]"), [lo, hi], "expected lower < upper")
        put("joint_position", pairs[0] if single else pairs)




def default_limits(total_mass: float, gravity: float) -> Limits:
    """The limits a model has unless its ``[limits]`` says otherwise.

    Parameters
    ----------
    total_mass : float
        m_total, kg (base + arm).
    gravity : float
        g, m/s^2.

    Returns
    -------
    Limits
        ``thrust = (0, DEFAULT_THRUST_TO_WEIGHT m_total g)`` N (off when ``m_total g`` is 0: there is
        no weight to scale it by) and ``tilt = DEFAULT_TILT`` rad; the other limits off (their values
        depend on actuators the ideal wrench does not describe).
    """
    weight = float(total_mass) * float(gravity)
    thrust = (0.0, DEFAULT_THRUST_TO_WEIGHT * weight) if weight > 0.0 and math.isfinite(weight) else None
    return Limits(thrust=thrust, tilt=DEFAULT_TILT)


def limits_from_dict(data: Mapping, *, source: str | Path | None = None, base: Limits | None = None) -> Limits:
    """Build :class:`Limits` from a ``[limits]`` table.

    Missing keys keep ``base`` (default: everything off); a key set to ``false`` turns that
    limit off (TOML has no null).

    Raises
    ------
    ConfigError
    """
    if isinstance(data, Mapping):
        data = {k: (None if v is False else v) for k, v in data.items()}
    return section_from_dict(Limits, "limits", data, source=source, base=base if base is not None else Limits())


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class OptionEntry:
    """One key of ``[controller]``, described once: read by validation, the C parameters and the docs.

    :data:`CONTROLLER_OPTIONS` holds the entries; :class:`ControllerOptions` (its fields, defaults,
    validation and docstring), :func:`options_from_dict`, the C parameter struct
    (:data:`amv_codegen.contract.layouts.PARAMS_FIELDS`), its values
    (:func:`amv_codegen.contract.params.params_values`) and the model-file reference
    (:mod:`amv_codegen.spec.reference`, ``docs/model-file.md``) are made from them.

    Attributes
    ----------
    name : str
        The key in ``[controller]``, the attribute of :class:`ControllerOptions` and the C
        parameter (``p-><name>`` in ``derive/templates/controller/laws.c.j2``).
    kind : str
        A key of :data:`OPTION_KINDS`: ``"flag"`` (true/false; C ``0/1``), ``"choice"`` (a string among
        ``choices``; C its index), ``"coordinates"`` or ``"number"`` (a
        finite float > 0).
    default : bool or float
        The value when the model file does not set it (the paper's law, where the paper has one).
    unit : str
        Unit of a ``"number"`` (``""`` for a flag; its C unit is ``0/1``).
    doc : str
        One line with the paper's equation numbers: the comment of the C parameter in the
        generated header (covered by the contract digest).
    detail : str
        What the option does, for :class:`ControllerOptions`'s docstring and ``docs/model-file.md``.
    choices : tuple of str
        The values of a ``"choice"`` option, the default first; packed for C as the value's index
        (empty for the other kinds).
    """

    name: str
    kind: str
    default: bool | float | str | tuple
    unit: str
    doc: str
    detail: str
    choices: tuple = ()

    def __post_init__(self):
        if self.kind not in OPTION_KINDS:
            raise ValueError(f"controller option {self.name!r}: kind {self.kind!r} is not one of {sorted(OPTION_KINDS)}")
        if (self.kind == "choice") != bool(self.choices) or (self.choices and self.choices[0] != self.default):
            raise ValueError(f"controller option {self.name!r}: a \"choice\" option needs its choices, the default first")

    @property
    def allowed(self) -> str:
        """The "allowed" column of docs/model-file.md: the kind's, or the choices of a ``"choice"``."""
        return ", ".join(f'"{c}"' for c in self.choices) if self.choices else OPTION_KINDS[self.kind].allowed

    @property
    def path(self) -> str:
        """Dotted name in a model file (``controller.dls_damping``)."""
        return f"controller.{self.name}"

    def validated(self, src, value):
        """``value`` checked (and normalised) for this key; :class:`ConfigError` naming ``src`` otherwise."""
        return OPTION_KINDS[self.kind].check(src, self.path, value, self.choices)

    def c_value(self, options) -> float:
        """This option of ``options`` as the C parameter's value (a flag as 0.0/1.0, a choice as its index)."""
        return OPTION_KINDS[self.kind].pack(getattr(options, self.name), self.choices)


def _check_choice(src, name, value, choices):
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(src, name, value, "expected one of " + ", ".join(f'"{c}"' for c in choices))
    return value


def _check_flag(src, name, value, choices=()):
    if not isinstance(value, bool):
        raise ConfigError(src, name, value, "expected true or false")
    return value


def _check_coordinates(src, name, value, choices=()):
    # a non-empty set of distinct EE coordinates, normalised to the order of TASK_COORDINATES
    if (not isinstance(value, (list, tuple)) or not value or len(set(value)) != len(value)
            or not all(isinstance(c, str) and c in TASK_COORDINATES for c in value)):
        raise ConfigError(src, name, value, f"expected distinct names among {list(TASK_COORDINATES)}")
    return tuple(c for c in TASK_COORDINATES if c in value)


@dataclass(frozen=True)
class OptionKind:
    """How the options of one kind are typed, checked, packed for C and documented.

    Attributes
    ----------
    python_type : type
        The :class:`ControllerOptions` field's type.
    check : callable
        ``check(src, dotted_name, value, choices) -> value``, validated (and normalised); raises
        :class:`ConfigError` naming ``src``, the key and the value (``choices``: the entry's, for a
        ``"choice"``).
    pack : callable
        ``pack(value, choices) -> float`` (or ``c_size`` floats): the C parameter's value.
    c_kind : str
        The C parameter's :class:`~amv_codegen.contract.layouts.Field` kind (``"flag"``, ``"real"``).
    c_unit : str or None
        The C parameter's unit, or None for the entry's own.
    toml_type, allowed : str
        The "type" and "allowed" columns of docs/model-file.md.
    c_size : int
        Doubles of the C parameter (1; a kind packing a vector, say a mask of task coordinates,
        gives its length and ``pack`` returns that many values).
    """

    python_type: type
    check: Callable
    pack: Callable
    c_kind: str
    c_unit: str | None
    toml_type: str
    allowed: str
    c_size: int = 1


#: The kinds a ``[controller]`` key can have.
OPTION_KINDS = {
    "flag": OptionKind(bool, _check_flag, lambda v, c: float(bool(v)), "flag", "0/1", "boolean", "true/false"),
    "number": OptionKind(float, lambda src, name, v, c: check.number(src, name, v, positive=True),
                         lambda v, c: float(v), "real", None, "number", "> 0"),
    # a selection of EE coordinates, packed as a 0/1 mask over TASK_COORDINATES
    "coordinates": OptionKind(tuple, _check_coordinates,
                              lambda v, c: [float(x in v) for x in TASK_COORDINATES], "flag", "0/1",
                              "array of strings", ", ".join(f'"{c}"' for c in TASK_COORDINATES) + ", distinct",
                              c_size=len(TASK_COORDINATES)),
    # one of the entry's choices (OptionEntry.choices), packed as its index (0 = the default)
    "choice": OptionKind(str, _check_choice, lambda v, c: float(c.index(v)), "real", "index", "string",
                         "one of the choices"),
}

#: Every ``[controller]`` key, in the order of the C parameters (after the gains).
CONTROLLER_OPTIONS = (
    OptionEntry("gravity_compensation", "flag", False, "",
                "add the arm rows of g(chi) (eq. 8) to the joint torques",
                "Add the arm rows of ``g(chi)`` (eq. 8) to the joint torques of eq. (15). Off by default: the "
                "paper's PD (15) has none, which leaves a steady joint sag (on the benchmark ~0.8 mm EE "
                "position, ~-2.9 mrad EE pitch)."),
    OptionEntry("dls_threshold", "number", 1e-3, "1 (singular value of J_gamma)",
                "epsilon: damped least squares when the smallest singular value of J_gamma is below it",
                "``epsilon``: when the smallest singular value ``s_min`` of ``J_gamma`` is below it, the CLIK (10) "
                "replaces the pseudo-inverse by damped least squares ``J^T (J J^T + lambda^2 I)^-1`` with "
                "``lambda^2 = dls_damping^2 (1 - (s_min / epsilon)^2)`` (numerical filtering; continuous at "
                "the switch)."),
    OptionEntry("dls_damping", "number", 1e-2, "1",
                "lambda_max: lambda^2 = lambda_max^2 (1 - (s_min / epsilon)^2)",
                "``lambda_max``, the damping of the CLIK's damped least squares at an exact singularity."),
    OptionEntry("reference_rates", "flag", False, "",
                "derivative terms of eq. (12)-(15) on the rate error d(gamma_r)/dt - d(gamma)/dt (beyond the paper)",
                "Beyond the paper: the derivative terms of eq. (12)-(15) act on the rate error "
                "``d(gamma_r)/dt - d(gamma)/dt`` (the CLIK's own rate, eq. (10), of the period) instead of minus "
                "the measured rate, so a moving reference is not damped against; tracks a moving reference far "
                "better, but with the published x-y gains (kp kd = 70 rad per m/s) the tilt demand saturates. "
                "Off by default (the paper's laws); a set point is unchanged either way only once the "
                "references stop moving."),
    OptionEntry("task", "coordinates", TASK_COORDINATES, "",
                "the EE coordinates [x, y, z, yaw, pitch, roll] the CLIK (10) controls",
                "The EE coordinates the CLIK (10) controls, a non-empty subset of ``x, y, z`` (m) and "
                "``yaw, pitch, roll`` (the ZYX angles, rad), kept in that order. Default all six (the paper's). "
                "A vehicle whose ``J_gamma`` has rank < 6 (Borinot: parallel joint axes, no EE roll) selects the "
                "coordinates it can move, so the selected rows of the analytic Jacobian ``[J_p; T_A^-1 J_o]`` "
                "have full rank and the CLIK needs no damped least squares."),
    OptionEntry("attitude", "choice", "paper", "",
                "the base's attitude loop: 0 the paper's eqs. (11)-(12), 1 geometric on SO(3) (Lee et al. 2010)",
                "The base's inner attitude loop. ``\"paper\"``: the roll/pitch PD (11) and yaw PID (12) on the ZYX "
                "angles. ``\"geometric\"``: Lee, Leok and McClamroch (2010): the position loops (13)-(14) give a "
                "desired force ``F_d`` (their acceleration terms closed on the rigid body), ``b3d = F_d / |F_d|``, "
                "``b1d`` from the CLIK's yaw reference, thrust ``F_d . R e3`` and the moment ``-k_R e_R - k_Omega "
                "Omega + Omega x J Omega`` with errors on SO(3), no Euler angles, defined at any attitude "
                "(docs/geometric.md). The arm's CLIK (10) and joint PD (15) are the paper's either way.",
                choices=("paper", "geometric")),
)


def _validate_options(o, src) -> None:
    for e in CONTROLLER_OPTIONS:
        object.__setattr__(o, e.name, e.validated(src, getattr(o, e.name)))


def _options_doc() -> str:
    lines = ["Controller choices that the paper leaves open (``[controller]``).", "",
             "One field per entry of :data:`CONTROLLER_OPTIONS` (made from it: name, type, default,",
             "validation); validated on construction.", "", "Attributes", "----------"]
    for e in CONTROLLER_OPTIONS:
        lines += [f"{e.name} : {OPTION_KINDS[e.kind].python_type.__name__}",
                  *textwrap.wrap(f"{e.detail} Default ``{e.default!r}``.", 92, initial_indent="    ",
                                 subsequent_indent="    ")]
    return "\n".join(lines) + "\n"


def _as_dict(self) -> dict:
    """Plain-dict form (``[controller]`` layout)."""
    return dataclass_values(self)


# made from the registry so that a new option is one entry: fields in registry order (the C order)
ControllerOptions = make_dataclass(
    "ControllerOptions",
    [(e.name, OPTION_KINDS[e.kind].python_type, field(default=e.default)) for e in CONTROLLER_OPTIONS],
    frozen=True,
    namespace={"__doc__": _options_doc(), "__post_init__": lambda self: _validate_options(self, None), "as_dict": _as_dict},
)
# where pickle and the docs find it (make_dataclass would name its own module)
ControllerOptions.__module__ = __name__


def options_from_dict(
    data: Mapping, *, source: str | Path | None = None, base: ControllerOptions | None = None
) -> ControllerOptions:
    """Build :class:`ControllerOptions` from a ``[controller]`` table.

    Raises
    ------
    ConfigError
    """
    return section_from_dict(ControllerOptions, "controller", data, source=source, base=base if base is not None else ControllerOptions())


