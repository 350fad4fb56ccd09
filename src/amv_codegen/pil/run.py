"""Processor-in-the-loop runs: the simulator's plant loop with the controller on the emulated Cortex-M4F.

:func:`run_pil` builds the PIL program (:mod:`amv_codegen.pil.build`), starts QEMU on it
(:class:`~amv_codegen.pil.link.TargetLink`) and flies :func:`amv_codegen.sim.firmware.run_with_controller`
with a :class:`~amv_codegen.pil.controller.PILController` as the controller: the same plant loop
(model, integrator, wind, drag, sensing noise and delay, faults) as every Python run, the
controller call replaced by one measurement frame out and one command frame back per period.
:func:`write_pil_run` writes the normal run directory (``sim.rundir.write_run``: log, summary,
figures; the replay page) with the per-period link log ``pil.npz`` and the summary's
``processor_in_the_loop`` section.
"""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np

import amv_codegen.pil.frame as frame
from amv_codegen.pil.build import build_program
from amv_codegen.pil.controller import LinkFaults, PILController
from amv_codegen.pil.link import ICOUNT_SHIFT, INSTRUCTIONS_PER_TICK, QEMU, SYSCLK_HZ, TargetLink
from amv_codegen.runtime.model import load_model
from amv_codegen.sim.firmware import run_with_controller

__all__ = ["REFERENCE_MCU", "run_pil", "pil_summary", "write_pil_run", "PIL_LOG_FILE"]

#: the reference flight-controller MCU of the timing budget
REFERENCE_MCU = {"name": "STM32F407 (Cortex-M4F)", "clock_hz": 168_000_000}
PIL_LOG_FILE = "pil.npz"


def run_pil(scenario=None, *, model=None, faults: LinkFaults | None = None, timeout: float = 2.0,
            max_lost: int = 10, qemu: str = QEMU, **kw):
    """A closed-loop run with the firmware controller on the emulated Cortex-M4F, in lockstep.

    Parameters
    ----------
    scenario, model
        As :func:`amv_codegen.sim.run`.
    faults : LinkFaults, optional
        Link faults injected on the host side (default none).
    timeout : float
        Seconds the host waits for one period's reply before flagging it ``LOST``, s.
    max_lost : int
        Consecutive lost periods that stop the run (:class:`~amv_codegen.pil.link.PILLinkError`).
    qemu : str
        The emulator.
    **kw
        Further :func:`amv_codegen.sim.run` arguments (duration, dt, target, trajectory, conditions,
        gains, limits, options, actuation, progress).  Payload events are refused (as for any
        ``controller_factory``).

    Returns
    -------
    Result
        The run's result; ``result.pil`` holds the per-period link log (``ticks``,
        ``instructions``, ``link_flags``, ``status``, ``wall_s``, ``thrust`` with rotors) and
        ``result.pil_stats`` the target's statistics (stack high-water mark, frame counts).

    Raises
    ------
    PILLinkError
        QEMU is missing or exited, or the target stopped answering (``max_lost`` periods).
    RuntimeError
        The cross compiler is missing or the build failed.
    """
    if model is None or isinstance(model, (str, Path)):
        model = load_model(model)
    elf = build_program(model)
    holder = {}
    with TargetLink(elf, qemu=qemu) as link:
        def factory(m, gains=None, *, dt, limits=None, options=None):
            ctrl = PILController(m, gains, dt=dt, limits=limits, options=options, link=link, faults=faults,
                                 timeout=timeout, max_lost=max_lost)
            holder["ctrl"] = ctrl
            return ctrl

        res = run_with_controller(factory, model=model, scenario=scenario, **kw)
        ctrl = holder["ctrl"]
        stats = ctrl.close()
    rec = ctrl.records
    rows = res.t.size
    pil = {"t": res.t.copy(),
           "ticks": np.asarray(rec["ticks"][:rows], dtype=np.int64),
           "link_flags": np.asarray(rec["link_flags"][:rows], dtype=np.int64),
           "status": np.asarray(rec["status"][:rows], dtype=np.int64),
           "wall_s": np.asarray(rec["wall_s"][:rows], dtype=float)}
    pil["instructions"] = np.round(pil["ticks"] * INSTRUCTIONS_PER_TICK).astype(np.int64)
    if ctrl.nr:
        pil["thrust"] = np.asarray(rec["thrust"][:rows], dtype=float).reshape(-1, ctrl.nr)
    res.pil = pil
    res.pil_stats = stats
    res.pil_faults = faults or LinkFaults()
    res.summary = types.MethodType(_summary_with_pil, res)  # summary.json marks the run as PIL
    return res


