"""Closed-loop runs with the firmware build of the controller in the loop (the plant stays double, in Python).

One plant loop (:func:`amv_codegen.sim.core.run`'s Python loop) flies every controller given as a
``controller_factory``: the firmware build on the host here, the firmware on the emulated
Cortex-M4F through its serial link in :mod:`amv_codegen.pil`.
"""

from __future__ import annotations

import numpy as np

from amv_codegen.laws.allocation import Allocation
from amv_codegen.runtime.firmware import FirmwareController
import amv_codegen.sim.core as core

__all__ = ["run_with_firmware", "run_with_controller"]


def run_with_controller(factory, **kw):
    """:func:`amv_codegen.sim.run` with ``backend="python"`` and the controller ``factory(model, gains, *, dt, limits, options)``.

    The plant (model, integrator, conditions) stays double and in Python; keyword arguments as ``run``.
    """
    return core.run(backend="python", controller_factory=factory, **kw)


class _RotorOutputs(FirmwareController):
    """The firmware build stepping ``ctrl_step_rotors``: its thrusts (not a Python allocation) fly the rotor plant."""

    def step(self, chi, dchi, *, target):
        out, thrust, saturated = self.step_rotors(chi, dchi, target=target)
        if out.status:
            return out
        chi = np.asarray(chi, dtype=float)
        dchi = np.asarray(dchi, dtype=float)
        out.ddchi = self.model.forward_dynamics(chi, dchi, self.model.input_matrix(chi) @ out.commands)
        out.allocation = Allocation(thrust, saturated, self.model.rotors.wrench_matrix @ thrust)
        return out


def run_with_firmware(*, double: bool = False, rotor_outputs: bool = False, **kw):
    """:func:`amv_codegen.sim.run` with ``backend="python"`` and the firmware C controller (float unless ``double``).

    The plant (model, RK4) stays double and in Python; only the controller is the
    firmware build (``run``'s ``controller_factory``).  With ``rotor_outputs`` (a model
    with rotors) the firmware's ``ctrl_step_rotors`` thrusts fly the rotor plant in place
    of the simulator's allocation of its commands, as in a processor-in-the-loop run
    (:func:`amv_codegen.pil.run_pil`).  Keyword arguments as ``run``.
    """
    cls = _RotorOutputs if rotor_outputs else FirmwareController

    def factory(model, gains=None, *, dt, limits=None, options=None):
        return cls(model, gains, dt=dt, limits=limits, options=options, double=double)

    return run_with_controller(factory, **kw)
