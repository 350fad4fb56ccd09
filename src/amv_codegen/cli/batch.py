"""``amv-sim --batch TARGETS`` (``python -m amv_codegen.sim --batch TARGETS``): many runs of one scenario, one per EE target.

The targets file has one target per line, ``x y z`` or ``x y z yaw pitch
roll`` (m, rad; separated by spaces or commas; ``#`` starts a comment).  Every
other option (``--scenario``, ``--gains``, ``--duration``, ``--dt``,
``--integrator``, ``--gravity-compensation``, ``--model``) applies to all
runs; ``--threads`` sets the thread count.  The run directory receives
``batch.npz`` (targets, status, rows, final chi/dchi, final EE position and
error) and ``batch_summary.json``; no per-run logs or figures.  It is
written as every run directory is (:class:`amv_codegen.sim.rundir.RunDirectory`):
complete or marked ``INCOMPLETE``, a previous run's files replaced.

``--replays SEL`` (run indices and/or ``worst:N``,
:func:`amv_codegen.replay.entries.parse_selection`) re-runs the selected runs
alone (:func:`amv_codegen.sim.run`, the same C rollout, so the same log) and
writes a run directory for each beside the batch's, ``<OUT>-run<i>``, with
``log.npz``, ``summary.json`` and ``replay.html``; ``batch_summary.json``
lists them under ``replays``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from amv_codegen.cli.common import EXIT_DIVERGED, EXIT_OK
from amv_codegen.spec.files import TABLE_FILE_LIMIT, InputFileError, read_input

__all__ = ["read_targets", "run_batch_cli"]


def read_targets(path: str | Path) -> list[np.ndarray]:
    """The targets of a targets file; ValueError naming the line on a bad one."""
    out = []
    try:
        text = read_input(path, field="--batch", limit=TABLE_FILE_LIMIT).decode("utf-8")
    except InputFileError as exc:
        raise ValueError(f"--batch {str(path)!r}: {exc.problem}") from None
    except UnicodeDecodeError:
        raise ValueError(f"--batch {str(path)!r}: not a UTF-8 text file") from None
    for no, line in enumerate(text.splitlines(), 1):
        body = line.split("#", 1)[0].replace(",", " ").split()
        if not body:
            continue
        try:
            vals = np.array([float(v) for v in body])
        except ValueError:
            raise ValueError(f"--batch {str(path)!r}, line {no}: expected numbers, got {line.strip()!r}") from None
        if vals.size not in (3, 6) or not np.all(np.isfinite(vals)):
            raise ValueError(f"--batch {str(path)!r}, line {no}: expected 3 (x y z) or 6 (x y z yaw pitch roll) "
                             f"finite numbers, got {line.strip()!r}")
        out.append(vals)
    if not out:
        raise ValueError(f"--batch {str(path)!r}: no targets (one 'x y z [yaw pitch roll]' per line)")
    return out


def run_batch_cli(targets: list, *, model, setup: dict, threads: int | None, out_dir: Path | None, quiet: bool,
                  actuation: str | None = None, replays: str | None = None) -> int:
    """Run the batch and write the run directory.

    Parameters
    ----------
    targets : list of numpy.ndarray
        As :func:`read_targets` returns them.
    model : Model
    setup : dict
        ``scenario``, ``gains``, ``limits``, ``options`` (of ``amv-sim``'s options).
    threads : int or None
    actuation : str or None
        ``--actuation`` (None: rotors when the model has them).
    out_dir : Path or None
        The run directory (``--out``); None: a new ``runs/<scenario>-batch-<YYYYmmdd-HHMMSS>/``
        (:func:`amv_codegen.sim.rundir.new_run_dir`), made once the batch has run.
    quiet : bool
    replays : str or None
        ``--replays``: the runs to re-run alone with a replay page each
        (:func:`amv_codegen.replay.entries.parse_selection`).

    Returns
    -------
    int
        :data:`~amv_codegen.cli.common.EXIT_OK` when every run finished,
        :data:`~amv_codegen.cli.common.EXIT_DIVERGED` when one diverged.
    """
    from amv_codegen.replay.entries import entry_dir, parse_selection, select_entries, write_entry_run
    from amv_codegen.sim.batch import run_batch
    from amv_codegen.sim.rundir import RunDirectory, check_run_dir, new_run_dir

    scn = setup["scenario"]
    n = len(targets)
    if replays is not None:  # indices checked before anything runs
        indices, _ = parse_selection(replays)
        bad = [i for i in indices if i >= n]
        if bad:
            raise ValueError(f"--replays: run index {bad[0]} is outside the batch (runs 0 .. {n - 1}, one per target)")
        if out_dir is not None:
            for i in indices:
                check_run_dir(entry_dir(out_dir, i))
    res = run_batch([setup["config"]] * n, targets=targets, model=model, threads=threads, actuation=actuation)
    if out_dir is None:
        out_dir = new_run_dir(f"{scn.name}-batch")
    arrays = dict(
        targets=res.targets, status=np.array(res.status), stop_reason=np.array(res.stop_reason),
        rows=res.rows, t_final=res.t_final, chi=res.chi, dchi=res.dchi, ee_pos=res.ee_pos, ee_pos_err=res.ee_pos_err,
    )
    if res.rotor_thrust is not None:  # rotor runs only: the ideal batch files stay as they were
        arrays["rotor_thrust"] = res.rotor_thrust
    err = res.ee_pos_err_norm
    ok = np.array([s == "ok" for s in res.status])
    summary = {
        "scenario": scn.name,
        "model": str(getattr(model, "name", "")),
        "runs": len(res),
        "ok": int(ok.sum()),
        "diverged": [int(i) for i in np.flatnonzero(~ok)],
        "duration_s": scn.duration,
        "dt_s": scn.dt,
        "integrator": scn.integrator,
        "threads": res.threads,
        "wall_time_s": round(res.wall_time, 4),
        **({"actuation": res.actuation} if res.rotor_thrust is not None else {}),
        "final_ee_pos_err_m": {
            "median": float(np.median(err[ok])) if ok.any() else None,
            "max": float(np.max(err[ok])) if ok.any() else None,
        },
    }
    chosen = select_entries(res, replays) if replays is not None else []
    if chosen:
        summary["replays"] = {str(i): str(entry_dir(out_dir, i).name) for i in chosen}
    with RunDirectory(out_dir, ("batch.npz", "batch_summary.json")) as run_dir:
        run_dir.write("batch.npz", lambda path: np.savez_compressed(path, **arrays))
        run_dir.write("batch_summary.json", lambda path: path.write_text(json.dumps(summary, indent=2) + "\n"))
    if not quiet:
        med = summary["final_ee_pos_err_m"]["median"]
        print(f"batch of {len(res)} runs of scenario '{scn.name}' ({scn.duration:g} s each) on {res.threads} threads "
              f"in {res.wall_time:.2f} s: {summary['ok']} ok, {len(summary['diverged'])} diverged; "
              + (f"median final EE error {med * 1e3:.3g} mm; " if med is not None else "")
              + f"run directory {out_dir}")
    for i in chosen:  # each entry alone: the same rollout as in the batch, now with its full-rate log
        path, r = write_entry_run(entry_dir(out_dir, i), setup["config"], model=model, target=targets[i],
                                  actuation=actuation)
        if not quiet:
            print(f"run {i} ({r.status}, final EE error {float(r.ee_pos_err_norm[-1]):.4g} m): {path / 'replay.html'}")
    return EXIT_OK if ok.all() else EXIT_DIVERGED
