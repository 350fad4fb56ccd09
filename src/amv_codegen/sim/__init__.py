"""Closed-loop simulation of the paper's task.

``run(scenario=None, *, model=None, ...) -> Result``; see :mod:`.core`.
``run_batch(scenarios, *, threads=None, ...) -> BatchResult``: many runs in
one call over the cores; see :mod:`.batch`.
``read_log(run_dir) -> (arrays, metadata)``: a run directory's ``log.npz``
(either format); see :mod:`.logfile`.
"""

from amv_codegen.contract.constants import MAX_ABS_COORDINATE, MAX_ABS_RATE
from amv_codegen.sim.batch import BatchResult, run_batch
from amv_codegen.sim.core import run
from amv_codegen.sim.result import Result, state_names

__all__ = ["run", "run_batch", "read_log", "Result", "BatchResult", "MAX_ABS_COORDINATE", "MAX_ABS_RATE", "state_names"]


def __getattr__(name: str):
    # ``read_log`` is sim.logfile's, imported on first use: logfile is imported by itself too (the CLI checks --out with it
    # while another thread may still be importing this package), and must not need this package's __init__
    if name == "read_log":
        from amv_codegen.sim.logfile import read_log

        return read_log
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
