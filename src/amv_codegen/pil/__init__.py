"""Processor-in-the-loop: the firmware controller on the emulated Cortex-M4F, in lockstep with the simulator.

:func:`run_pil` flies the simulator's plant with the firmware running under
``qemu-system-arm -M mps2-an386``, one measurement and one command frame per control period over
UART0 (docs/pil.md); :func:`write_pil_run` writes its run directory.  ``amv-pil`` /
``python -m amv_codegen.pil`` is the command line.
"""

from amv_codegen.pil.controller import LinkFaults, PILController
from amv_codegen.pil.link import PILLinkError, TargetLink
from amv_codegen.pil.run import run_pil, write_pil_run

__all__ = ["LinkFaults", "PILController", "PILLinkError", "TargetLink", "run_pil", "write_pil_run"]
