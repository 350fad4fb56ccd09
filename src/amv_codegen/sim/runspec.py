"""One run's specification, resolved and validated once: :class:`RunSpec`.

Everything a closed-loop run needs besides the backend: the model, the configuration (gains, limits,
controller options, real conditions), the scenario after its overrides (duration, integration step,
integrator, the target it records), the target or the trajectory sampled at the control instants, the
payload events placed on their periods, the actuation (the plant, :mod:`amv_codegen.sim.plants`) and the
initial state.  :func:`build_run_spec` turns the keyword arguments of :func:`amv_codegen.sim.run` (files,
mappings, objects) into one, with every check and its one-line :class:`~amv_codegen.spec.config.ConfigError`;
:func:`~amv_codegen.sim.run`, :func:`~amv_codegen.sim.run_batch` (one per scenario, the shared settings
resolved once), :func:`~amv_codegen.sim.compiled_loop.run_compiled` and the sweep chunks consume it.  The
functions it is built from (``resolve_config``, ``override``, ``resolve_target``, ...) are the one
implementation of each check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping

import numpy as np

from amv_codegen.contract import layouts
from amv_codegen.contract.constants import MAX_MEASURED_RATE, MAX_RUN_LOG_BYTES
from amv_codegen.laws.hierarchy import Target
from amv_codegen.laws.rotations import (freeflyer_from_zyx, matrix_to_euler_zyx, matrix_to_quaternion,
                                        quaternion_to_matrix, zyx_from_freeflyer)
from amv_codegen.runtime.model import load_model
from amv_codegen.spec.conditions import Conditions, conditions_from_dict
from amv_codegen.spec.config import (ConfigError, ControllerOptions, Gains, Limits, Scenario, SimConfig, config_from_spec,
                                     gains_from_dict, limits_from_dict, load_config, load_gains, options_from_dict)
from amv_codegen.spec.events import PayloadEvent, events_from_list
from amv_codegen.spec.scenario import MAX_POSITION, check_pose_target
from amv_codegen.spec.trajectory import Trajectory, load_trajectory, trajectory_from_dict

__all__ = ["RunSpec", "build_run_spec", "resolve_config", "resolve_conditions", "override", "resolve_target",
           "initial_state", "resolve_trajectory", "event_periods", "sample_reference", "check_log_size",
           "check_per_joint", "resolve_actuation", "resolve_coordinates", "initial_freeflyer_state", "PLANT_NAMES",
           "COORDINATES"]

#: The actuations a run may fly, each a plant (:data:`amv_codegen.contract.layouts.PLANTS`).
PLANT_NAMES = tuple(name for name, _, _ in layouts.PLANTS)

#: The base coordinates a plant may integrate (``[base] coordinates``, ``run(coordinates=...)``).
COORDINATES = ("zyx", "freeflyer")


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run, resolved and validated (:func:`build_run_spec`).

    Attributes
    ----------
    model : Model
        The runtime model flown (its payload and inertial parameters included).
    config : SimConfig
        Gains, limits, controller options, real conditions (``config.conditions``); its scenario is the
        file's (``scenario`` is the one flown).
    scenario : Scenario
        After the overrides: duration (s), integration step ``dt`` (s), integrator, ``control_every``;
        records the target flown.
    target : Target
        The set point (a trajectory's run keeps it for the record; ``reference`` is flown).
    chi0, dchi0 : numpy.ndarray, shape (6 + n,)
        The initial state (m, rad; m/s, rad/s).
    source : str
        What the file errors name: the scenario file, the model file of its sections or ``<arguments>``.
    trajectory : Trajectory or None
        A time-varying EE reference (its specification).
    reference : tuple of numpy.ndarray or None
        ``(x_ed, dx_ed)``, shape (N, 6) each: the trajectory sampled at ``k Tc`` (eq. (10)'s target and
        feed-forward of period ``k``).
    events : tuple of (int, PayloadEvent)
        The payload events and the control period each acts from.
    actuation : str
        The plant flown: ``"ideal"`` or ``"rotors"`` (:data:`PLANT_NAMES`).
    coordinates : str
        The base coordinates the plant integrates (:data:`COORDINATES`): ``"zyx"`` (the paper's: ``chi``,
        ``dchi``) or ``"freeflyer"`` (``(q, v)`` on SE(3) x R^n, Pinocchio's FreeFlyer; the controller
        measures the ZYX view of it).
    q0, v0 : numpy.ndarray or None
        With ``"freeflyer"``: the initial ``q`` (7 + n: position, quaternion ``[qx, qy, qz, qw]``, joints)
        and ``v`` (6 + n: body twist, joint rates); ``chi0, dchi0`` are their ZYX view.  None with ``"zyx"``.
    """

    model: object
    config: SimConfig
    scenario: Scenario
    target: Target
    chi0: np.ndarray
    dchi0: np.ndarray
    source: str
    trajectory: Trajectory | None = None
    reference: tuple | None = None
    events: tuple = ()
    actuation: str = "ideal"
    coordinates: str = "zyx"
    q0: np.ndarray | None = None
    v0: np.ndarray | None = None

    def __post_init__(self):
        if self.actuation not in PLANT_NAMES:
            raise ConfigError("<arguments>", "actuation", self.actuation, f"expected one of {', '.join(PLANT_NAMES)}")
        if self.coordinates not in COORDINATES:
            raise ConfigError("<arguments>", "coordinates", self.coordinates, f"expected one of {', '.join(COORDINATES)}")
        n = int(self.model.n_joints)
        for name in ("chi0", "dchi0"):
            if np.shape(getattr(self, name)) != (6 + n,):
                raise ValueError(f"RunSpec.{name}: expected shape ({6 + n},), got {np.shape(getattr(self, name))}")
        if self.coordinates == "freeflyer":
            if np.shape(self.q0) != (7 + n,) or np.shape(self.v0) != (6 + n,):
                raise ValueError(f"RunSpec: a free-flyer run needs q0 ({7 + n},) and v0 ({6 + n},)")

    @property
    def conditions(self) -> Conditions:
        """The run's wind, drag, sensing and faults (docs/conditions.md)."""
        return self.config.conditions

    @property
    def n_periods(self) -> int:
        """Control periods (log rows) of the run."""
        return self.scenario.n_periods

    @property
    def control_period(self) -> float:
        """``Tc = control_every * dt``, s."""
        return self.scenario.control_period

    @property
    def integrator(self) -> str:
        return self.scenario.integrator


