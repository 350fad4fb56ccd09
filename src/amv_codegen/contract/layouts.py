"""Packed double-array layouts of the generated C controller and closed-loop rollout.

The generated C (``amv_<model>_controller.[ch]``, ``amv_<model>_rollout.[ch]``,
rendered by ``derive/closed_loop.py``) takes its parameters, state and
outputs either as C structs or, for bindings such as ctypes, as flat
``double`` arrays.  This module is the single definition of those flat
arrays: ``derive/closed_loop.py`` emits every offset as a C macro
(``AMV_<MODEL>_P_<FIELD>`` ...) and the unpack/pack functions from it, and
:mod:`amv_codegen.runtime.loop` fills the arrays with it, so the two
cannot drift apart (``make check-generated`` fails if the committed C is
stale).

A field's ``size`` is an int or a symbolic size: ``"nq"`` (6 + n), ``"nj"``
(n arm joints), ``"ng"`` (4 + n, ``gamma``), ``"nu"`` (4 + n, commands) or
``"ni"`` (inertial parameters; 0 unless derived with
``--parametric-inertia``).  ``kind`` is ``"real"`` (double), ``"flag"``
(0/1, an ``int`` in C), ``"count"`` (a ``long`` in C) or ``"mask"`` (an
``unsigned long`` bit mask in C); flags, counts and masks are stored in
the flat arrays as exactly representable doubles.

Numpy only; no SymPy, no CasADi.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from amv_codegen.contract.actuators import Actuator, IdealWrench
from amv_codegen.spec.config import GAIN_LAYOUT
from amv_codegen.spec.limits import CONTROLLER_OPTIONS, OPTION_KINDS

__all__ = [
    "RotorLogField",
    "ROTOR_LOG_FIELDS",
    "FREEFLYER_ONLY_LOG_FIELDS",
    "BASE_COORDINATES",
    "coordinates_code",
    "PLANTS",
    "PLANT_STATE_FIELDS",
    "PLANT_LOG_FIELDS",
    "plant_code",
    "plant_state_layout",
    "KERNELS",
    "CONDITIONS_ARRAYS",
    "STOP_REASONS",
    "CTRL_STATUS",
    "Field",
    "Layout",
    "params_layout",
    "ctrl_state_layout",
    "sim_state_layout",
    "target_layout",
    "reference_layout",
    "REFERENCE_FIELDS",
    "output_layout",
    "rollout_config_layout",
    "LOG_FIELDS",
    "LogField",
    "LOG_WRITE_ORDER",
    "LogArray",
    "LOG_ARRAYS",
    "log_array",
    "LOG_DTYPES",
    "log_row_bytes",
    "COMMANDS",
    "saturation_bits",
    "symbolic_sizes",
]

#: CasADi-generated kernels the controller and the rollout call (in ``generated/<model>/``).
KERNELS = ("clik_kinematics", "command_response", "gravity", "fd_commands", "fd_external")

#: The per-period arrays of real conditions that the C entry points take, in the order of their
#: ``arrays`` argument: the generated ``conditions_unpack`` assigns ``e-><name> = arrays[i]`` from this
#: tuple, ``sim/conditions.py`` passes them in this order and the batch runner strides by their count.
#: Part of the contract digest: a directory generated for another list is stale.
CONDITIONS_ARRAYS = ("wind", "wrench", "noise", "history", "joint_torque_max", "joint_locked", "rotor_effectiveness",
                     "ee_wrench", "rotor_known")

#: Why a C rollout returned: (name, code, meaning).  Codes >= 2 end the run.
STOP_REASONS = (
    ("done", 0, "the run's last period (row n_periods - 1) was written"),
    ("paused", 1, "max_rows rows were written and the run is not finished; call again to continue"),
    ("nonfinite_command", 2, "a command of the last written period is not finite (its sum is NaN or inf)"),
    ("nonfinite_state", 3, "the state after the last written period has a NaN or inf entry"),
    ("tilt", 4, "the tilt after the last written period reached 90 deg (cos theta cos phi <= 0)"),
    ("coordinate_bound", 5, "some |chi_i| after the last written period exceeds max_abs_coordinate"),
    ("rate_bound", 6, "some |dchi_i| after the last written period exceeds max_abs_rate"),
    ("numerical_error", 7, "a generated kernel failed or the mass matrix was exactly singular"),
    ("bad_argument", 8, "an argument is invalid (NULL pointer, parameters out of their domain, n_periods < 1, "
                        "control_every < 1, dt <= 0, unknown integrator, log too short)"),
    ("input_refused", 9, "the controller refused the last written period's input (a CTRL_STATUS > 0: the state "
                         "or the target outside the controller's bounds); its row holds the safe command"),
)

#: What one control period returned (C ``ctrl_step``, ``ctrl_step_packed``, ``ctrl_reset_packed``;
#: ``ControlOutput.status`` of the Python controllers): (name, code, meaning).  The header gets
#: ``AMV_<MODEL>_STATUS_<NAME>``.  Codes > 0: the input was refused, ``out`` holds the safe command and
#: the state is unchanged; codes < 0: an error, ``out`` is incomplete.
CTRL_STATUS = (
    ("ok", 0, "the period ran; out holds its commands and the state advanced"),
    ("bad_measurement", 1, "chi or dchi refused (an entry NaN or inf, |chi_i| > MAX_MEASURED_COORDINATE, "
                           "|dchi_i| > MAX_MEASURED_RATE, or cos(theta) cos(phi) <= MIN_MEASURED_COS_TILT): "
                           "out = the safe command, state unchanged"),
    ("bad_target", 2, "the target refused (x_ed or, with has_rate, dx_ed not finite, |x_ed_i| > "
                      "MAX_MEASURED_COORDINATE, |pitch_ed| >= MAX_TARGET_PITCH or |dx_ed_i| > MAX_MEASURED_RATE): "
                      "out = the safe command, state unchanged"),
    ("no_thrust_direction", 3, "[controller] attitude = \"geometric\": the desired force |F_d| <= MIN_DESIRED_FORCE "
                               "or |b3d x b1c| <= MIN_HEADING_SINE (no thrust axis or no heading): out = the safe "
                               "command, state unchanged"),
    ("numerical_error", -1, "a kernel failed, the mass matrix was exactly singular or the Jacobian not finite; "
                            "out is incomplete (the struct state may have advanced, the packed state is not written)"),
    ("bad_argument", -2, "a NULL pointer, n_params != PARAMS_SIZE, packed parameters out of their domain (a NaN, "
                         "a non-finite gain, dt <= 0, a lower bound above its upper), or a packed state whose steps "
                         "is not a finite non-negative integer below LONG_MAX; nothing written"),
)


@dataclass(frozen=True)
class Field:
    """One field of a packed layout (and the C struct member of the same name).

    Attributes
    ----------
    name : str
        C member name.
    size : int or str
        Number of doubles: an int or ``"nq"``, ``"nj"``, ``"ng"``, ``"nu"``, ``"ni"``.
    kind : str
        ``"real"``, ``"flag"``, ``"count"`` or ``"mask"``.
    unit : str
        Unit (and frame), for the generated header.
    doc : str
        One-line meaning, for the generated header.
    """

    name: str
    size: int | str
    kind: str
    unit: str
    doc: str


class Layout:
    """Fields with concrete sizes and offsets into one flat ``double`` array.

    Parameters
    ----------
    name : str
        Layout name (``"params"``, ...); the C macros are ``AMV_<MODEL>_<TAG>_<FIELD>``.
    fields : list of Field
    sizes : dict
        Values of the symbolic sizes (``{"nq": 8, ...}``).
    """

    def __init__(self, name: str, fields: list[Field], sizes: dict):
        self.name = name
        self.fields = list(fields)
        self.sizes = dict(sizes)
        self.offsets: dict[str, int] = {}
        self.lengths: dict[str, int] = {}
        off = 0
        for f in self.fields:
            n = f.size if isinstance(f.size, int) else int(sizes[f.size])
            self.offsets[f.name] = off
            self.lengths[f.name] = n
            off += n
        self.size = off

    def slice(self, name: str) -> slice:
        """``slice`` of field ``name`` in the flat array."""
        o = self.offsets[name]
        return slice(o, o + self.lengths[name])

    def pack(self, values: dict, *, out: np.ndarray | None = None) -> np.ndarray:
        """Flat array from ``{field: value}``; every field must be given.

        Raises
        ------
        KeyError
            A field is missing or unknown.
        ValueError
            A value has the wrong number of entries.
        """
        unknown = set(values) - set(self.offsets)
        if unknown:
            raise KeyError(f"{self.name}: unknown fields {sorted(unknown)}")
        arr = np.zeros(self.size) if out is None else out
        for f in self.fields:
            if f.name not in values:
                raise KeyError(f"{self.name}: missing field {f.name!r}")
            v = np.asarray(values[f.name], dtype=float).reshape(-1)
            n = self.lengths[f.name]
            if v.size != n:
                raise ValueError(f"{self.name}.{f.name}: expected {n} values, got {v.size}")
            arr[self.slice(f.name)] = v
        return arr

    def unpack(self, arr) -> dict:
        """``{field: value}`` (scalars as float, arrays as copies) from a flat array."""
        arr = np.asarray(arr, dtype=float)
        out = {}
        for f in self.fields:
            v = arr[self.slice(f.name)]
            out[f.name] = float(v[0]) if (f.size == 1) else v.copy()
        return out


def symbolic_sizes(n_joints: int, n_inertial: int = 0) -> dict:
    """Values of the symbolic field sizes ``nq, nj, ng, nu, ni`` (and the free-flyer base's ``nqf = 7 + n``,
    ``nvf = 6 + n``) for ``n_joints`` joints."""
    return {"nq": 6 + n_joints, "nj": n_joints, "ng": 4 + n_joints, "nu": 4 + n_joints, "ni": n_inertial,
            "nqf": 7 + n_joints, "nvf": 6 + n_joints}


#: Controller parameters, in packed order (C struct ``amv_<model>_params``).
PARAMS_FIELDS = (
    Field("dt", 1, "real", "s", "control period: the CLIK forward-Euler step and the integral increment"),
    *(Field(e.c_field, e.size, "real", e.unit, e.doc) for e in GAIN_LAYOUT),
    *(Field(e.name, OPTION_KINDS[e.kind].c_size, OPTION_KINDS[e.kind].c_kind, OPTION_KINDS[e.kind].c_unit or e.unit, e.doc)
      for e in CONTROLLER_OPTIONS),
    Field("has_limits", 1, "flag", "0/1", "any limit on: use the active-set loop solve (else the plain one)"),
    Field("cmd_lo", "nu", "real", "N, N m (B), N m",
          "lower bounds of [thrust, tau_x, tau_y, tau_z, tau_1..n]; -inf = none"),
    Field("cmd_hi", "nu", "real", "N, N m (B), N m", "upper bounds of the commands; +inf = none"),
    Field("tilt", 1, "real", "rad", "bound on |theta*| and |phi*| of eq. (13); +inf = none"),
    Field("has_q_limits", 1, "flag", "0/1", "clip the joint references q* to [q_lo, q_hi]"),
    Field("q_lo", "nj", "real", "rad (m prismatic)", "lower bounds of the joint references q*"),
    Field("q_hi", "nj", "real", "rad (m prismatic)", "upper bounds of the joint references q*"),
    Field("m_total", 1, "real", "kg", "vehicle mass (base + links + payload) of the thrust feed-forward"),
    Field("gravity", 1, "real", "m/s^2", "gravitational acceleration g of the thrust feed-forward (along -z world)"),
    Field("payload", 4, "real", "kg, m (EE frame)", "payload [mass, com_x, com_y, com_z] passed to the dynamics kernels"),
    Field("inertial", "ni", "real", "kg, m, kg m^2",
          "inertial parameters of a --parametric-inertia model (kernel input 'inertial'); empty otherwise"),
)

#: Controller memory (C struct ``amv_<model>_ctrl_state``).
CTRL_STATE_FIELDS = (
    Field("gamma_r", "ng", "real", "m (world), rad, rad (m prismatic)",
          "CLIK references [p_b*; psi*; q*] for the next period"),
    Field("int_xy", 2, "real", "m s", "integral of the heading-frame x-y error"),
    Field("int_z", 1, "real", "m s", "integral of the z error"),
    Field("int_yaw", 1, "real", "rad s", "integral of the wrapped yaw error"),
    Field("steps", 1, "count", "1", "control periods done since the last reset"),
)

#: Closed-loop simulation state (C struct ``amv_<model>_sim``): plant state, controller memory, period index.
SIM_STATE_FIELDS = (
    Field("chi", "nq", "real", "m (world), rad (ZYX), rad (m prismatic)", "generalized coordinates"),
    Field("dchi", "nq", "real", "m/s, rad/s", "generalized velocities d(chi)/dt (Euler-angle rates)"),
    *CTRL_STATE_FIELDS,
    Field("k", 1, "count", "1", "index of the next period (= rows written so far)"),
    # the free-flyer base (rollout_config.coordinates = FREEFLYER): the plant integrates these, chi/dchi are their view
    Field("q", "nqf", "real", "m (world), 1, rad (m prismatic)",
          "free-flyer configuration [p_b; quaternion [qx, qy, qz, qw]; joints] (unused with ZYX coordinates)"),
    Field("v", "nvf", "real", "m/s (B), rad/s (B), rad/s (m/s prismatic)",
          "free-flyer velocity [v^B; omega^B; dq] (unused with ZYX coordinates)"),
)

#: Desired end-effector pose (C struct ``amv_<model>_target``).
TARGET_FIELDS = (
    Field("x_ed", 6, "real", "m (world), rad (ZYX)", "desired EE pose [p_ed; phi_ed = (yaw, pitch, roll)]"),
    Field("dx_ed", 6, "real", "m/s, rad/s", "its rate [dp_ed; dphi_ed] (used only if has_rate)"),
    Field("has_rate", 1, "flag", "0/1", "add dx_ed in eq. (10) (0: a set point)"),
)

#: One row of a time-varying reference (the rollout entry point reads row k of its ref at period k):
#: the target's pose and rate, always with the rate (a trajectory's hold is a zero rate).
REFERENCE_FIELDS = TARGET_FIELDS[:2]

#: What one control period computed (C struct ``amv_<model>_command``).
OUTPUT_FIELDS = (
    Field("commands", "nu", "real", "N, N m (B), N m",
          "[thrust (+z_B), tau_x, tau_y, tau_z (body frame), tau_1..n] to hold over the period"),
    Field("gamma_r", "ng", "real", "m, rad", "references [p_b*; psi*; q*] used this period (start value)"),
    Field("demand", 2, "real", "rad", "(theta*, phi*) of eq. (13)"),
    Field("base_accel", 3, "real", "m/s^2 (world)", "solved base acceleration of the kdd terms"),
    Field("ddchi", "nq", "real", "m/s^2, rad/s^2", "forward dynamics at the measured state under the commands"),
    Field("dls_active", 1, "flag", "0/1", "the CLIK used damped least squares"),
    Field("sigma_min", 1, "real", "1",
          "smallest singular value of J_gamma (or the lower bound 1/||J^-1||_F when it clears the threshold)"),
    Field("saturation", 1, "mask", "bits", "what a limit clipped this period (AMV_<MODEL>_SAT_* bits); 0 = nothing"),
)

#: Rollout settings (C struct ``amv_<model>_rollout_config``).
ROLLOUT_CONFIG_FIELDS = (
    Field("dt", 1, "real", "s", "integration step h"),
    Field("control_every", 1, "count", "1", "integration steps per control period (>= 1; zero-order hold)"),
    Field("integrator", 1, "count", "code", "AMV_<MODEL>_RK4 (0), _EULER (1) or _SEMI_IMPLICIT_EULER (2)"),
    Field("n_periods", 1, "count", "1", "rows of the whole run (N = K + 1; the last row is not integrated past)"),
    Field("max_abs_coordinate", 1, "real", "m, rad", "divergence bound on every |chi_i|"),
    Field("max_abs_rate", 1, "real", "m/s, rad/s", "divergence bound on every |dchi_i|"),
    Field("plant", 1, "count", "code", "the plant flown: AMV_<MODEL>_PLANT_IDEAL (0) or _PLANT_ROTORS (1, rotor models)"),
    Field("coordinates", 1, "count", "code",
          "the base coordinates integrated: AMV_<MODEL>_COORDINATES_ZYX (0) or _COORDINATES_FREEFLYER (1: sim.q, sim.v)"),
)

#: The base coordinates a plant integrates (``rollout_config.coordinates``; ``[base] coordinates``): name, code, doc.
BASE_COORDINATES = (
    ("zyx", 0, "chi = [p_b; ZYX angles; q], dchi its rates (the paper's; singular at pitch +-90 deg)"),
    ("freeflyer", 1, "q = [p_b; quaternion; joints], v = [v^B; omega^B; dq] on SE(3) x R^n (Pinocchio's FreeFlyer)"),
)


def coordinates_code(name: str) -> int:
    """The ``rollout_config.coordinates`` code of ``name`` (:data:`BASE_COORDINATES`); ValueError if unknown."""
    for nm, code, _ in BASE_COORDINATES:
        if nm == name:
            return code
    raise ValueError(f"unknown base coordinates {name!r} (known: {', '.join(nm for nm, _, _ in BASE_COORDINATES)})")

@dataclass(frozen=True)
class LogField:
    """One logged quantity, one row per control period: its C buffer, how each loop fills it.

    Attributes
    ----------
    name : str
        Log field, C log member and ``Result`` attribute.
    cols : int or str
        Columns per row: an int or a symbolic size (``"nq"``, ``"ng"``, ``"nj"``).
    ctype : str
        ``"double"``, ``"int"`` or ``"unsigned long"`` (the C buffer's element type).
    unit : str
        Unit and frame, for the generated header.
    doc : str
        Meaning, for the generated header.
    c_write : str
        The lines of the rollout's ``write_row`` that fill row ``k`` (a Jinja2 snippet of
        ``rollout.c.j2``: ``log``, ``k``, ``t``, ``s`` (the sim state), ``c`` (the period's
        command output), ``sc``, ``p``, ``i``, ``M`` in scope); empty when another
        field's block writes it too (``ee_euler`` with ``ee_pos``).
    python : callable or None
        Its row in the Python reference loop, ``python(chi, dchi, out, state)`` with the
        measured state, the :class:`~amv_codegen.laws.hierarchy.ControlOutput` and the
        controller state after the period's update; None for what the loop derives
        otherwise (``t``, the end-effector pose, the actuator's command groups).
    """

    name: str
    cols: int | str
    ctype: str
    unit: str
    doc: str
    c_write: str = ""
    python: Callable | None = field(default=None, compare=False)


def _rows(name: str, n: str, src: str) -> str:
    """``write_row`` lines copying ``n`` values from ``src[i]`` into row k of ``log->name``."""
    return (f"    if (log->{name}) {{\n        for (i = 0; i < {{{{ M }}}}{n}; ++i) "
            f"log->{name}[{{{{ M }}}}{n} * k + i] = {src}[i];\n    }}")


_EE_POSE_C = """\
    if (log->ee_pos || log->ee_euler) {
        double pe[3], Re[9], eu[3];
        if ({{ p }}model_clik_kinematics(p, s->chi, sc, pe, Re, 0, 0)) {
            pe[0] = pe[1] = pe[2] = NAN;
            Re[0] = Re[1] = Re[2] = Re[5] = Re[8] = NAN;
        }
        {{ p }}euler_zyx(Re, eu);
        for (i = 0; i < 3; ++i) {
            if (log->ee_pos) log->ee_pos[3 * k + i] = pe[i];
            if (log->ee_euler) log->ee_euler[3 * k + i] = eu[i];
        }
    }"""

_INTEGRALS_C = """\
    if (log->integrals) {
        log->integrals[4 * k + 0] = s->ctrl.int_xy[0];
        log->integrals[4 * k + 1] = s->ctrl.int_xy[1];
        log->integrals[4 * k + 2] = s->ctrl.int_z;
        log->integrals[4 * k + 3] = s->ctrl.int_yaw;
    }"""

#: Marker in :data:`LOG_WRITE_ORDER` for the actuator's command groups (written from ``c->commands``).
COMMANDS = "<commands>"

#: The logged fields, one row per control period, row-major: the one registry of the log
#: (the C log struct and ``LOG_<NAME>`` indices in this order, the ctypes buffers, the batch
#: logs, both loops, ``Result``).  The commands are the model actuator's groups.
LOG_FIELDS = (
    LogField("t", 1, "double", "s", "time of the period's start, k * control_every * dt", "    if (log->t) log->t[k] = t;"),
    LogField("chi", "nq", "double", "m, rad", "state at t", _rows("chi", "NQ", "s->chi"),
             lambda chi, dchi, out, st: chi),
    LogField("dchi", "nq", "double", "m/s, rad/s", "rates at t", _rows("dchi", "NQ", "s->dchi"),
             lambda chi, dchi, out, st: dchi),
    LogField("gamma_r", "ng", "double", "m, rad", "CLIK references used in the period", _rows("gamma_r", "NG", "c->gamma_r"),
             lambda chi, dchi, out, st: out.gamma_r),
    *(LogField(g.name, g.size, "double", g.unit, g.doc) for g in IdealWrench.groups),
    LogField("ee_pos", 3, "double", "m (world)", "end-effector position p_e at t", _EE_POSE_C),
    LogField("ee_euler", 3, "double", "rad", "end-effector ZYX angles (yaw, pitch, roll) at t"),
    LogField("dls_active", 1, "int", "0/1", "the CLIK used damped least squares",
             "    if (log->dls_active) log->dls_active[k] = c->dls_active;", lambda chi, dchi, out, st: out.dls_active),
    LogField("saturation", 1, "unsigned long", "bits", "AMV_<MODEL>_SAT_* bits of what a limit clipped",
             "    if (log->saturation) log->saturation[k] = c->saturation;", lambda chi, dchi, out, st: out.saturated),
    LogField("integrals", 4, "double", "m s, m s, m s, rad s",
             "controller integrals [int_x, int_y (heading frame), int_z, int_yaw] after the period's update "
             "(the values its law used)", _INTEGRALS_C,
             lambda chi, dchi, out, st: (st.int_xy[0], st.int_xy[1], st.int_z, st.int_yaw)),
    # the controller's input (docs/conditions.md): the true state unless [sensing] delays, adds noise or
    # quantises; the Python loop fills them from its measurement (no python source here)
    # the free-flyer base's state (filled only when its buffers are given: runs with coordinates = "freeflyer")
    LogField("q", "nqf", "double", "m (world), 1, rad", "free-flyer configuration at t [p_b; qx, qy, qz, qw; joints]",
             _rows("q", "NQF", "s->q")),
    LogField("v", "nvf", "double", "m/s (B), rad/s (B), rad/s", "free-flyer velocity at t [v^B; omega^B; dq]",
             _rows("v", "NVF", "s->v")),
    LogField("chi_measured", "nq", "double", "m, rad", "the state the controller measured in the period",
             _rows("chi_measured", "NQ", "m->chi")),
    LogField("dchi_measured", "nq", "double", "m/s, rad/s", "the rates the controller measured in the period",
             _rows("dchi_measured", "NQ", "m->dchi")),
)

@dataclass(frozen=True)
class LogArray:
    """One array of a run's log as Python sees it: the one vocabulary of the log.

    Its ``name`` is the :class:`~amv_codegen.sim.result.Result` attribute, the
    ``log.npz`` key, the name ``run_batch(log=...)`` takes and the prefix of its
    ``log.csv`` columns.

    Attributes
    ----------
    name : str
    cols : int or str
        Columns per row (int or symbolic size, as :attr:`LogField.cols`).
    kind : str
        ``"float"`` (float64) or ``"bool"`` (a C flag or bit mask, true when non-zero).
    unit, doc : str
    field : str
        The :class:`LogField` it is read from (itself, or the one it is derived from).
    derived : bool
        Computed in Python from ``field`` and the reference (the target or the trajectory), not logged by C.
    """

    name: str
    cols: int | str
    kind: str
    unit: str
    doc: str
    field: str
    derived: bool = False


#: Python name of a C log member where they differ: the C mask of clipped limits is the bool ``saturated``.
_PYTHON_NAME = {"saturation": "saturated"}
_PYTHON_DOC = {"saturation": "a limit clipped a command or reference in the period"}
#: Arrays derived from a logged field and the reference (the target, or a trajectory's pose of each period),
#: written after the field they come from: the reference itself, then the errors against it.
_DERIVED = {
    "ee_euler": (
        LogArray("ee_pos_ref", 3, "float", "m (world)", "desired end-effector position p_ed at t: the target, or the "
                 "trajectory's reference of the period", "ee_pos", True),
        LogArray("ee_euler_ref", 3, "float", "rad", "desired end-effector ZYX angles phi_ed (yaw, pitch, roll) at t: "
                 "the target, or the trajectory's reference of the period", "ee_euler", True),
        LogArray("ee_pos_err", 3, "float", "m (world)", "end-effector position error p_ed - p_e, the target minus ee_pos",
                 "ee_pos", True),
        LogArray("ee_euler_err", 3, "float", "rad", "end-effector attitude error phi_ed - phi_e (yaw, pitch, roll), "
                 "wrapped to (-pi, pi]", "ee_euler", True),
    ),
}


#: Log fields of the free-flyer base only (``Result.q``, ``Result.v``; None with ZYX coordinates): not in
#: :data:`LOG_ARRAYS`, so that ``log.csv`` and the ZYX runs' logs keep their columns.
FREEFLYER_ONLY_LOG_FIELDS = ("q", "v")


def _log_arrays() -> tuple:
    floats, flags = [], []
    for f in LOG_FIELDS:
        if f.name in FREEFLYER_ONLY_LOG_FIELDS:
            continue
        if f.ctype == "double":
            floats.append(LogArray(f.name, f.cols, "float", f.unit, f.doc, f.name))
            floats.extend(_DERIVED.get(f.name, ()))
        else:
            flags.append(LogArray(_PYTHON_NAME.get(f.name, f.name), f.cols, "bool", "bool",
                                  _PYTHON_DOC.get(f.name, f.doc), f.name))
    return tuple(floats + flags)


#: Every array of a run's log, in ``log.csv`` column order (the float arrays in :data:`LOG_FIELDS`
#: order, each derived one after its field, then the flags): ``Result`` attributes, ``log.npz`` keys,
#: ``run_batch(log=...)`` names.
LOG_ARRAYS: tuple[LogArray, ...] = _log_arrays()


def log_array(name: str) -> LogArray:
    """The :class:`LogArray` called ``name``.

    Raises
    ------
    KeyError
        Unknown name; the message lists the known ones (and says so when ``name`` is
        the C member of an array with another Python name, ``saturation``).
    """
    for a in LOG_ARRAYS:
        if a.name == name:
            return a
    hint = f" (the C log member {name!r} is {_PYTHON_NAME[name]!r})" if name in _PYTHON_NAME else ""
    raise KeyError(f"unknown log array {name!r}{hint}; known: {', '.join(a.name for a in LOG_ARRAYS)}")


#: numpy dtype of each C element type of a log buffer.
LOG_DTYPES = {"double": np.dtype(np.float64), "int": np.dtype(np.intc), "unsigned long": np.dtype(ctypes.c_ulong)}

def log_row_bytes(n_joints: int, fields=None) -> int:
    """Bytes of one log row (one control period) of ``fields`` (default every field of :data:`LOG_FIELDS`)."""
    sizes = symbolic_sizes(n_joints)
    chosen = [f for f in LOG_FIELDS if fields is None or f.name in fields]
    return sum(LOG_DTYPES[f.ctype].itemsize * (f.cols if isinstance(f.cols, int) else sizes[f.cols]) for f in chosen)


#: The order of the blocks of the rollout's ``write_row`` (fields by name; :data:`COMMANDS` for the actuator's).
LOG_WRITE_ORDER = ("t", "chi", "dchi", "gamma_r", "integrals", COMMANDS, "ee_pos", "dls_active", "saturation",
                   "q", "v", "chi_measured", "dchi_measured")


@dataclass(frozen=True)
class RotorLogField:
    """One logged rotor quantity, one row per control period (runs with ``actuation="rotors"``).

    ``cols`` is an int or ``"nr"`` (one per rotor).  These are filled by the Python loop
    (``sim/core.py``) and become ``Result`` attributes of the same name (None without
    rotors).  They are kept apart from :data:`LOG_FIELDS`, whose entries every generated C
    rollout carries, until the C rollout flies rotors: adding them there would change the
    generated code of every model, rotors or not.
    """

    name: str
    cols: int | str
    ctype: str
    unit: str
    doc: str


#: The rotor log (docs/rotors.md): what was commanded, what was achieved, what saturated.
ROTOR_LOG_FIELDS: tuple[RotorLogField, ...] = (
    RotorLogField("rotor_thrust", "nr", "double", "N", "achieved rotor thrusts (the lagged motor states) at t"),
    RotorLogField("rotor_thrust_cmd", "nr", "double", "N", "allocated thrust commands of the period, within limits"),
    RotorLogField("rotor_saturation", 1, "unsigned long", "1", "bit i: rotor i's unconstrained allocation lay outside its limits"),
    RotorLogField("achieved_wrench", 6, "double", "N, N m (body frame)",
                  "W f of the achieved thrusts: [fx, fy, fz, mx, my, mz] about B's origin"),
    RotorLogField("rotor_speed", "nr", "double", "rad/s", "sqrt(f / c_f) of the achieved thrusts (when c_f is given)"),
)


#: The plants a rollout flies (``rollout_config.plant``): name, code, what it integrates.  Each has a
#: template ``derive/templates/plants/<name>.c.j2`` (its hooks of the one period loop) and a Python
#: object of the same name in ``sim/plants.py``.
PLANTS = (
    ("ideal", 0, "the commands are the body wrench and joint torques, held over the period"),
    ("rotors", 1, "the wrench command allocated to the [[rotor]] thrusts, each a first-order lag (docs/rotors.md)"),
)

#: Each plant's own state beyond ``SIM_STATE_FIELDS`` (packed after the packed sim; symbolic size
#: ``"nr"`` = rotors).  The C struct ``amv_<model>_<plant>_state`` and the Python plant read it here.
PLANT_STATE_FIELDS: dict[str, tuple[Field, ...]] = {
    "ideal": (),
    "rotors": (
        Field("f", "nr", "real", "N", "achieved rotor thrusts (the motors' lagged states)"),
        Field("started", 1, "flag", "0/1", "0 before the first period (f then takes its first command)"),
    ),
}

#: Each plant's own log buffers beyond ``LOG_FIELDS``, in the order of their pointers after the
#: ``LOG_COUNT`` pointers of the packed rollout (the rotor speeds are computed in Python from f).
PLANT_LOG_FIELDS: dict[str, tuple[RotorLogField, ...]] = {
    "ideal": (),
    "rotors": tuple(f for f in ROTOR_LOG_FIELDS if f.name != "rotor_speed"),
}


def plant_code(name: str) -> int:
    """The ``rollout_config.plant`` code of plant ``name`` (:data:`PLANTS`); ValueError if unknown."""
    for nm, code, _ in PLANTS:
        if nm == name:
            return code
    raise ValueError(f"unknown plant {name!r} (known: {', '.join(nm for nm, _, _ in PLANTS)})")


def plant_state_layout(plant: str, n_rotors: int = 0) -> Layout:
    """Layout of plant ``plant``'s own state (:data:`PLANT_STATE_FIELDS`), packed after the sim."""
    return Layout(f"{plant}_state", list(PLANT_STATE_FIELDS[plant]), {"nr": int(n_rotors)})


def params_layout(n_joints: int, n_inertial: int = 0) -> Layout:
    """Layout of the controller parameters for an arm of ``n_joints`` joints."""
    return Layout("params", list(PARAMS_FIELDS), symbolic_sizes(n_joints, n_inertial))


def ctrl_state_layout(n_joints: int) -> Layout:
    """Layout of the controller memory."""
    return Layout("ctrl_state", list(CTRL_STATE_FIELDS), symbolic_sizes(n_joints))


def sim_state_layout(n_joints: int) -> Layout:
    """Layout of the closed-loop simulation state (plant + controller + period index)."""
    return Layout("sim", list(SIM_STATE_FIELDS), symbolic_sizes(n_joints))


def target_layout() -> Layout:
    """Layout of the desired EE pose."""
    return Layout("target", list(TARGET_FIELDS), symbolic_sizes(0))


def reference_layout() -> Layout:
    """Layout of one row of a reference array: ``x_ed[6], dx_ed[6]`` (:data:`REFERENCE_FIELDS`)."""
    return Layout("reference", list(REFERENCE_FIELDS), symbolic_sizes(0))


def output_layout(n_joints: int) -> Layout:
    """Layout of one control period's output."""
    return Layout("command", list(OUTPUT_FIELDS), symbolic_sizes(n_joints))


def rollout_config_layout() -> Layout:
    """Layout of the rollout settings."""
    return Layout("rollout_config", list(ROLLOUT_CONFIG_FIELDS), symbolic_sizes(0))


def saturation_bits(n_joints: int, actuator: Actuator | None = None) -> list[tuple[str, int]]:
    """``(name, bit)`` of the saturation mask, names as the Python controller's ``saturation`` tuple.

    Bits ``0 .. 3 + n``: the commands, named by the actuator (default the
    ideal wrench: ``thrust``, ``tau_x``, ``tau_y``, ``tau_z``, ``tau_1`` ...); then ``tilt_pitch``, ``tilt_roll``; then the
    joint references ``q*_1`` ... (``6 + 2 n`` bits; at most 32, so n <= 13).
    """
    n = int(n_joints)
    act = actuator if actuator is not None else IdealWrench()
    names = act.command_names(n) + ["tilt_pitch", "tilt_roll"] + [f"q*_{i + 1}" for i in range(n)]
    if len(names) > 32:
        raise ValueError(f"the saturation mask holds at most 32 bits (n <= 13 joints), got n = {n}")
    return [(nm, i) for i, nm in enumerate(names)]
