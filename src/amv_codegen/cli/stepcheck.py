"""The stable-step check of ``amv-sim``: a warning when the run's ``dt`` is above the bound of its sampled closed loop.

The bound is :func:`amv_codegen.analysis.stability.check_step` (the sampled
map linearised at the target, for the run's integrator and for the
sampled-data loop with the plant integrated exactly).  It costs more than a
second (building the CasADi closed loop), so the simulation front end runs it
only when the run's closed loop is not the model file's own scenario at its
own step or a shorter one: the model file's ``[scenario]`` is the checked
reference (``amv-stability`` reports its bound; the test suite checks that the
bundled one is below it), and a step shorter than the reference's lies below
the same bound, the first crossing of spectral radius 1 from ``dt = 0``.
Measured on a contended 2-core machine: the gate 0.4 ms; the check 1.2 s
(building the CasADi closed loop and its sampled maps) plus 0.1 s of imports,
so a 2 s run of ``amv-sim`` takes 2.0-2.4 s with it and 0.5-0.7 s without.
``--check-step`` forces it.
"""

from __future__ import annotations

import sys

import numpy as np

__all__ = ["needs_step_check", "warn_step"]


def needs_step_check(model, setup: dict) -> bool:
    """True unless the run is the model file's closed loop (gains, options, target, integrator, control_every) at a step no longer than its own."""
    from amv_codegen.spec.config import config_from_spec

    ref = config_from_spec(model.spec)
    s, r = setup["scenario"], ref.scenario
    same_loop = (setup["gains"] == ref.gains and setup["options"] == ref.options
                 and s.integrator == r.integrator and s.control_every == r.control_every
                 and tuple(s.ee_position_desired) == tuple(r.ee_position_desired)
                 and tuple(s.ee_euler_desired) == tuple(r.ee_euler_desired))
    return not (same_loop and s.dt <= r.dt)


def warn_step(model, setup: dict, *, force: bool = False, stream=None) -> str | None:
    """Print ``warning: ...`` on ``stream`` (stderr) when the run's ``dt`` is above its stable step; return the warning.

    Parameters
    ----------
    model : Model
    setup : dict
        ``scenario``, ``gains``, ``options`` of the run (``cli.sim._prepare``).
    force : bool
        Check even when :func:`needs_step_check` says the model file's scenario covers the run.
    """
    if not (force or needs_step_check(model, setup)):
        return None
    from amv_codegen.analysis.stability import check_step

    from amv_codegen.sim.core import _initial_state
    from amv_codegen.spec.config import ConfigError

    stream = sys.stderr if stream is None else stream
    try:
        _initial_state(setup["scenario"], int(model.n_joints), None)
    except ConfigError:  # a q0 or dchi0 of the wrong size: the run refuses it with its own message
        return None
    try:
        res = check_step(model, setup["gains"], setup["scenario"], options=setup["options"])
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        res = {"bounds": None, "why": str(exc) or type(exc).__name__}
    if res["bounds"] is None:
        why = res["why"].strip().splitlines()[0]
        print(f"warning: stable step not checked ({why})", file=stream)
        return None
    if res["warning"]:
        print(f"warning: {res['warning']}", file=stream)
    return res["warning"]