def pil_summary(res) -> dict:
    """The ``processor_in_the_loop`` section of a PIL run's summary."""
    pil, stats = res.pil, res.pil_stats or {}
    flags = pil["link_flags"]
    timed = pil["ticks"][pil["ticks"] > 0]
    instr = np.round(timed * INSTRUCTIONS_PER_TICK)
    budget = REFERENCE_MCU["clock_hz"] * float(res.scenario.control_period)
    counts = {name: int(np.count_nonzero(flags & bit)) for name, bit in frame.LINK_FLAGS.items()}
    return {
        "target": "Cortex-M4F, qemu-system-arm -M mps2-an386 (emulated), float firmware",
        "step": "ctrl_step_rotors" if "thrust" in pil else "ctrl_step",
        "timing": {"method": f"SysTick at the {SYSCLK_HZ / 1e6:g} MHz system clock under -icount shift={ICOUNT_SHIFT} "
                             f"(1 instruction = 1 ns of virtual time: {INSTRUCTIONS_PER_TICK:g} instructions per tick; "
                             "QEMU 7.2 reads the DWT cycle counter as 0)",
                   "instructions_per_step_max": int(instr.max()) if instr.size else None,
                   "instructions_per_step_mean": float(instr.mean()) if instr.size else None,
                   "instructions_per_step_min": int(instr.min()) if instr.size else None,
                   "resolution_instructions": INSTRUCTIONS_PER_TICK},
        "budget": {"reference_mcu": REFERENCE_MCU["name"], "clock_hz": REFERENCE_MCU["clock_hz"],
                   "control_rate_hz": 1.0 / float(res.scenario.control_period),
                   "cycles_per_period": budget,
                   "load_max": float(instr.max() / budget) if instr.size else None,
                   "note": "cycles taken as instructions (CPI 1): flash wait states and the FPU's 14-cycle "
                           "divide and square root make a real M4F slower; the load is a lower bound"},
        "stack_high_water_bytes": stats.get("stack_bytes"),
        "target_frames_ok": stats.get("frames_ok"),
        "target_frames_bad": stats.get("frames_bad"),
        "periods": int(flags.size),
        "safe_command_periods": int(np.count_nonzero(flags & frame.SAFE_FLAGS)),
        "link_flag_periods": counts,
        "faults_injected": res.pil_faults.as_dict(),
        "wall_s_per_period_mean": float(pil["wall_s"].mean()) if pil["wall_s"].size else None,
    }


def _summary_with_pil(res) -> dict:
    s = type(res).summary(res)
    s["processor_in_the_loop"] = pil_summary(res)
    n_safe = s["processor_in_the_loop"]["safe_command_periods"]
    s["notes"] = [*s.get("notes", []), "processor-in-the-loop: the controller ran on the emulated Cortex-M4F"
                  + (f"; {n_safe} periods flew the safe command after a link fault" if n_safe else "")]
    return s


def write_pil_run(res, out_dir, *, model=None, figures: bool = True, replay: bool = True) -> dict:
    """The run directory of a PIL result: ``sim.rundir.write_run`` (log, summary, figures), ``pil.npz``, ``replay.html``."""
    from amv_codegen.sim import rundir

    paths = rundir.write_run(res, out_dir, figures=figures)
    paths[PIL_LOG_FILE] = rundir.add_run_file(out_dir, PIL_LOG_FILE, lambda p: _write_pil_log(res.pil, p))
    if replay:
        from amv_codegen.replay import write_replay

        paths["replay.html"] = write_replay(out_dir, res, model=model)
    return paths


def _write_pil_log(pil: dict, path: Path) -> None:
    with open(path, "wb") as f:  # np.savez on a file object: no ".npz" appended to the partial name
        np.savez(f, **pil)
