"""The reference of the model file: every section and key with its type, unit, default and range.

``docs/model-file.md`` is :func:`markdown` (``make docs`` writes it; ``tests/test_model_file_reference.py``
fails when it is stale, and when a key the validators accept is missing here or a key listed here is
not accepted).  Defaults of the simulator sections are read from the dataclasses themselves, so they
cannot drift from the code.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields

from amv_codegen.spec import events, integrators, trajectory
from amv_codegen.spec import model as model_spec
from amv_codegen.spec.conditions import (FAULT_KINDS, FAULT_POINTS, MAX_DRYDEN_ALTITUDE, MAX_MOTOR_TIME_CONSTANT,
                                         MIN_DRYDEN_ALTITUDE, SENSING_CHANNELS, WIND_KINDS, Drag, Fault, Motor,
                                         Sensing, Wind)
from amv_codegen.spec.gains import GAIN_LAYOUT, Gains
from amv_codegen.spec.limits import CONTROLLER_OPTIONS, DEFAULT_THRUST_TO_WEIGHT, DEFAULT_TILT, OPTION_KINDS, Limits
from amv_codegen.spec.scenario import MAX_POSITION, Scenario

__all__ = ["Key", "SECTIONS", "markdown"]

_NO_DEFAULT = "required"


@dataclass(frozen=True)
class Key:
    """One key of a model-file section."""

    name: str
    type: str
    unit: str
    default: str
    allowed: str
    doc: str


def _fmt(value) -> str:
    """A default as TOML would spell it."""
    if value is None:
        return "off"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return repr(float(value)) if isinstance(value, float) else repr(value)


def _default(cls, name: str) -> str:
    f = next(f for f in fields(cls) if f.name == name)
    if f.default is not MISSING:
        return _fmt(f.default)
    return _fmt(f.default_factory()) if f.default_factory is not MISSING else _NO_DEFAULT


L = model_spec.MAX_LENGTH
_POS = f"each within +-{MAX_POSITION:g} m"

#: section -> (what it is, its keys); the order of the document
SECTIONS: dict[str, tuple[str, tuple[Key, ...]]] = {
    "(top level)": ("The file's own keys and its sections.", (
        Key("name", "string", "", "the file stem, made valid",
            f"ASCII letters/digits in runs joined by single '_' or '-', starting with a letter, "
            f"<= {model_spec.MAX_NAME_LENGTH} characters",
            "the model's name; it becomes part of every C symbol (`amv_<name>_...`, '-' written as '__')"),
        Key("base", "table", "", _NO_DEFAULT, "", "the floating base (frame B)"),
        Key("joint", "array of tables", "", "none (no arm)", f"at most {model_spec.MAX_JOINTS}",
            "the arm's joints, a serial chain from `base`"),
        Key("link", "array of tables", "", "none", "one per joint child", "the arm's links"),
        Key("end_effector", "table", "", _NO_DEFAULT, "", "the end-effector frame E"),
        Key("environment", "table", "", "defaults below", "", "gravity"),
        Key("actuator", "table", "", 'kind = "ideal"', "", "what the commands act through"),
        Key("rotor", "array of tables", "", "none (the ideal wrench drives the plant)",
            f"at least `[actuator] min_rotors` (default {model_spec.DEFAULT_MIN_ROTORS})",
            "the vehicle's rotors: geometry, limits, motor lag (docs/rotors.md)"),
        Key("scenario", "table", "", "the paper's task", "", "the simulated task"),
        Key("gains", "table", "", "the paper's gains", "", "the controller gains"),
        Key("limits", "table", "", "thrust and tilt on", "", "command and reference limits"),
        Key("controller", "table", "", "defaults below", "", "choices the paper leaves open"),
        Key("wind", "table", "", "none (still air)", "", "the air's velocity (docs/conditions.md)"),
        Key("drag", "table", "", "none", "", "quadratic parasitic drag of the base and the links, rotor drag"),
        Key("sensing", "table", "", "the true state", "", "what the controller measures: noise, delay, quantisation"),
        Key("motor", "table", "", "the [[rotor]] tables'", "rotor actuation",
            "the rotor plant's motors as flown: their time constant (docs/conditions.md)"),
        Key("fault", "array of tables", "", "none", "", "events: external force or impulse on the base or the end effector, joint lock, "
            "joint torque limit, rotor loss"),
        Key("trajectory", "table", "", "none (the scenario's set point)", "",
            "a time-varying end-effector reference (`spec/trajectory.py`)"),
        Key("event", "array of tables", "", "none", "one control period apart at least",
            "payload grasps and releases (`spec/events.py`)"),
    )),
    "base": ("The floating base; frame B at its reference point (x forward, z up).", (
        Key("mass", "number", "kg", _NO_DEFAULT, f"(0, {model_spec.MAX_MASS:g}]", "base mass"),
        Key("inertia", "3 or 6 numbers", "kg m^2", _NO_DEFAULT,
            f"principal moments [ixx, iyy, izz] or [ixx, iyy, izz, ixy, ixz, iyz]; positive definite, "
            f"I1 + I2 >= I3, entries within +-{model_spec.MAX_INERTIA:g}", "inertia about the base's centre of mass, in B"),
        Key("com", "3 numbers", "m", "[0.0, 0.0, 0.0]", f"each within +-{L:g} m",
            "the base's centre of mass in B (0: B is at the CoM, as in the paper)"),
        Key("coordinates", "string", "", '"zyx"', '"zyx" or "freeflyer"',
            "the base coordinates the plant integrates by default: the paper's ZYX Euler angles and rates, or "
            "Pinocchio's free flyer (unit quaternion, body twist; docs/conventions.md); every model has the kernels of both"),
    )),
    "joint": ("One `[[joint]]` per arm joint (URDF-style); together a serial chain from `base`.", (
        Key("name", "string", "", _NO_DEFAULT, "non-empty", "joint name"),
        Key("type", "string", "", _NO_DEFAULT, " or ".join(f'"{t}"' for t in model_spec.JOINT_TYPES), "joint type"),
        Key("parent", "string", "", _NO_DEFAULT, '"base" or a link name', "the link it is attached to"),
        Key("child", "string", "", _NO_DEFAULT, "a link name", "the link it moves"),
        Key("origin_xyz", "3 numbers", "m", "[0.0, 0.0, 0.0]", f"each within +-{L:g} m",
            "joint frame origin in the parent frame"),
        Key("origin_rpy", "3 numbers", "rad", "[0.0, 0.0, 0.0]", "any", "joint frame orientation (roll, pitch, yaw)"),
        Key("axis", "3 numbers", "1", _NO_DEFAULT, "non-zero (normalised)", "motion axis in the joint frame"),
        Key("velocity_limit", "number", "rad/s (m/s prismatic)", "off", "> 0",
            "the URDF's `<limit velocity>`, recorded only: the controller has no joint-rate limit"),
    )),
    "link": ("One `[[link]]` per joint child.", (
        Key("name", "string", "", _NO_DEFAULT, "non-empty", "link name"),
        Key("mass", "number", "kg", _NO_DEFAULT, f"[0, {model_spec.MAX_MASS:g}]; 0 = massless (zero inertia), "
            "but some link it carries must have mass", "link mass"),
        Key("com", "3 numbers", "m", _NO_DEFAULT, f"each within +-{L:g} m", "centre of mass in the link frame"),
        Key("inertia", "6 numbers", "kg m^2", _NO_DEFAULT,
            "[ixx, iyy, izz, ixy, ixz, iyz] about the centre of mass; positive definite, I1 + I2 >= I3 (zero if massless)",
            "link inertia"),
    )),
    "end_effector": ("The end-effector frame E, fixed to the last link (or to `base` without an arm).", (
        Key("parent", "string", "", _NO_DEFAULT, "the last link of the chain, or \"base\"", "where E is fixed"),
        Key("origin_xyz", "3 numbers", "m", "[0.0, 0.0, 0.0]", f"each within +-{L:g} m", "E's origin in the parent frame"),
        Key("origin_rpy", "3 numbers", "rad", "[0.0, 0.0, 0.0]", "any", "E's orientation in the parent frame"),
    )),
    "environment": ("The world.", (
        Key("gravity", "number", "m/s^2", _fmt(model_spec.DEFAULT_GRAVITY), f"[0, {model_spec.MAX_GRAVITY:g}]",
            "gravitational acceleration, along -z of the world"),
    )),
    "actuator": ("The controller's command model: what its commands are and the body wrench they stand for "
                 "(`contract/actuators.py`). How the simulated plant produces them is the run's actuation "
                 "(`--actuation`, `sim.run(actuation=...)`): \"ideal\" applies the commanded wrench exactly, "
                 "\"rotors\" produces it with the `[[rotor]]` tables. A rotor vehicle keeps `kind = \"ideal\"`.", (
        Key("kind", "string", "", '"ideal"', '"ideal"', "the ideal wrench: the paper's thrust along +z_B, three body "
            "moments and the joint torques (eq. 9)"),
        Key("min_rotors", "integer", "1", str(model_spec.DEFAULT_MIN_ROTORS), ">= 1",
            "fewest `[[rotor]]` tables accepted (with rotors the [fz, mx, my, mz] rows of their wrench matrix must "
            "have rank 4 in any case, which needs at least 4 rotors: a value below 4 relaxes nothing)"),
    )),
    "rotor": ("One `[[rotor]]` per rotor. With rotors the simulator flies them by default (the rotor actuation, "
              "`--actuation rotors`; `--actuation ideal` applies the commanded wrench instead): "
              "the controller's [thrust, tau_x, tau_y, tau_z] is allocated to rotor thrusts, saturated, lagged and "
              "applied (docs/rotors.md). Column i of the wrench matrix W is [axis; position x axis + s kappa axis], "
              "s = -1 for \"ccw\", +1 for \"cw\". In a model file with `urdf = ...`, `link = \"NAME\"` "
              "instead of `position` places the rotor at that link's frame (fixed to the base): position = its origin "
              "in B, axis = its z axis unless given.", (
        Key("position", "3 numbers", "m", _NO_DEFAULT, f"each within +-{L:g} m", "rotor centre in B"),
        Key("axis", "3 numbers", "1", "[0.0, 0.0, 1.0]", "non-zero (normalised); not all in the x-y plane of B",
            "thrust direction in B"),
        Key("spin", "string", "", _NO_DEFAULT, " or ".join(f'"{s}"' for s in model_spec.ROTOR_SPINS),
            "propeller rotation about `axis`; drag moment on the body -kappa f axis (ccw) or +kappa f axis (cw)"),
        Key("torque_to_thrust", "number", "m", _NO_DEFAULT, ">= 0", "kappa = c_m / c_f, drag moment per newton"),
        Key("thrust_min", "number", "N", "0.0", "[0, thrust_max)", "smallest thrust"),
        Key("thrust_max", "number", "N", _NO_DEFAULT, f"(0, {model_spec.MAX_ROTOR_THRUST:g}]", "largest thrust"),
        Key("time_constant", "number", "s", "0.0", f"[0, {model_spec.MAX_TIME_CONSTANT:g}]",
            "first-order motor lag on the thrust (0: none)"),
        Key("thrust_coefficient", "number", "N s^2/rad^2", "off", "> 0",
            "c_f of f = c_f omega^2, to report rotor speeds"),
    )),
    "scenario": ("The simulated task (defaults: the paper's task).", (
        Key("name", "string", "", _default(Scenario, "name"), "non-empty", "the run's label (run directory name)"),
        Key("duration", "number", "s", _default(Scenario, "duration"), "> 0", "simulated time"),
        Key("dt", "number", "s", _default(Scenario, "dt"), "> 0, dt * control_every <= duration", "integration step"),
        Key("control_every", "integer", "1", _default(Scenario, "control_every"), ">= 1",
            "integration steps per control period (the commands are held)"),
        Key("integrator", "string", "", _default(Scenario, "integrator"), ", ".join(f'"{n}"' for n in integrators.NAMES),
            "fixed-step integrator (`spec/integrators.py`)"),
        Key("base_position0", "3 numbers", "m", _default(Scenario, "base_position0"), _POS, "initial base position, world"),
        Key("base_euler0", "3 numbers", "rad", _default(Scenario, "base_euler0"), "initial tilt below 90 deg",
            "initial base ZYX angles (yaw, pitch, roll)"),
        Key("base_quaternion0", "4 numbers", "", "off", "non-zero, normalised; exclusive with base_euler0",
            "initial base attitude as a quaternion [qx, qy, qz, qw]"),
        Key("base_rotation0", "3 rows of 3 numbers", "", "off", "a rotation to 1e-6; exclusive with the others",
            "initial base attitude as a rotation matrix"),
        Key("q0", "numbers", "rad (m prismatic)", "zeros", "one per joint", "initial joint coordinates"),
        Key("dchi0", "numbers", "m/s, rad/s", "zeros", "6 + one per joint", "initial rates d(chi)/dt"),
        Key("ee_position_desired", "3 numbers", "m", _default(Scenario, "ee_position_desired"), _POS,
            "end-effector target position, world"),
        Key("ee_euler_desired", "3 numbers", "rad", _default(Scenario, "ee_euler_desired"),
            f"pitch in (-pi/2, pi/2); yaw, roll within +-{MAX_POSITION:g}", "end-effector target ZYX angles"),
    )),
    "gains": ("The gains of eq. (10)-(15), one sub-table per loop (`[gains.xy]`, ...); defaults: the paper's. "
              "Signs as published: yaw `kp = -3` is stabilizing because the yaw command acts as `tau_z = -U_yaw`; "
              "x-y `kp = [10, -10]` because the x channel gives the pitch demand and the y channel the roll demand "
              "(a positive roll tilts the thrust towards -y). Per-joint gains take one number or one per joint.",
              tuple(Key(f"{e.section}.{e.key}", "number" if e.size == 1 else ("numbers" if e.size == "nj"
                                                                                else f"{e.size} numbers"),
                        e.unit, _fmt(getattr(getattr(Gains(), e.section), e.key)), "clik.k > 0" if e.section == "clik"
                        else "finite", e.doc) for e in GAIN_LAYOUT)),
    "limits": ("Limits of commands and references. The thrust and tilt limits are on by default with values scaled "
               "to the vehicle (`default_limits` in `spec/limits.py`; they do not bind in the paper's scenario); the "
               "others are off unless given. Any key set to `false` turns that limit off. When a limit clips, the "
               "period is flagged `saturated`.", (
        Key("thrust", "[min, max] or false", "N", f"[0, {_fmt(DEFAULT_THRUST_TO_WEIGHT)} m_total g]", "min < max",
            "thrust range (m_total: base + arm mass)"),
        Key("body_moment", "number or 3 numbers", "N m", _default(Limits, "body_moment"), "> 0",
            "bound on |tau_x|, |tau_y|, |tau_z|"),
        Key("tilt", "number or false", "rad", f"{DEFAULT_TILT:.6g} (45 deg)", "(0, pi/2)",
            "bound on the roll and pitch demands of eq. (13)"),
        Key("joint_torque", "number or one per joint", "N m (N prismatic)", _default(Limits, "joint_torque"), "> 0",
            "bound on |tau_i|"),
        Key("joint_position", "[lower, upper] or one pair per joint", "rad (m prismatic)",
            _default(Limits, "joint_position"), "lower < upper", "range of the joint references q*"),
    )),
    "(URDF references)": ("A model file may take the vehicle, or its arm, from a URDF file (only `python -m derive` "
                          "reads URDF; the generated `model.toml` is the resolved model). The root link is the base, "
                          "frame B; the movable joints from it to the end-effector link are q; fixed joints and fixed "
                          "branches are merged into their parent body (Pinocchio's URDF semantics). `[scenario]`, "
                          "`[gains]`, `[limits]` (its keys win over the URDF's joint limits), `[controller]`, "
                          "`[environment]`, `[actuator]` and `name` are kept as written.", (
        Key("urdf", "string", "", "none", "a URDF file, relative to the model file; no [base], [[joint]], [[link]] beside it",
            "the whole vehicle from a URDF"),
        Key("arm.urdf", "string", "", "none", "a URDF file, relative to the model file; needs [base]",
            "an arm URDF whose root link is fixed to [base]"),
        Key("arm.mount_xyz", "3 numbers", "m", "[0.0, 0.0, 0.0]", "finite", "the arm root link's origin in B"),
        Key("arm.mount_rpy", "3 numbers", "rad", "[0.0, 0.0, 0.0]", "finite", "the arm root link's orientation in B"),
        Key("lock", "table of joint = number", "rad (m prismatic)", "none", "URDF joint names",
            "joints frozen at a value and merged (mimic, floating/planar at 0, branches off the chain)"),
        Key("end_effector.link", "string", "", "the one leaf of the chain", "a URDF link, fixed frames included",
            "the end-effector link; `end_effector.origin_xyz`/`origin_rpy` are then an offset from it"),
    )),
    "controller": ("Choices the paper leaves open (`spec/limits.py` `CONTROLLER_OPTIONS`).", tuple(
        Key(e.name, OPTION_KINDS[e.kind].toml_type, e.unit, _fmt(e.default), e.allowed,
            e.detail.replace("``", "`"))
        for e in CONTROLLER_OPTIONS)),
    "trajectory": ("A time-varying end-effector reference in place of the scenario's set point: eq. (10) with its "
                   "feed-forward `dx_ed`. Sampled at the control instants; before `start` (or the first row or "
                   "waypoint) and after the end the first or last pose is held with zero rate. Keys by `kind`: "
                   "`file`: `file`; `waypoints`: `[[trajectory.waypoint]]`; `circle`: `center`, `radius`, `period`, "
                   "`phase`, `plane`, `euler`, `start`, `turns`; `lissajous`: `center`, `amplitude`, `frequency`, "
                   "`phase`, `euler`, `start`, `duration`.", (
        Key("kind", "string", "", _NO_DEFAULT, ", ".join(f'"{k}"' for k in trajectory.KINDS), "the reference's form"),
        Key("feedforward", "boolean", "", "true", "true/false", "feed dx_ed into eq. (10) (false: zero rates)"),
        Key("file", "string", "", _NO_DEFAULT + " (file)", "a CSV path, relative to this file",
            "header `t,x,y,z,yaw,pitch,roll` (s, m, rad), optional `dx,dy,dz,dyaw,dpitch,droll`; the pose linear "
            "between rows, the rates those columns or the waypoint curve's through the rows"),
        Key("waypoint", "array of tables", "", _NO_DEFAULT + " (waypoints)", "times increasing",
            "`t` (s), `position` (3, m), `euler` (3, rad, default zeros); quintic (minimum-jerk) segments, at rest at "
            "the ends, zero acceleration at every waypoint"),
        Key("center", "3 numbers", "m", "[0.0, 0.0, 0.0]", _POS, "centre of the circle or the Lissajous curve"),
        Key("radius", "number", "m", _fmt(trajectory.CircleTrajectory.radius), "> 0", "circle radius"),
        Key("period", "number", "s", _fmt(trajectory.CircleTrajectory.period), "> 0", "time of one turn"),
        Key("phase", "number (circle) or 3 numbers", "rad", "0", "finite", "angle at `start`"),
        Key("plane", "string", "", '"xy"', ", ".join(f'"{k}"' for k in trajectory._PLANES),
            "the circle's plane (counter-clockwise about the third axis)"),
        Key("euler", "3 numbers", "rad", "[0.0, 0.0, 0.0]", "pitch in (-pi/2, pi/2)", "the fixed EE attitude (ZYX)"),
        Key("start", "number", "s", "0.0", ">= 0", "when the motion starts"),
        Key("turns", "number", "1", "forever", "> 0", "circle turns before it holds"),
        Key("amplitude", "3 numbers", "m", "[0.1, 0.1, 0.0]", ">= 0", "Lissajous amplitudes A_i"),
        Key("frequency", "3 numbers", "Hz", "[0.1, 0.2, 0.0]", ">= 0",
            "Lissajous frequencies f_i: p_i = c_i + A_i sin(2 pi f_i (t - start) + phase_i)"),
        Key("duration", "number", "s", "forever", "> 0", "Lissajous motion time before it holds"),
    )),
    "event": ("One `[[event]]` per payload change: from the first control period at or after `t` the plant carries "
              "a point mass at the end effector (its payload input), in both loops.", (
        Key("t", "number", "s", _NO_DEFAULT, ">= 0", "when it happens"),
        Key("payload_mass", "number", "kg", _NO_DEFAULT, f"[0, {events.MAX_PAYLOAD_MASS:g}]",
            "the payload from then on (0: a release)"),
        Key("payload_com", "3 numbers", "m", "[0.0, 0.0, 0.0]", "each within +-10 m", "its centre of mass in frame E"),
        Key("known", "boolean", "", "true", "true/false",
            "the controller's model-based parts (m_total g, the kdd loop solve, gravity compensation) use it too; "
            "false: only the plant changes (Python loop only)"),
    )),
    "wind": ("The air's velocity in the world frame, sampled at each control period's start and held over it "
             "(docs/conditions.md). A number where 3 numbers are asked is the same on every axis. Every default "
             "is off: without `[wind]` the run is the still-air run, bit for bit.", (
        Key("kind", "string", "", _default(Wind, "kind"), ", ".join(f'"{k}"' for k in WIND_KINDS), "the wind model"),
        Key("velocity", "3 numbers", "m/s", _default(Wind, "velocity"), "finite",
            "constant: the wind; sinusoid: its mean; dryden: the mean wind"),
        Key("amplitude", "3 numbers", "m/s", _default(Wind, "amplitude"), "finite",
            "sinusoid: w_i = velocity_i + amplitude_i sin(2 pi t / period_i + phase_i)"),
        Key("period", "3 numbers", "s", _default(Wind, "period"), "> 0", "sinusoid: period per axis"),
        Key("phase", "3 numbers", "rad", _default(Wind, "phase"), "finite", "sinusoid: phase per axis"),
        Key("intensity", "3 numbers", "m/s", _default(Wind, "intensity"), ">= 0",
            "dryden: turbulence intensities sigma_u, sigma_v, sigma_w (longitudinal along the mean wind's heading, "
            "lateral, vertical)"),
        Key("altitude", "number", "m", _default(Wind, "altitude"),
            f"dryden: [{MIN_DRYDEN_ALTITUDE:.4g}, {MAX_DRYDEN_ALTITUDE:.4g}] (10 to 1000 ft)",
            "height above ground: the MIL-F-8785C scale lengths L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (ft)"),
        Key("airspeed", "number", "m/s", "the mean wind's speed", "> 0",
            "dryden: speed at which the frozen turbulence passes the vehicle"),
        Key("seed", "integer", "", _default(Wind, "seed"), ">= 0", "dryden: seed of the white noise"),
        Key("file", "string", "", "off", "a CSV path (relative to the scenario file)",
            "file: rows t, wx, wy, wz (s, m/s), linearly interpolated, held beyond the ends"),
    )),
    "drag": ("Quadratic parasitic drag of the base, at B's origin: f_b = -|v| C v, C = diag(c_x, c_y, c_z), with v = R_b^T (dp_b/dt - "
             "wind) the base's velocity relative to the air in body axes (RotorPy's c_Dx, c_Dy, c_Dz).", (
        Key("coefficients", "number or 3 numbers", "N/(m/s)^2", _default(Drag, "coefficients"), ">= 0",
            "c_x, c_y, c_z along the body axes of B"),
        Key("rotor", "number", "N/(m/s)", _default(Drag, "rotor"), ">= 0; models with [[rotor]]",
            "rotor drag (H-force) of each rotor at its hub, RotorPy's, at hover speed: F_i = -rotor "
            "sqrt(f_i / f_h) (v_i - (v_i . a_i) a_i), v_i the hub's air-relative velocity (v_B + omega_B x p_i), "
            "a_i its axis, f_i its thrust, f_h the hover thrust (docs/conditions.md)"),
        Key("links", "number or numbers", "N/(m/s)^2", _default(Drag, "links"), ">= 0; one per arm link",
            "quadratic drag of each arm link at its centre of mass: F_i = -c_i |v_i| v_i, v_i its velocity "
            "relative to the air"),
    )),
    "sensing": ("What the controller measures: y_k = Q(x_(max(k - delay, 0)) + n_k) for x = [chi, dchi], n_k Gaussian "
                "(numpy default_rng(seed), one draw per control period), Q(y) = q floor(y / q + 1/2). The standard "
                "deviations take a number (every axis or joint) or one per axis or joint. With the paper's gains "
                "one period of delay already destabilises the wrist joint's loop.", (
        *(Key(name, "number or numbers", unit, _default(Sensing, name), ">= 0",
              f"standard deviation of the noise on {what}") for name, what, unit in SENSING_CHANNELS),
        *(Key(f"{name}_density", "number or numbers", f"{unit}/sqrt(Hz)", "off", f">= 0; not with `{name}`",
              f"noise density on {name}: the standard deviation is {name}_density / sqrt(T_control)")
          for name, what, unit in SENSING_CHANNELS),
        Key("delay", "integer", "control periods", _default(Sensing, "delay"), "[0, 1e6]",
            "the controller measures the state of `delay` periods earlier (the first state before that)"),
        Key("quantum", "table", "as the channel", "none", "keys: " + ", ".join(c for c, _, _ in SENSING_CHANNELS)
            + "; >= 0", "quantisation step of a channel (a number or one per axis), 0 = none"),
        Key("seed", "integer", "", _default(Sensing, "seed"), ">= 0", "seed of the noise"),
    )),
    "motor": ("The rotor plant's motors as flown, where they differ from the `[[rotor]]` tables (rotor actuation only; "
              "the controller is not told).", (
        Key("time_constant", "number", "s", "the [[rotor]] tables'", f"[0, {MAX_MOTOR_TIME_CONSTANT:g}]",
            "every rotor's first-order motor lag df/dt = (f_cmd - f) / time_constant in place of the tables' "
            "(0: no lag)"),
    )),
    "fault": ("One `[[fault]]` per event; an event starts with the first control period starting at or after `t`. "
              "Faults of the same joint or rotor that overlap: the smallest limit or effectiveness holds.", (
        Key("kind", "string", "", _default(Fault, "kind"), ", ".join(f'"{k}"' for k in FAULT_KINDS),
            "force: force and moment on the base at B's origin (world) from t for duration; impulse: delivered "
            "over the period starting at t; joint_lock: the joint stops at t (a plastic impulse) and stays; "
            "joint_torque_limit: the joint applies at most limit; rotor: the rotor produces effectiveness times "
            "its thrust (rotor actuation; the allocation is told only with known = true)"),
        Key("at", "string", "", _default(Fault, "at"), ", ".join(f'"{a}"' for a in FAULT_POINTS),
            "force, impulse: where they act: the base at B's origin, or the end effector at its origin (the "
            "moment on E; the arm's joints feel it through J_eb^T)"),
        Key("t", "number", "s", _default(Fault, "t"), ">= 0", "start"),
        Key("duration", "number", "s", "the rest of the run", "> 0", "force, joint_lock, joint_torque_limit, rotor: how long"),
        Key("force", "3 numbers", "N", _default(Fault, "force"), "finite", "force: the force (world)"),
        Key("moment", "3 numbers", "N m", _default(Fault, "moment"), "finite", "force: the moment (world)"),
        Key("impulse", "3 numbers", "N s", _default(Fault, "impulse"), "finite", "impulse: linear impulse (world)"),
        Key("angular_impulse", "3 numbers", "N m s", _default(Fault, "angular_impulse"), "finite",
            "impulse: angular impulse (world)"),
        Key("joint", "integer", "", _default(Fault, "joint"), "1 .. n", "joint_lock, joint_torque_limit: the arm joint"),
        Key("limit", "number", "N m (N prismatic)", _default(Fault, "limit"), ">= 0",
            "joint_torque_limit: the bound on |tau|"),
        Key("rotor", "integer", "", _default(Fault, "rotor"), "1 .. nr",
            "rotor: the rotor, in the order of the [[rotor]] tables (column rotor - 1 of rotor_thrust)"),
        Key("effectiveness", "number", "", _default(Fault, "effectiveness"), "[0, 1]",
            "rotor: the share of its thrust it still produces (0: stopped)"),
        Key("known", "boolean", "", _default(Fault, "known"), "true, false",
            "rotor: the controller is told (fault detection); the allocation re-solves with the remaining rotors, "
            "yaw given up first (docs/rotors.md)"),
        Key("detection_delay", "number", "s", _default(Fault, "detection_delay"), ">= 0; needs known = true",
            "rotor, known: the allocation is told this long after t (and after the fault's end)"),
    )),
}


def markdown() -> str:
    """``docs/model-file.md``: the sections and keys as tables, with an example."""
    out = ["# The model file (TOML)", "",
           "Generated from `src/amv_codegen/spec/reference.py` by `make docs`; do not edit. A test fails when it is",
           "stale or when it disagrees with what the validators accept. Units are SI; frames, angles and",
           "ordering are in `docs/conventions.md`. Every invalid value is refused with one line naming the file,",
           "the field and the value (exit status 2 from the command-line tools).", "",
           "The bundled example is `src/amv_codegen/models/pelican_2dof.toml`.", ""]
    for section, (what, keys) in SECTIONS.items():
        title = section if section.startswith("(") else (f"[[{section}]]" if section in ("joint", "link", "rotor", "fault",
                                                                                          "event")
                                                          else f"[{section}]")
        out += [f"## {title}", "", what, "", "| key | type | unit | default | allowed | meaning |",
                "|---|---|---|---|---|---|"]
        for k in keys:
            out.append(f"| `{k.name}` | {k.type} | {k.unit} | {k.default} | {k.allowed} | {k.doc} |")
        out.append("")
    out += ["## Example", "", "```toml", 'name = "two_link"', "", "[base]", "mass = 1.5",
            "inertia = [0.03, 0.03, 0.05]", "", "[[joint]]", 'name = "shoulder"', 'type = "revolute"', 'parent = "base"',
            'child = "upper"', "origin_xyz = [0.0, 0.0, -0.05]", "axis = [0.0, 1.0, 0.0]", "", "[[link]]", 'name = "upper"',
            "mass = 0.08", "com = [0.1, 0.0, 0.0]", "inertia = [1e-5, 3e-4, 3e-4, 0.0, 0.0, 0.0]", "", "[end_effector]",
            'parent = "upper"', "origin_xyz = [0.2, 0.0, 0.0]", "", "[scenario]", "duration = 60.0  # s: within 1 cm after ~40 s (converged)",
            "ee_position_desired = [0.5, 0.2, 1.8]", "", "[gains.yaw]", "kp = -3.0", "", "[limits]",
            f"tilt = {math.radians(30):.4f}", "```", ""]
    return "\n".join(out)
