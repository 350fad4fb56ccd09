"""The firmware build of the controller (``generated/<model>/firmware/``) on the host, through ctypes.

:class:`FirmwareController` compiles the firmware C (controller + kernels) as a
shared library with ``-DAMV_<MODEL>_PACKED_API``, in float (the firmware
default) or double (``-DAMV_USE_DOUBLE``), and offers the interface of
:class:`~amv_codegen.laws.HierarchicalController` (``reset`` / ``step``),
so the Python simulator can fly the vehicle with the C that goes onto the
flight controller (:func:`run_with_firmware`).  The packed entry points take
``AMV_REAL`` arrays (float32 or float64) in the layouts of
:mod:`amv_codegen.contract.layouts`; the conversion from and to double happens here, at
the boundary, as it would between a double-precision estimator and a float
controller.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np

from amv_codegen.contract import layouts, names
from amv_codegen.runtime.compiled import build_cached, find_compiler
from amv_codegen.laws.hierarchy import ControllerState, ControlOutput, Target
from amv_codegen.runtime.loop import bind_controller, control_output, controller_state, pack_params, pack_target
from amv_codegen.runtime.model import verified_manifest

__all__ = ["FirmwareController", "firmware_dir", "build_firmware_library"]

FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")


def firmware_dir(model) -> Path:
    return Path(model.directory) / "firmware"


def build_firmware_library(model, *, double: bool = False) -> Path:
    """The firmware C of ``model`` as a shared library (cached by content hash); float unless ``double``.

    Raises
    ------
    GeneratedModelError
        The model directory (``firmware/`` included) fails :func:`~amv_codegen.runtime.model.verified_manifest`.
    """
    manifest = verified_manifest(model.directory)
    d = firmware_dir(model)
    # only the files the verified MANIFEST lists: a C file added to firmware/ (a user's main loop, or
    # anything planted there) is never compiled into the library loaded here
    listed = sorted(Path(model.directory) / rel for rel in manifest["files"] if rel.startswith("firmware/"))
    srcs = [f for f in listed if f.suffix == ".c"]
    headers = [f for f in listed if f.suffix == ".h"]
    if not srcs:
        raise RuntimeError(f"{d}: no firmware C; run `make firmware`")
    cc = find_compiler()
    if cc is None:
        raise RuntimeError("the firmware library needs a C compiler (set CC or install gcc)")
    macro = f"-D{names.macro_prefix(model.name)}PACKED_API"
    flags = (*FLAGS, macro, *(("-DAMV_USE_DOUBLE",) if double else ()), "-I", str(d))
    return build_cached(cc, srcs, flags, tag=f"{model.name}-firmware-{'double' if double else 'float'}",
                        out_name="libamv_firmware.so", hash_files=headers, what="the firmware C")


class FirmwareController:
    """The firmware controller (float or double build) with the interface of ``HierarchicalController``.

    Parameters
    ----------
    model : Model
    gains, limits, options
        As :class:`~amv_codegen.laws.HierarchicalController`.
    dt : float
        Control period, s (keyword).
    double : bool
        Use the double build (default: float, as on the flight controller).

    Notes
    -----
    ``step`` returns ``ddchi`` recomputed by the (double) model at the measured
    state under the returned commands: the simulator uses it as the first RK4
    stage, and the plant should not inherit the controller's precision.
    """

    def __init__(self, model, gains=None, *, dt: float, limits=None, options=None, double: bool = False):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.model = model
        self.dt = float(dt)
        self.double = bool(double)
        self.real = np.float64 if double else np.float32
        self.library = build_firmware_library(model, double=double)
        lib = ctypes.CDLL(str(self.library))
        self._reset, self._step = bind_controller(lib, names.c_prefix(model.name))
        self._lib = lib
        self.n = int(model.n_joints)
        self.nq = 6 + self.n
        self.params = pack_params(model, gains, dt=dt, limits=limits, options=options).astype(self.real)
        self.ctrl_layout = layouts.ctrl_state_layout(self.n)
        self.output_layout = layouts.output_layout(self.n)
        self._sat_names = [name for name, _ in layouts.saturation_bits(self.n, model.actuator)]
        self._cstate = np.zeros(self.ctrl_layout.size, dtype=self.real)
        self._out = np.zeros(self.output_layout.size, dtype=self.real)
        self._chi = np.zeros(self.nq, dtype=self.real)
        self._dchi = np.zeros(self.nq, dtype=self.real)
        self._target_key = None
        self._target = None
        self.state: ControllerState | None = None

    def step_rotors(self, chi, dchi, *, target: Target):
        """One control period of the firmware's ``ctrl_step_rotors``: ``(output, thrust (nr,) N, saturated mask)``.

        The thrusts are the firmware's allocation of its commands (the fail-safe's hover allocation
        for a refused input); a status < 0 raises ``RuntimeError``.
        """
        nr = int(getattr(self.model, "rotor_count", 0))
        if not nr:
            raise ValueError(f"model {self.model.name!r} has no [[rotor]] tables")
        fn = self.__dict__.get("_step_rotors")
        if fn is None:
            fn = getattr(self._lib, names.c_prefix(self.model.name) + "ctrl_step_rotors_packed")
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, ctypes.c_long] + [ctypes.c_void_p] * 6
            self._step_rotors = fn
            self._rotor_out = np.zeros(nr + 1, dtype=self.real)
        if self.state is None:
            self.reset(chi)
        if self._target_key is not target:
            self._target = pack_target(target).astype(self.real)
            self._target_key = target
        self._chi[:] = chi
        self._dchi[:] = dchi
        rc = fn(self.params.ctypes.data, self.params.size, self._cstate.ctypes.data, self._chi.ctypes.data,
                self._dchi.ctypes.data, self._target.ctypes.data, self._out.ctypes.data, self._rotor_out.ctypes.data)
        if rc < 0:
            raise RuntimeError(f"the firmware controller failed (status {rc})")
        o = self.output_layout.unpack(self._out.astype(float))
        self._sync()
        out = control_output(o, self._sat_names, status=rc)
        thrust = self._rotor_out[:nr].astype(float)
        return out, thrust, int(self._rotor_out[nr])

    def _sync(self) -> ControllerState:
        self.state = controller_state(self.ctrl_layout.unpack(self._cstate.astype(float)))
        return self.state

    def reset(self, chi0) -> ControllerState:
        chi0 = np.ascontiguousarray(chi0, dtype=self.real)
        if chi0.shape != (self.nq,):
            raise ValueError(f"chi0 must have shape ({self.nq},), got {chi0.shape}")
        rc = self._reset(self.params.ctypes.data, self.params.size, self._cstate.ctypes.data, chi0.ctypes.data)
        if rc:
            raise RuntimeError(f"ctrl_reset_packed returned {rc}")
        return self._sync()

    def step(self, chi, dchi, *, target: Target) -> ControlOutput:
        """One control period of the firmware C (its own state carries over between calls).

        ``status`` of the result is the C's: 0, or > 0 for a refused input (the safe command, the state
        unchanged, a first step's automatic reset undone); a status < 0 raises ``RuntimeError``.
        """
        fresh = self.state is None
        if fresh:
            self.reset(chi)
        if self._target_key is not target:
            self._target = pack_target(target).astype(self.real)
            self._target_key = target
        self._chi[:] = chi
        self._dchi[:] = dchi
        rc = self._step(self.params.ctypes.data, self.params.size, self._cstate.ctypes.data, self._chi.ctypes.data,
                        self._dchi.ctypes.data, self._target.ctypes.data, self._out.ctypes.data)
        if rc < 0:
            raise RuntimeError(f"the firmware controller failed (status {rc})")
        o = self.output_layout.unpack(self._out.astype(float))
        self._sync()
        if rc:  # refused input: the safe command as the C wrote it (no plant model at a refused state)
            if fresh:
                self.state = None
            return control_output(o, self._sat_names, status=rc)
        chi = np.asarray(chi, dtype=float)
        dchi = np.asarray(dchi, dtype=float)
        ddchi = self.model.forward_dynamics(chi, dchi, self.model.input_matrix(chi) @ o["commands"])
        return control_output(o, self._sat_names, ddchi=ddchi)