def resolve_actuation(model, actuation) -> str:
    """The plant of ``actuation`` on ``model`` (None: ``"rotors"`` when the model has ``[[rotor]]`` tables)."""
    nr = int(getattr(model, "rotor_count", 0))
    if actuation is None:
        actuation = "rotors" if nr else "ideal"
    if actuation not in ("rotors", "ideal"):
        raise ConfigError("<arguments>", "actuation", actuation, "expected 'rotors' or 'ideal'")
    if actuation == "rotors" and not nr:
        raise ConfigError("<arguments>", "actuation", actuation,
                          f"model {model.name!r} has no [[rotor]] tables: use 'ideal'")
    return actuation


def resolve_coordinates(model, coordinates) -> str:
    """The base coordinates a run of ``model`` integrates: ``coordinates``, or the model file's ``[base] coordinates``.

    ``"freeflyer"`` needs the model's free-flyer kernels (``model.freeflyer``, derived since issue 25).
    """
    if coordinates is None:
        coordinates = getattr(getattr(model.spec, "base", None), "coordinates", "zyx")
    if coordinates not in COORDINATES:
        raise ConfigError("<arguments>", "coordinates", coordinates, f"expected one of {', '.join(repr(c) for c in COORDINATES)}")
    if coordinates == "freeflyer" and getattr(model, "freeflyer", None) is None:
        raise ConfigError("<arguments>", "coordinates", coordinates,
                          f"model {model.name!r} has no free-flyer kernels (generated before issue 25): run make derive")
    return coordinates


