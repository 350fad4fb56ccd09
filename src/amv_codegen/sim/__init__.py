"""Closed-loop simulation of the paper's task (issue 3).

``run(scenario=None, *, model=None, ...) -> Result``; see :mod:`.core`.
"""

from .core import MAX_ABS_COORDINATE, MAX_ABS_RATE, MAX_TILT, Result, run, state_names

__all__ = ["run", "Result", "MAX_ABS_COORDINATE", "MAX_ABS_RATE", "MAX_TILT", "state_names"]
