"""Closed-loop runs with the firmware build of the controller in the loop (the plant stays double, in Python)."""

from __future__ import annotations

from amv_codegen.runtime.firmware import FirmwareController
import amv_codegen.sim.core as core

__all__ = ["run_with_firmware"]


def run_with_firmware(*, double: bool = False, **kw):
    """:func:`amv_codegen.sim.run` with ``backend="python"`` and the firmware C controller (float unless ``double``).

    The plant (model, RK4) stays double and in Python; only the controller is the
    firmware build (``run``'s ``controller_factory``).  Keyword arguments as ``run``.
    """
    def factory(model, gains=None, *, dt, limits=None, options=None):
        return FirmwareController(model, gains, dt=dt, limits=limits, options=options, double=double)

    return core.run(backend="python", controller_factory=factory, **kw)
