"""Closed-loop simulation of the paper's task (issue 3).

``run(scenario=None, *, model=None, ...) -> Result``; see :mod:`.core`.
``run_batch(scenarios, *, threads=None, ...) -> BatchResult``: many runs in
one call over the cores; see :mod:`.batch`.
"""

from .batch import BatchResult, run_batch
from .core import MAX_ABS_COORDINATE, MAX_ABS_RATE, MAX_TILT, Result, run, state_names

__all__ = ["run", "run_batch", "Result", "BatchResult", "MAX_ABS_COORDINATE", "MAX_ABS_RATE", "MAX_TILT", "state_names"]