def build_run_spec(scenario=None, *, model=None, duration: float | None = None, dt: float | None = None,
                   integrator: str | None = None, target=None, trajectory=None, events=None, gains=None,
                   limits: Limits | None = None, options: ControllerOptions | None = None,
                   actuation: str | None = None, conditions=None, coordinates: str | None = None) -> RunSpec:
    """The :class:`RunSpec` of :func:`amv_codegen.sim.run`'s arguments (see there), every check done.

    Raises
    ------
    ConfigError
        Invalid scenario, gains, limits, options, overrides, trajectory, events or actuation (one line
        naming the file, the field and the value).
    """
    if model is None or isinstance(model, (str, Path)):
        model = load_model(model)
    cfg = resolve_conditions(resolve_config(model, scenario, gains, limits, options), conditions)
    scn = override(cfg.scenario, duration=duration, dt=dt, integrator=integrator)
    traj = resolve_trajectory(trajectory, cfg)
    if traj is not None and target is not None:
        raise ConfigError("<arguments>", "target", target, "give a target or a trajectory, not both")
    tgt = resolve_target(scn, target)
    if target is not None:  # the scenario records what was run
        scn = replace(scn, ee_position_desired=tgt.position, ee_euler_desired=tgt.euler)
    n = int(model.n_joints)
    # the file errors found against the model name: the scenario file (or the model file of its sections)
    src = cfg.source if cfg.source is not None else "<arguments>"
    coords = resolve_coordinates(model, coordinates)
    chi, dchi = initial_state(scn, n, src, coordinates=coords)
    q0 = v0 = None
    if coords == "freeflyer":
        q0, v0 = initial_freeflyer_state(scn, chi, dchi)
        chi, dchi = zyx_from_freeflyer(q0, v0)
    check_per_joint(cfg, n, src)
    # a trajectory holds its samples (x_ed, dx_ed) and, in C, their packed copy: two reference rows per period
    ref_bytes = 0 if traj is None else 2 * layouts.reference_layout().size * 8
    check_log_size(scn, n, "<arguments>" if duration is not None or dt is not None else src, extra_row_bytes=ref_bytes)
    reference = None if traj is None else sample_reference(traj, scn)
    if coords == "freeflyer" and cfg.conditions.effective:
        raise ConfigError(src if conditions is None else "<arguments>", "conditions", "wind/drag/sensing/fault",
                          "real conditions are not flown on the free-flyer base yet: use coordinates='zyx'")
    evs = cfg.events if events is None else events_from_list(
        events if isinstance(events, (list, tuple, Mapping)) else list(events), source="<arguments>")
    return RunSpec(model=model, config=cfg, scenario=scn, target=tgt, chi0=chi, dchi0=dchi, source=src,
                   trajectory=traj, reference=reference, events=tuple(event_periods(evs, scn)),
                   actuation=resolve_actuation(model, actuation), coordinates=coords, q0=q0, v0=v0)


# --------------------------------------------------------------------------- the checks, one home each


def resolve_config(model, scenario, gains, limits, options) -> SimConfig:
    base = config_from_spec(model.spec)
    if scenario is None:
        cfg = base
    elif isinstance(scenario, SimConfig):
        cfg = scenario
    elif isinstance(scenario, Scenario):
        cfg = replace(base, scenario=scenario, source="<arguments>")
    elif isinstance(scenario, (str, Path)):
        cfg = load_config(scenario, base=base)
    else:
        raise ConfigError(None, "scenario", scenario, "expected None, a Scenario, a SimConfig or a scenario file path")
    if gains is not None:
        if isinstance(gains, (str, Path)):
            gains = load_gains(gains, base=cfg.gains)
        elif isinstance(gains, Mapping):  # {"z": {"kp": 12}}: the [gains] table's shape, over the defaults
            gains = gains_from_dict(gains, source="<arguments>", base=cfg.gains)
        elif not isinstance(gains, Gains):
            raise ConfigError(None, "gains", gains, "expected a Gains, a mapping like {'z': {'kp': 12}} or a gains file path")
        cfg = replace(cfg, gains=gains)
    if limits is not None:
        if isinstance(limits, Mapping):  # {"tilt": 0.3, "thrust": False}: the [limits] table, over the model's
            limits = limits_from_dict(limits, source="<arguments>", base=cfg.limits)
        elif not isinstance(limits, Limits):
            raise ConfigError(None, "limits", limits, "expected a Limits or a mapping like {'tilt': 0.3}")
        cfg = replace(cfg, limits=limits)
    if options is not None:
        if isinstance(options, Mapping):  # the [controller] table, over the model's
            options = options_from_dict(options, source="<arguments>", base=cfg.options)
        elif not isinstance(options, ControllerOptions):
            raise ConfigError(None, "options", options, "expected a ControllerOptions or a mapping like {'gravity_compensation': True}")
        cfg = replace(cfg, options=options)
    return cfg


def resolve_conditions(cfg: SimConfig, conditions) -> SimConfig:
    """``conditions``: a Conditions, or a mapping of the scenario file's shape ({"wind": {...}, "fault": [...]})."""
    if conditions is None:
        return cfg
    if isinstance(conditions, Mapping):
        allowed = ("wind", "drag", "sensing", "motor", "fault")
        for k in conditions:
            if k not in allowed:
                raise ConfigError("<arguments>", f"conditions.{k}", conditions[k], f"unknown section (allowed: {', '.join(allowed)})")
        conditions = conditions_from_dict(conditions, source="<arguments>", base=cfg.conditions)
    elif not isinstance(conditions, Conditions):
        raise ConfigError("<arguments>", "conditions", conditions,
                          "expected a Conditions or a mapping like {'wind': {'kind': 'constant', 'velocity': [3, 0, 0]}}")
    return replace(cfg, conditions=conditions)


