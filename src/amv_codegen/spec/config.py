"""Simulator configuration: gains, scenario, actuator limits, controller options.

Four frozen, validated dataclasses mirror the simulator's sections of a
model TOML file (``[gains]``, ``[scenario]``, ``[limits]``, ``[controller]``,
passed through untouched by :mod:`amv_codegen.spec.model` in
``ModelSpec.extra``):

* :class:`Gains` -- the paper's gains, eqs. (10)-(15); the defaults are the
  published values (the paper's SIMULATION section, ``src/amv_codegen/models/pelican_2dof.toml``).
* :class:`Scenario` -- the task: duration, step, initial state, EE target.
  The defaults are the paper's task.
* :class:`Limits` -- command and reference limits; a model's default is
  :func:`~amv_codegen.spec.limits.default_limits` (thrust within
  [0, 2 m_total g], tilt demands within 45 deg), which does not bind in the
  paper's case, reproduced exactly.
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

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Mapping

from amv_codegen.spec.gains import (
    GAIN_LAYOUT,
    ClikGains,
    GainEntry,
    Gains,
    JointGains,
    RollPitchGains,
    XYGains,
    YawGains,
    ZGains,
    gains_from_dict,
    gains_to_toml,
)
from amv_codegen.spec.conditions import Conditions, conditions_from_dict
from amv_codegen.spec.model import MODEL_SECTIONS, URDF_KEYS
from amv_codegen.spec.limits import ControllerOptions, Limits, default_limits, limits_from_dict, options_from_dict
from amv_codegen.spec.scenario import Scenario, scenario_from_dict
from amv_codegen.spec.events import PayloadEvent, events_from_list
from amv_codegen.spec.trajectory import Trajectory, trajectory_from_dict
from amv_codegen.spec.validate import ConfigError, SpecError, check, per_joint
from amv_codegen.spec.files import InputFileError, read_input

__all__ = [
    "ConfigError",
    "SpecError",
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
    "Conditions",
    "gains_from_dict",
    "scenario_from_dict",
    "limits_from_dict",
    "default_limits",
    "options_from_dict",
    "config_from_dict",
    "config_from_spec",
    "load_config",
    "load_gains",
    "gains_to_toml",
]


# a model file is also a scenario file: its vehicle sections (URDF references and locks included) are ignored here
_MODEL_SECTIONS = MODEL_SECTIONS | set(URDF_KEYS) | {"lock"}
_SIM_SECTIONS = ("scenario", "gains", "limits", "controller", "wind", "drag", "sensing", "motor", "fault", "trajectory",
                 "event")




@dataclass(frozen=True)
class SimConfig:
    """Scenario, gains, limits and options together.

    Attributes
    ----------
    scenario : Scenario
    gains : Gains
    limits : Limits
    options : ControllerOptions
    conditions : Conditions
        ``[wind]``, ``[drag]``, ``[sensing]``, ``[[fault]]`` (docs/conditions.md); default the ideal loop.
    trajectory : Trajectory or None
        The ``[trajectory]`` table (:mod:`amv_codegen.spec.trajectory`): the EE reference as a
        function of time in place of the scenario's set point; ``None``: the set point.
    events : tuple of PayloadEvent
        The ``[[event]]`` tables (:mod:`amv_codegen.spec.events`): payload grasps and releases.
    source : str or None
        The file the sections came from.
    """

    scenario: Scenario = field(default_factory=Scenario)
    gains: Gains = field(default_factory=Gains)
    limits: Limits = field(default_factory=Limits)
    options: ControllerOptions = field(default_factory=ControllerOptions)
    conditions: Conditions = field(default_factory=Conditions)
    trajectory: Trajectory | None = field(default=None, compare=False)  # holds arrays: not compared
    events: tuple[PayloadEvent, ...] = ()
    #: the file the sections were read from (errors found later, e.g. against the model, name it)
    source: str | None = field(default=None, compare=False)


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
    data = check.table(source, "", data)
    for k in data:
        if k not in _SIM_SECTIONS and k not in _MODEL_SECTIONS:
            raise ConfigError(
                source, k, data[k], f"unknown section (allowed: {', '.join(_SIM_SECTIONS)}; model sections are ignored)"
            )
    if "trajectory" in data:  # a relative CSV path is taken from the file's directory
        base_dir = Path(source).parent if source is not None else None
        trajectory = trajectory_from_dict(data["trajectory"], source=source, base_dir=base_dir)
    else:
        trajectory = base.trajectory
    return SimConfig(
        scenario=scenario_from_dict(data.get("scenario", {}), source=source, base=base.scenario),
        gains=gains_from_dict(data.get("gains", {}), source=source, base=base.gains),
        limits=limits_from_dict(data.get("limits", {}), source=source, base=base.limits),
        options=options_from_dict(data.get("controller", {}), source=source, base=base.options),
        conditions=conditions_from_dict(data, source=source, base=base.conditions),
        trajectory=trajectory,
        events=events_from_list(data["event"], source=source) if "event" in data else base.events,
    )


def config_from_spec(spec, *, base: SimConfig | None = None) -> SimConfig:
    """The simulator sections of a model (``ModelSpec.extra``) over the paper's defaults.

    Parameters
    ----------
    spec : amv_codegen.spec.model.ModelSpec
    base : SimConfig, optional
        Default: the paper's scenario and gains with the model's default limits
        (:func:`~amv_codegen.spec.limits.default_limits` of its total mass and gravity).

    Raises
    ------
    ConfigError
        Names ``spec.source`` as the file.
    """
    if base is None:
        base = SimConfig(limits=default_limits(spec.total_mass, spec.gravity))
    return replace(config_from_dict(dict(spec.extra), source=spec.source, base=base), source=str(spec.source))


def _read_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        raw = read_input(path, field="<file>")  # a regular file of at most TEXT_FILE_LIMIT bytes
    except InputFileError as exc:
        raise ConfigError(path, "<file>", str(path), exc.problem) from None
    except OSError as exc:
        raise ConfigError(path, "<file>", str(path), f"cannot read: {exc.strerror}") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except RecursionError:  # tomllib recurses per nesting level
        raise ConfigError(path, "<toml>", path.name, "not valid TOML: arrays or tables nested too deeply") from None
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
    def is_table(v):  # a table or an array of tables ([[fault]])
        return isinstance(v, dict) or (isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v))

    if data and not any(is_table(v) for v in data.values()) and not any(k in data for k in _MODEL_SECTIONS):
        data = {"scenario": data}
    cfg = config_from_dict(data, source=path, base=base)
    if "scenario" in data and "name" not in data["scenario"]:
        cfg = replace(cfg, scenario=replace(cfg.scenario, name=Path(path).stem))
    return replace(cfg, source=str(path))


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


