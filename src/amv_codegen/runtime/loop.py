"""The closed loop in C: the generated controller, integrator and log, many periods per call.

``make derive`` writes, beside the CasADi kernels, ``amv_<model>_controller.c``
(one period of :class:`amv_codegen.laws.HierarchicalController`) and
``amv_<model>_rollout.c`` (N periods: controller, RK4 / Euler / semi-implicit
Euler with the commands held, log rows, divergence test).  This module
compiles them with the kernels they call into one shared library (cached by
content hash, :func:`amv_codegen.runtime.compiled.compile_library`), binds the packed
entry points with ctypes and preallocated numpy buffers, and runs a whole
simulation in one call (:func:`run_compiled`, what ``amv_codegen.sim.run``
uses with ``backend="c"``, the default).

Inputs cross the boundary as flat double arrays whose layouts are defined once
in :mod:`amv_codegen.contract.layouts` (the generator emits them as C macros):

* parameters (:func:`pack_params`): ``dt, rp_kp, rp_kd, yaw_kp, yaw_ki,
  yaw_kd, xy_kp[2], xy_ki[2], xy_kd[2], xy_kdd[2], z_kp, z_ki, z_kd, z_kdd,
  joint_kp[n], joint_kp1[n], joint_kd[n], clik_k[6], gravity_compensation,
  dls_threshold, dls_damping, has_limits, cmd_lo[4+n], cmd_hi[4+n], tilt,
  has_q_limits, q_lo[n], q_hi[n], m_total, gravity, payload[4],
  inertial[ni]`` (limits that are off are +-inf);
* rollout settings (:func:`pack_rollout_config`): ``dt, control_every,
  integrator (0 rk4, 1 euler, 2 semi_implicit_euler), n_periods,
  max_abs_coordinate, max_abs_rate, plant`` (the plant's code, ``layouts.PLANTS``);
* target (:func:`pack_target`): ``x_ed[6], dx_ed[6], has_rate``;
* reference (:func:`pack_reference`, a time-varying target): one row ``x_ed[6], dx_ed[6]`` per
  control period, read by :meth:`CompiledLoop.rollout` (``reference=``);
* simulation state: ``chi[nq], dchi[nq], gamma_r[4+n], int_xy[2], int_z,
  int_yaw, steps, k``, then the plant's own state (``layouts.PLANT_STATE_FIELDS``: none for the
  ideal plant, ``f[nr], started`` for the rotor plant), updated in place by every call.

:class:`CompiledController` exposes the C controller alone with the
interface of the Python one (``reset``/``step``), for step-by-step
comparisons and for running the C controller inside a Python loop.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np

from amv_codegen.contract import layouts, names
from amv_codegen.contract.params import params_values
from amv_codegen.spec import integrators
from amv_codegen.runtime.compiled import compile_library, find_compiler
from amv_codegen.runtime.model import verified_manifest
from amv_codegen.spec.config import ControllerOptions, Gains, Limits, default_limits
from amv_codegen.spec.model import load_model_spec
from amv_codegen.laws.hierarchy import ControllerState, ControlOutput, Target

__all__ = [
    "CompiledLoop",
    "CompiledController",
    "available",
    "load_loop",
    "loop_sources",
    "pack_params",
    "pack_rollout_config",
    "pack_target",
    "pack_reference",
    "conditions_pointers",
    "bind_controller",
    "controller_state",
    "control_output",
]

_LOOPS: dict = {}


def bind_controller(lib: ctypes.CDLL, prefix: str) -> tuple:
    """``(ctrl_reset_packed, ctrl_step_packed)`` of a controller library, typed for ctypes.

    The host build (:class:`CompiledLoop`) and the firmware build
    (:class:`amv_codegen.runtime.firmware.FirmwareController`) export the same entry points.
    """
    vp, lg = ctypes.c_void_p, ctypes.c_long
    reset = getattr(lib, prefix + "ctrl_reset_packed")
    reset.restype, reset.argtypes = ctypes.c_int, [vp, lg, vp, vp]
    step = getattr(lib, prefix + "ctrl_step_packed")
    step.restype, step.argtypes = ctypes.c_int, [vp, lg, vp, vp, vp, vp, vp]
    return reset, step


def controller_state(d: dict) -> ControllerState:
    """A :class:`ControllerState` from an unpacked ``ctrl_state`` (or ``sim``) layout."""
    return ControllerState(gamma_r=d["gamma_r"], int_xy=d["int_xy"], int_z=d["int_z"], int_yaw=d["int_yaw"],
                           steps=int(d["steps"]))


def control_output(o: dict, sat_names, ddchi=None, status: int = 0) -> ControlOutput:
    """A :class:`ControlOutput` from an unpacked ``command`` layout (``ddchi`` replaces the C's when given)."""
    mask = int(o["saturation"])
    return ControlOutput(
        commands=o["commands"],
        gamma_r=o["gamma_r"],
        demand=(float(o["demand"][0]), float(o["demand"][1])),
        base_accel=o["base_accel"],
        ddchi=o["ddchi"] if ddchi is None else ddchi,
        dls_active=bool(o["dls_active"]),
        sigma_min=float(o["sigma_min"]),
        saturated=bool(mask),
        saturation=tuple(nm for i, nm in enumerate(sat_names) if mask >> i & 1),
        status=int(status),
    )


def loop_sources(model) -> list[Path]:
    """The C sources of the compiled loop: the kernels of :data:`amv_codegen.contract.layouts.KERNELS`, controller, rollout
    (and ``forward_dynamics`` for rotors with a force along x_B or y_B, ``link_points`` for the link drag)."""
    d = Path(model.directory)
    pre = names.c_prefix(model.name)
    kernels = list(layouts.KERNELS)
    if int(getattr(model, "rotor_count", 0)) and np.abs(model.rotor_wrench_matrix()[:2]).max() > 0.0:
        kernels.append("forward_dynamics")  # the rotor plant of rotors pushing along x_B / y_B
    if any(e["name"] == "link_points" for e in model.manifest.get("functions", ())):
        kernels.append("link_points")  # the link drag of real conditions
    if any(e["name"] == "ff_fd_commands" for e in model.manifest.get("functions", ())):
        kernels.append("ff_fd_commands")  # the free-flyer base (issue 25)
        if int(getattr(model, "rotor_count", 0)):
            kernels.append("ff_forward_dynamics")  # ... driven by the rotor plant (lateral rotors or not)
    return [d / f"{pre}{k}.c" for k in kernels] + [d / f"{pre}controller.c", d / f"{pre}rollout.c"]


def available(model) -> bool:
    """True when a C compiler is found and the model directory holds the controller and rollout C."""
    return find_compiler() is not None and all(p.exists() for p in loop_sources(model))


def pack_params(model, gains: Gains | None = None, *, dt: float, limits: Limits | None = None,
                options: ControllerOptions | None = None) -> np.ndarray:
    """The controller parameters as the flat array of ``amv_<model>_params_unpack``.

    Parameters
    ----------
    model : Model
        Supplies ``total_mass``, ``gravity_accel``, ``payload`` and ``inertial``.
    gains : Gains, optional
        The paper's when omitted.
    dt : float
        Control period, s.
    limits : Limits, optional
        The model's default limits when omitted (:func:`~amv_codegen.spec.limits.default_limits` of
        its base + arm mass and gravity); ``Limits()`` turns every limit off.
    options : ControllerOptions, optional

    Returns
    -------
    numpy.ndarray
        ``AMV_<MODEL>_PARAMS_SIZE`` doubles, order of :func:`amv_codegen.contract.layouts.params_layout`.
    """
    n = int(model.n_joints)
    inertial = np.zeros(0) if model.inertial is None else np.asarray(model.inertial, dtype=float)
    if limits is None:
        limits = default_limits(model.spec.total_mass, model.spec.gravity)
    values = params_values(
        n, gains, dt=dt, limits=limits, options=options,
        m_total=model.total_mass, gravity=model.gravity_accel, payload=model.payload, inertial=inertial,
        actuator=model.actuator,
    )
    return layouts.params_layout(n, inertial.size).pack(values)


def pack_rollout_config(*, dt: float, control_every: int, integrator: str, n_periods: int,
                        max_abs_coordinate: float, max_abs_rate: float, plant: str = "ideal",
                        coordinates: str = "zyx") -> np.ndarray:
    """Rollout settings as the flat array of ``amv_<model>_rollout_config`` (``plant``: a name of
    :data:`~amv_codegen.contract.layouts.PLANTS`; ``coordinates``: of :data:`~amv_codegen.contract.layouts.BASE_COORDINATES`).

    Raises
    ------
    ValueError
        Unknown integrator or plant.
    """
    return layouts.rollout_config_layout().pack(
        {
            "dt": dt,
            "control_every": control_every,
            "integrator": integrators.get_integrator(integrator).code,
            "n_periods": n_periods,
            "max_abs_coordinate": max_abs_coordinate,
            "max_abs_rate": max_abs_rate,
            "plant": layouts.plant_code(plant),
            "coordinates": layouts.coordinates_code(coordinates),
        }
    )


def pack_target(target: Target) -> np.ndarray:
    """A :class:`~amv_codegen.laws.Target` as the flat array of ``amv_<model>_target_unpack``."""
    rate = target.rate
    return layouts.target_layout().pack(
        {"x_ed": target.x_ed, "dx_ed": np.zeros(6) if rate is None else rate, "has_rate": 0.0 if rate is None else 1.0}
    )


def pack_reference(x_ed, dx_ed) -> np.ndarray:
    """A reference sampled at the control instants as the ``ref`` array of ``amv_<model>_rollout``.

    Parameters
    ----------
    x_ed, dx_ed : array_like, shape (N, 6)
        Pose (m, rad) and rate (m/s, rad/s) at ``t_k = k Tc``.

    Returns
    -------
    numpy.ndarray, shape (N, 12)
        C-contiguous, columns of :func:`amv_codegen.contract.layouts.reference_layout`.
    """
    x_ed = np.asarray(x_ed, dtype=float)
    dx_ed = np.asarray(dx_ed, dtype=float)
    L = layouts.reference_layout()
    ref = np.empty((x_ed.shape[0], L.size))
    ref[:, L.offsets["x_ed"]:L.offsets["x_ed"] + 6] = x_ed
    ref[:, L.offsets["dx_ed"]:L.offsets["dx_ed"] + 6] = dx_ed
    return ref


def check_reference(reference) -> None:
    """ValueError unless ``reference`` is what the C reads: C-contiguous float64, shape (rows, 12)."""
    size = layouts.reference_layout().size
    if not isinstance(reference, np.ndarray) or reference.ndim != 2 or reference.shape[1] != size \
            or reference.dtype != np.float64 or not reference.flags.c_contiguous:
        raise ValueError(f"reference must be a C-contiguous float64 array of shape (rows, {size}), got "
                         f"{getattr(reference, 'dtype', type(reference).__name__)} {getattr(reference, 'shape', '')}")


def conditions_pointers(conditions) -> tuple[np.ndarray, ctypes.Array]:
    """``(scalars, arrays)`` of a ``rollout_packed`` call from ``PreparedConditions.c_arguments``'s
    ``(scalars, arrays, history)``: the scalars as a float64 array (keep it alive through the call) and
    the arrays as C pointers (NULL for none)."""
    scalars, arrays, _ = conditions
    scalars = np.ascontiguousarray(scalars, dtype=float)
    return scalars, (ctypes.c_void_p * len(arrays))(*[None if a is None else a.ctypes.data for a in arrays])


class CompiledLoop:
    """The compiled controller + rollout of one model directory, bound with ctypes.

    Use :func:`load_loop` (cached per model directory and source content).

    Parameters
    ----------
    model : Model

    Raises
    ------
    RuntimeError
        No C compiler, or the model directory lacks the controller/rollout C
        (derived before they existed: run ``make derive``).
    """

    def __init__(self, model):
        srcs = loop_sources(model)
        missing = [p.name for p in srcs if not p.exists()]
        if missing:
            raise RuntimeError(f"{model.directory}: missing {', '.join(missing)}; run `make derive`")
        lib_path = compile_library(srcs, tag=f"{model.name}-loop", headers=sorted(Path(model.directory).glob("*.h")))
        if lib_path is None:
            raise RuntimeError("the compiled loop needs a C compiler (set CC or install gcc)")
        self.model = model
        self.library = Path(lib_path)
        self.n = int(model.n_joints)
        self.nq = 6 + self.n
        ni = 0 if model.inertial is None else int(np.asarray(model.inertial).size)
        self.params_layout = layouts.params_layout(self.n, ni)
        self.sim_layout = layouts.sim_state_layout(self.n)
        self.ctrl_layout = layouts.ctrl_state_layout(self.n)
        self.output_layout = layouts.output_layout(self.n)
        lib = ctypes.CDLL(str(self.library))
        self._lib = lib
        pre = names.c_prefix(model.name)
        dp, lg, vp = ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p
        # the one rollout entry point (the batch runner calls it too): set point or reference, with or
        # without conditions, on the plant of rollout_config.plant
        self._rollout = getattr(lib, pre + "rollout_packed")
        self._rollout.restype = ctypes.c_int
        self._rollout.argtypes = [dp, lg, dp, dp, dp, lg, dp, lg, ctypes.POINTER(vp), lg, dp, ctypes.POINTER(vp)]
        # one environment step (envs/, runtime/csrc/env.c takes its address): the rollout's loop, nothing logged
        self._env_step = getattr(lib, pre + "env_step_packed")
        self._reset, self._step = bind_controller(lib, pre)
        self.rotor_count = int(getattr(model, "rotor_count", 0))
        self.plant_log_fields = dict(layouts.PLANT_LOG_FIELDS)
        self.log_count = len(layouts.LOG_FIELDS) + max(len(v) for v in self.plant_log_fields.values())
        self._log_ptrs = (vp * self.log_count)()
        # the plants of this library: the ideal one always, the rotor one for the rotors it was generated
        # for (those of the verified model.toml beside it: their constants are baked into the C)
        self._generated_rotors = None
        if self.rotor_count:
            self._generated_rotors = load_model_spec(Path(model.directory) / "model.toml",
                                                     default_name=model.name).rotors or None
        self.stop_reasons = {code: name for name, code, _ in layouts.STOP_REASONS}

    # ------------------------------------------------------------------ controller
    def ctrl_reset(self, params: np.ndarray, chi0: np.ndarray) -> np.ndarray:
        """The packed controller state after a reset at ``chi0``."""
        st = np.zeros(self.ctrl_layout.size)
        chi0 = np.ascontiguousarray(chi0, dtype=float)
        rc = self._reset(params.ctypes.data, params.size, st.ctypes.data, chi0.ctypes.data)
        if rc:
            raise RuntimeError(f"ctrl_reset_packed returned {rc}")
        return st

    def ctrl_step(self, params: np.ndarray, state: np.ndarray, chi: np.ndarray, dchi: np.ndarray,
                  target: np.ndarray, out: np.ndarray) -> int:
        """One control period on packed arrays (``state`` and ``out`` updated in place); the C status."""
        return self._step(params.ctypes.data, params.size, state.ctypes.data, chi.ctypes.data, dchi.ctypes.data,
                          target.ctypes.data, out.ctypes.data)

    # ------------------------------------------------------------------ rollout
    def new_log(self, rows: int, plant: str = "ideal", coordinates: str = "zyx") -> dict:
        """Preallocated log buffers for ``rows`` periods (``{name: array}``, C-contiguous): the
        :data:`~amv_codegen.contract.layouts.LOG_FIELDS` (``q``, ``v`` only with ``coordinates="freeflyer"``)
        and plant ``plant``'s own (:data:`~amv_codegen.contract.layouts.PLANT_LOG_FIELDS`)."""
        sizes = dict(layouts.symbolic_sizes(self.n), nr=self.rotor_count)
        out = {}
        for f in (*layouts.LOG_FIELDS, *self.plant_log_fields[plant]):
            if coordinates != "freeflyer" and f.name in layouts.FREEFLYER_ONLY_LOG_FIELDS:
                continue
            ncols = f.cols if isinstance(f.cols, int) else sizes[f.cols]
            out[f.name] = np.zeros((rows,) if ncols == 1 else (rows, ncols), dtype=layouts.LOG_DTYPES[f.ctype])
        return out

    def plant_state_layout(self, plant: str) -> layouts.Layout:
        """The layout of plant ``plant``'s own state, packed after the sim (:func:`~amv_codegen.contract.layouts.plant_state_layout`)."""
        return layouts.plant_state_layout(plant, self.rotor_count)

    def log_pointers(self, log: dict, plant: str, out=None, offset: int = 0):
        """The ``rollout_packed`` log pointers of ``log`` (its missing arrays NULL) into ``out`` from ``offset``
        (default this loop's own array): the LOG_FIELDS, then plant ``plant``'s."""
        out = self._log_ptrs if out is None else out
        n_main = len(layouts.LOG_FIELDS)
        for i, f in enumerate(layouts.LOG_FIELDS):
            a = log.get(f.name)
            out[offset + i] = None if a is None else a.ctypes.data
        for i, f in enumerate(self.plant_log_fields[plant]):
            a = log.get(f.name)
            out[offset + n_main + i] = None if a is None else a.ctypes.data
        return out

    def rollout(self, params: np.ndarray, config: np.ndarray, target: np.ndarray | None, sim: np.ndarray,
                log: dict, max_rows: int, *, reference: np.ndarray | None = None, conditions=None) -> str:
        """Run at most ``max_rows`` periods from ``sim`` (updated in place); returns the stop reason's name.

        One entry point for every case (``amv_<model>_rollout_packed``): the plant is the config's
        (:func:`pack_rollout_config` ``plant=``), ``sim`` the packed sim followed by that plant's own state
        (:meth:`plant_state_layout`), ``log`` from :meth:`new_log` of that plant; rows are written at their
        global index ``sim.k``.  ``reference`` (from :func:`pack_reference`, C-contiguous (rows, 12)): fly its
        row ``k`` at period ``k`` instead of ``target`` (which may then be None); a period past its last row
        stops with ``bad_argument``.  ``conditions``: ``(scalars, arrays, history)`` of
        :meth:`amv_codegen.sim.conditions.PreparedConditions.c_arguments` (the arrays must stay alive and
        unchanged across the calls of one run), or None.
        """
        plant = layouts.PLANTS[int(config[layouts.rollout_config_layout().offsets["plant"]])][0]
        if sim.size != self.sim_layout.size + self.plant_state_layout(plant).size:
            raise ValueError(f"sim: expected {self.sim_layout.size} + {self.plant_state_layout(plant).size} doubles "
                             f"(the sim and the {plant} plant's state), got {sim.size}")
        self.log_pointers(log, plant)
        capacity = int(log["t"].shape[0])
        if reference is not None:
            check_reference(reference)
        scalars, ptrs = conditions_pointers(conditions) if conditions is not None else (None, None)
        rc = self._rollout(params.ctypes.data, params.size, config.ctypes.data,
                           None if reference is not None else target.ctypes.data,
                           None if reference is None else reference.ctypes.data,
                           0 if reference is None else int(reference.shape[0]),
                           sim.ctypes.data, int(max_rows), self._log_ptrs, capacity,
                           None if scalars is None else scalars.ctypes.data, ptrs)  # scalars alive by this name
        return self.stop_reasons.get(rc, f"unknown ({rc})")

    @property
    def has_freeflyer(self) -> bool:
        """The library flies the free-flyer base (``rollout_config.coordinates``): derived with the ff kernels."""
        return any(e["name"] == "ff_fd_commands" for e in self.model.manifest.get("functions", ()))

    @property
    def has_rotor_plant(self) -> bool:
        """The library flies this model's rotors: it has the rotor plant and the rotors are the ones it was
        generated for (their constants are baked into the C)."""
        if self._generated_rotors is None:
            return False
        return getattr(self.model.spec, "rotors", ()) == self._generated_rotors


def load_loop(model) -> CompiledLoop:
    """The :class:`CompiledLoop` of ``model`` (compiled once per source content, cached in the process).

    Raises
    ------
    GeneratedModelError
        The model directory changed since :func:`~amv_codegen.runtime.model.load_model`
        checked it (:func:`~amv_codegen.runtime.model.verified_manifest`); nothing is compiled.
    """
    verified_manifest(model.directory)  # the controller and rollout C are listed files: checked before compiling
    srcs = loop_sources(model)
    key = (str(Path(model.directory).resolve()), tuple(p.stat().st_mtime_ns if p.exists() else 0 for p in srcs))
    loop = _LOOPS.get(key)
    if loop is None:
        loop = CompiledLoop(model)
        _LOOPS[key] = loop
    if loop.model is not model:  # same library, other parameters (payload): rebind the model only
        clone = object.__new__(CompiledLoop)
        clone.__dict__.update(loop.__dict__)
        clone.model = model
        return clone
    return loop


class CompiledController:
    """The generated C controller with the interface of :class:`~amv_codegen.laws.HierarchicalController`.

    Parameters
    ----------
    model : Model
    gains : Gains, optional
    dt : float
        Control period, s (keyword).
    limits : Limits, optional
        The model's default limits when omitted (:func:`~amv_codegen.spec.limits.default_limits` of
        its base + arm mass and gravity); ``Limits()`` turns every limit off.
    options : ControllerOptions, optional

    Attributes
    ----------
    state : ControllerState or None
        As the Python controller's (kept in step with the C state).
    """

    def __init__(self, model, gains: Gains | None = None, *, dt: float, limits: Limits | None = None,
                 options: ControllerOptions | None = None):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.model = model
        self.dt = float(dt)
        self.loop = load_loop(model)
        self.params = pack_params(model, gains, dt=dt, limits=limits, options=options)
        self.n = int(model.n_joints)
        self.nq = 6 + self.n
        self._sat_names = [name for name, _ in layouts.saturation_bits(self.n, model.actuator)]
        self._out = np.zeros(self.loop.output_layout.size)
        self._cstate = np.zeros(self.loop.ctrl_layout.size)
        self.state: ControllerState | None = None

    def _sync_from_c(self) -> ControllerState:
        self.state = controller_state(self.loop.ctrl_layout.unpack(self._cstate))
        return self.state

    def reset(self, chi0) -> ControllerState:
        """Start a run at ``chi0`` (see :meth:`HierarchicalController.reset`)."""
        chi0 = np.asarray(chi0, dtype=float)
        if chi0.shape != (self.nq,):
            raise ValueError(f"chi0 must have shape ({self.nq},), got {chi0.shape}")
        self._cstate = self.loop.ctrl_reset(self.params, chi0)
        return self._sync_from_c()

    def step(self, chi, dchi, *, target: Target) -> ControlOutput:
        """One control period in C (see :meth:`HierarchicalController.step`).

        Returns
        -------
        ControlOutput
            ``status`` is the C's: 0, or > 0 for a refused input (the safe command; the state unchanged,
            a first step's automatic reset undone).

        Raises
        ------
        RuntimeError
            The C controller reported an error (a status < 0: a numerical failure or a bad argument).
        """
        fresh = self.state is None
        if fresh:
            self.reset(chi)
        st = self.state
        self._cstate = self.loop.ctrl_layout.pack(
            {"gamma_r": st.gamma_r, "int_xy": st.int_xy, "int_z": st.int_z, "int_yaw": st.int_yaw, "steps": st.steps}
        )
        chi = np.ascontiguousarray(chi, dtype=float)
        dchi = np.ascontiguousarray(dchi, dtype=float)
        rc = self.loop.ctrl_step(self.params, self._cstate, chi, dchi, pack_target(target), self._out)
        if rc < 0:
            raise RuntimeError(f"the C controller failed (status {rc})")
        self._sync_from_c()
        if rc and fresh:
            self.state = None
        return control_output(self.loop.output_layout.unpack(self._out), self._sat_names, status=rc)