def override(scn: Scenario, **kw) -> Scenario:
    kw = {k: v for k, v in kw.items() if v is not None}
    if not kw:
        return scn
    try:
        return replace(scn, **kw)
    except ConfigError as exc:
        raise ConfigError("<arguments>", exc.field, exc.value, exc.problem) from None


def resolve_target(scn: Scenario, target) -> Target:
    """The run's target (the scenario's, or ``target``: 3 or 6 numbers or a Target), checked like a scenario's."""
    if target is None:
        return Target(scn.ee_position_desired, scn.ee_euler_desired)
    if isinstance(target, Target):
        arr = np.concatenate((np.asarray(target.x_ed, dtype=float), [] if target.rate is None else target.rate))
        if not np.all(np.isfinite(arr)):
            raise ConfigError("<arguments>", "target", target, "expected finite numbers")
        tgt = target
    else:
        arr = np.asarray(target, dtype=float).reshape(-1)
        if arr.size not in (3, 6) or not np.all(np.isfinite(arr)):
            raise ConfigError("<arguments>", "target", target, "expected 3 (x y z) or 6 (x y z yaw pitch roll) finite numbers")
        tgt = Target(arr, scn.ee_euler_desired) if arr.size == 3 else Target(arr[:3], arr[3:])
    check_pose_target("<arguments>", "target", tgt.position, tgt.euler)
    if tgt.rate is not None and any(abs(v) > MAX_MEASURED_RATE for v in tgt.rate):
        raise ConfigError("<arguments>", "target", list(tgt.rate),
                          f"target rates must be within +-{MAX_MEASURED_RATE:g} (m/s, rad/s)")
    return tgt


def initial_state(scn: Scenario, n: int, src, *, coordinates: str = "zyx"):
    """``(chi0, dchi0)``, shape (6 + n,) each: the scenario's initial state in ZYX coordinates.

    The attitude is ``base_euler0``, or the ZYX angles of ``base_quaternion0`` / ``base_rotation0``.  The ZYX
    plant (``coordinates = "zyx"``) refuses an initial pitch within 1e-6 rad of +-90 deg (the Euler-rate
    map is singular there) and a tilt of 90 deg or more; the free-flyer plant takes any attitude.
    """
    q0 = np.zeros(n) if scn.q0 is None else np.asarray(scn.q0, dtype=float)
    if q0.shape != (n,):
        raise ConfigError(src, "scenario.q0", list(scn.q0), f"expected {n} joint values (the model has {n} joints)")
    R0 = scn.base_attitude0
    eta = np.asarray(scn.base_euler0, dtype=float) if R0 is None else matrix_to_euler_zyx(R0)
    chi0 = np.concatenate((scn.base_position0, eta, q0))
    dchi0 = np.zeros(6 + n) if scn.dchi0 is None else np.asarray(scn.dchi0, dtype=float)
    if dchi0.shape != (6 + n,):
        raise ConfigError(src, "scenario.dchi0", list(scn.dchi0), f"expected {6 + n} values (6 + n joints)")
    if coordinates == "zyx":
        field = ("scenario.base_euler0" if R0 is None else
                 "scenario.base_rotation0" if scn.base_rotation0 is not None else "scenario.base_quaternion0")
        given = (list(scn.base_euler0) if R0 is None else
                 [list(r) for r in scn.base_rotation0] if scn.base_rotation0 is not None else list(scn.base_quaternion0))
        if abs(abs(chi0[4]) - 0.5 * math.pi) <= 1e-6:
            raise ConfigError(src, field, given, "an initial pitch of +-90 deg is singular in ZYX coordinates: "
                                                 'use [base] coordinates = "freeflyer" (or --coordinates freeflyer)')
        if math.cos(chi0[4]) * math.cos(chi0[5]) <= 0.0:
            raise ConfigError(src, field, given, "initial tilt must be below 90 deg in ZYX coordinates "
                                                 '(the free-flyer plant, [base] coordinates = "freeflyer", takes any)')
    return chi0, dchi0


