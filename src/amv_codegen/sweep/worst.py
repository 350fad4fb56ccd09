"""One run of a sweep alone, as ``amv-sim`` would fly it: ``--only`` and the report's worst cases, with a replay page.

A sweep stores metrics, not logs.  Run ``i`` re-run alone through
:func:`amv_codegen.sim.run` with its inputs (:func:`amv_codegen.sweep.chunk.run_inputs`:
scenario, target, payload, inertial parameters, conditions) is the same C rollout as its chunk's batch, so its log
is that run's, and its run directory (``log.npz``, ``summary.json``,
``replay.html``) shows it.  At the end of a sweep, :func:`write_worst` writes one
for each worst case of the summary, under ``worst/run<i>/`` of the output directory.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["WORST_DIR", "run_alone", "write_worst"]

from amv_codegen.sweep.store import WORST as WORST_DIR


def run_alone(plan, run: int, *, out_dir: str | Path, figures: bool = False):
    """Run ``run`` of ``plan`` alone and write its run directory with ``replay.html``.

    Parameters
    ----------
    plan : SweepPlan
    run : int
        0 <= run < ``plan.n_runs``.
    out_dir : str or Path
        A new, empty or previous run directory.
    figures : bool
        Also draw the PNG figures.

    Returns
    -------
    (Path, Result)

    Raises
    ------
    ValueError
        ``run`` is outside the sweep.
    RunDirError
        ``out_dir`` holds files this tool did not write (nothing is run).
    """
    from amv_codegen.replay.entries import write_entry_run
    from amv_codegen.sweep.chunk import run_inputs, run_model

    if not 0 <= run < plan.n_runs:
        raise ValueError(f"run {run} is outside the sweep (runs 0 .. {plan.n_runs - 1})")
    kw = run_inputs(plan.config, plan.bindings, plan.values, run)
    return write_entry_run(out_dir, kw["scenario"], model=run_model(plan.model, kw), target=kw.get("target"),
                           conditions=kw.get("conditions"), figures=figures)


def write_worst(plan, summary: dict, *, out_dir: str | Path) -> dict:
    """A run directory with ``replay.html`` for each of ``summary["worst"]``, in ``out_dir / worst / run<i>``.

    Each entry of ``summary["worst"]`` gets ``"replay"``: the page's path relative to
    ``out_dir`` (what ``report.md`` links to).  The directory ``worst`` is replaced.

    Returns
    -------
    dict
        ``summary``, updated.
    """
    import shutil

    root = Path(out_dir) / WORST_DIR
    if root.is_dir() and not root.is_symlink():
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    for w in summary.get("worst", []):
        path, _ = run_alone(plan, int(w["run"]), out_dir=root / f"run{int(w['run'])}")
        w["replay"] = (path / "replay.html").relative_to(Path(out_dir)).as_posix()
    return summary
