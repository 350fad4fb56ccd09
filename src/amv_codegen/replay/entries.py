"""Replays of chosen runs of a batch: picked by index or as the worst N, each re-run alone into a run directory.

A batch (:func:`amv_codegen.sim.run_batch`) keeps final states, not the
full-rate logs a replay draws.  A run of it is re-run alone with
:func:`amv_codegen.sim.run` (the same prepared scenario, target and
actuation): the batch and the single run are the same C rollout, so the
single run's log is the batch entry's, bit for bit (``tests/test_batch.py``),
and its run directory (``log.npz``, ``summary.json``, ``replay.html``) is the
entry's.  The sweep's worst cases use the same (:mod:`amv_codegen.sweep.worst`).

Selections (``amv-sim --batch TARGETS --replays SEL``) are comma-separated
items: a run index (0-based: the ``i``-th target) or ``worst:N``, the N worst
runs: the runs that did not finish first (earliest stop first), then the
largest final end-effector position error ``|p_ed - p_e|``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["WORST", "parse_selection", "worst_entries", "select_entries", "entry_dir", "write_entry_run"]

#: The prefix of a worst-N item of a selection.
WORST = "worst:"


def parse_selection(text: str) -> tuple[list[int], int]:
    """Parse a selection: ``"0,3,worst:5"`` -> ``([0, 3], 5)``.

    Parameters
    ----------
    text : str
        Comma-separated run indices (integers >= 0) and at most one ``worst:N`` (N >= 1).

    Returns
    -------
    (list of int, int)
        The indices in the order given (duplicates dropped) and N (0 without ``worst:``).

    Raises
    ------
    ValueError
        An item that is neither, or an empty selection; the message names the item.
    """
    indices: list[int] = []
    worst = 0
    items = [s.strip() for s in str(text).split(",")]
    if not any(items):
        raise ValueError(f"expected run indices and/or worst:N (e.g. '0,3' or 'worst:5'), got {text!r}")
    for item in items:
        if item.lower().startswith(WORST):
            n = item[len(WORST):]
            if not n.isdigit() or int(n) < 1 or worst:
                raise ValueError(f"{item!r}: expected one worst:N with N an integer >= 1")
            worst = int(n)
        elif item.isdigit():
            if int(item) not in indices:
                indices.append(int(item))
        else:
            raise ValueError(f"{item!r}: expected a run index (an integer >= 0) or worst:N")
    return indices, worst


def worst_entries(status: Sequence[str], final_error: np.ndarray, *, count: int, t_final: np.ndarray | None = None) -> list[int]:
    """The ``count`` worst runs: not ok first (earliest stop first), then the largest final error.

    Parameters
    ----------
    status : sequence of str
        ``"ok"`` or not, per run.
    final_error : numpy.ndarray, shape (N,)
        The ranking metric of the ok runs (larger is worse; NaN counts as the worst), e.g. ``|p_ed - p_e|`` at the end, m.
    count : int
        How many (at most N).
    t_final : numpy.ndarray, shape (N,), optional
        Time of each run's last row, s: orders the runs that are not ok.

    Returns
    -------
    list of int
        Run indices, worst first; ties keep the run order.
    """
    ok = np.array([s == "ok" for s in status], dtype=bool)
    err = np.nan_to_num(np.asarray(final_error, dtype=float).reshape(-1), nan=np.inf)
    t = np.zeros(ok.size) if t_final is None else np.asarray(t_final, dtype=float).reshape(-1)
    # sort keys, last one primary: not-ok first; among them the earliest stop; among ok ones the largest error
    order = np.lexsort((np.arange(ok.size), np.where(ok, -err, t), ok))
    return [int(i) for i in order[:max(0, int(count))]]


def select_entries(batch, selection: str | Sequence[int]) -> list[int]:
    """The runs of a batch a selection names (indices first, then the worst ones not yet named).

    Parameters
    ----------
    batch : BatchResult
    selection : str or sequence of int
        As :func:`parse_selection`, or indices.

    Raises
    ------
    ValueError
        An index outside the batch (the message says its size).
    """
    if isinstance(selection, str):
        indices, worst = parse_selection(selection)
    else:
        indices, worst = [int(i) for i in selection], 0
    n = len(batch)
    bad = [i for i in indices if not 0 <= i < n]
    if bad:
        raise ValueError(f"run index {bad[0]} is outside the batch (runs 0 .. {n - 1})")
    out = list(dict.fromkeys(indices))
    if worst:
        out += [i for i in worst_entries(batch.status, batch.ee_pos_err_norm, count=worst, t_final=batch.t_final) if i not in out]
    return out


def entry_dir(batch_dir: str | Path, index: int) -> Path:
    """The run directory of entry ``index`` of the batch in ``batch_dir``: ``<batch_dir>-run<index>`` beside it.

    A run directory holds no subdirectories (:func:`amv_codegen.sim.rundir.check_run_dir`), so
    an entry's is a sibling of the batch's.
    """
    batch_dir = Path(batch_dir)
    return batch_dir.with_name(f"{batch_dir.name}-run{int(index)}")


def write_entry_run(out_dir: str | Path, scenario=None, *, model=None, target=None, actuation: str | None = None,
                    figures: bool = False, gains=None, conditions=None):
    """Run one scenario alone (:func:`amv_codegen.sim.run`, C backend) and write its run directory with ``replay.html``.

    Parameters
    ----------
    out_dir : str or Path
        The run directory (new, empty or a previous run's: :func:`amv_codegen.sim.rundir.check_run_dir`).
    scenario : SimConfig, Scenario or path, optional
        As :func:`amv_codegen.sim.run`.
    model : Model, optional
        The run's model (with its payload); default the bundled benchmark.
    target : array_like, shape (3,) or (6,), optional
        EE target ``[x, y, z(, yaw, pitch, roll)]``, m and rad; default the scenario's.
    actuation : {"rotors", "ideal"}, optional
        As :func:`amv_codegen.sim.run`.
    figures : bool
        Also draw the PNG figures.
    gains : Gains or mapping, optional
        As :func:`amv_codegen.sim.run`.
    conditions : Conditions or mapping, optional
        Wind, drag, sensing and faults, as :func:`amv_codegen.sim.run`; default the scenario's.

    Returns
    -------
    (Path, Result)
        The run directory and the run.

    Raises
    ------
    RunDirError
        ``out_dir`` holds files this tool did not write (nothing is run).
    """
    from amv_codegen.replay.page import write_replay
    from amv_codegen.runtime.model import load_model
    from amv_codegen.sim import run
    from amv_codegen.sim.rundir import check_run_dir, write_run

    out_dir = Path(out_dir)
    check_run_dir(out_dir)
    model = load_model() if model is None else model
    result = run(scenario, model=model, target=target, actuation=actuation, gains=gains, conditions=conditions)
    write_run(result, out_dir, figures=figures)
    write_replay(out_dir, result, model=model)
    return out_dir, result