def initial_freeflyer_state(scn: Scenario, chi0: np.ndarray, dchi0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(q0, v0)`` of the free-flyer plant: the attitude as given (a quaternion or a matrix exactly, else that of
    the Euler angles), ``v0 = [R^T dp; W(theta, phi) deta; dq]`` from the scenario's rates ``dchi0``."""
    q0, v0 = freeflyer_from_zyx(chi0, dchi0)
    if scn.base_quaternion0 is not None:
        quat = np.asarray(scn.base_quaternion0, dtype=float)
        q0[3:7] = quat  # as given (the Euler angles' quaternion may differ in sign and by rounding)
        v0[:3] = quaternion_to_matrix(quat).T @ dchi0[:3]
    elif scn.base_rotation0 is not None:
        q0[3:7] = matrix_to_quaternion(np.asarray(scn.base_rotation0, dtype=float))
    return q0, v0


def resolve_trajectory(trajectory, cfg: SimConfig) -> Trajectory | None:
    """The run's trajectory: ``trajectory`` (a Trajectory, a ``[trajectory]`` mapping, or a CSV/TOML path) or the config's."""
    if trajectory is None:
        return cfg.trajectory
    if isinstance(trajectory, Trajectory):
        return trajectory
    if isinstance(trajectory, Mapping):
        return trajectory_from_dict(trajectory, source="<arguments>")
    if isinstance(trajectory, (str, Path)):
        return load_trajectory(trajectory)
    raise ConfigError("<arguments>", "trajectory", trajectory,
                      "expected a Trajectory, a mapping of the [trajectory] table, or a CSV or TOML file path")


def event_periods(events, scn: Scenario) -> list[tuple[int, PayloadEvent]]:
    """``(k, event)``: the first control period ``k`` with ``k Tc >= t`` of each event within the run."""
    out = []
    for ev in events:
        k = int(math.ceil(ev.t / scn.control_period - 1e-9))
        if k < scn.n_periods:
            out.append((max(k, 0), ev))
    for (k1, a), (k2, b) in zip(out, out[1:]):
        if k1 == k2:
            raise ConfigError(b.source or "<arguments>", "event.t", b.t,
                              f"in the same control period as the event at t = {a.t:g} s")
    return out


def sample_reference(traj: Trajectory, scn: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``(x_ed, dx_ed)`` at the control instants ``k Tc``, shape (N, 6) each, checked like a target."""
    x, dx = traj.sample(np.arange(scn.n_periods) * scn.control_period)
    src = traj.source if traj.source is not None else "<arguments>"
    # one cheap pass when all is well (NaN fails every comparison); the row is looked for only on failure
    ok = (np.abs(x).max(initial=0.0) <= MAX_POSITION and np.abs(x[:, 4]).max(initial=0.0) < 0.5 * math.pi
          and np.abs(dx).max(initial=0.0) <= MAX_MEASURED_RATE)
    if not ok:
        bad = ~np.all(np.abs(x) <= MAX_POSITION, axis=1) | ~(np.abs(x[:, 4]) < 0.5 * math.pi) \
            | ~np.all(np.abs(dx) <= MAX_MEASURED_RATE, axis=1)
        k = int(np.flatnonzero(bad)[0])
        raise ConfigError(src, "trajectory", [*x[k], *dx[k]],
                          f"the reference at t = {k * scn.control_period:g} s is not a valid target (finite, |position| "
                          f"<= {MAX_POSITION:g} m, |yaw|, |roll| <= {MAX_POSITION:g} rad, |pitch| < pi/2, "
                          f"|rate| <= {MAX_MEASURED_RATE:g})")
    return x, dx


def check_log_size(scn: Scenario, n: int, src, *, extra_row_bytes: int = 0) -> None:
    """Refuse, before allocating, a run whose full-rate log exceeds :data:`~amv_codegen.contract.constants.MAX_RUN_LOG_BYTES`.

    ``extra_row_bytes``: what else the run holds per control period (a trajectory's reference array).
    """
    row = layouts.log_row_bytes(n) + extra_row_bytes
    need = row * float(scn.n_periods)
    if need > MAX_RUN_LOG_BYTES:
        raise ConfigError(src, "scenario.duration", scn.duration,
                          f"the run's log would take {need / 2**30:.3g} GiB ({row} B per control period; limit "
                          f"{MAX_RUN_LOG_BYTES / 2**30:g} GiB): shorten the run or raise control_every")


def check_per_joint(cfg: SimConfig, n: int, src) -> None:
    """Per-joint gains and limits must have one value per joint of the model."""
    items = [(f"gains.joint.{k}", getattr(cfg.gains.joint, k)) for k in ("kp", "kp1", "kd")]
    items.append(("limits.joint_torque", cfg.limits.joint_torque))
    for name, v in items:
        if isinstance(v, tuple) and len(v) != n:
            raise ConfigError(src, name, list(v), f"expected a number or {n} values (one per joint of the model)")
    jp = cfg.limits.joint_position
    if jp is not None and isinstance(jp[0], tuple) and len(jp) != n:
        raise ConfigError(src, "limits.joint_position", [list(p) for p in jp],
                          f"expected [lower, upper] or {n} such pairs (one per joint of the model)")
