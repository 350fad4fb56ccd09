"""The names of a run directory's files, importable without matplotlib or the writers of :mod:`amv_codegen.sim.rundir`.

:mod:`amv_codegen.sim.rundir` writes these files and :mod:`amv_codegen.sim.plots` draws the figures;
both take the names from here, so neither imports the other at module level.
"""

from __future__ import annotations

__all__ = ["RUN_FILES", "CSV_FILE", "FIGURE_FILES", "ROTOR_FIGURE", "FIGURE_INPUTS", "figure_files"]

#: The files of a run directory written by :func:`amv_codegen.sim.rundir.write_run` (``log.csv``, :data:`CSV_FILE`, when asked for,
#: and the figures, :data:`FIGURE_FILES`, come after them).
RUN_FILES: tuple[str, ...] = ("log.npz", "summary.json")
#: The CSV table of the log, written by :func:`amv_codegen.sim.rundir.write_run` only with ``csv=True``.
CSV_FILE = "log.csv"
#: The figures of a run directory (drawn by :mod:`amv_codegen.sim.plots`, named here so that
#: a run directory's files are known without importing matplotlib).
FIGURE_FILES: tuple[str, ...] = ("fig4_ee_position_error.png", "fig5_ee_attitude_error.png", "base_and_joints.png")
#: The figure of a run flown on rotors, after :data:`FIGURE_FILES`.
ROTOR_FIGURE = "rotor_thrusts.png"
#: What the figures read of a result (:class:`amv_codegen.sim.figures.FigureWorker` sends only these to the process drawing them).
FIGURE_INPUTS = ("t", "chi", "ee_pos", "ee_euler", "ee_pos_err", "ee_euler_err", "ee_pos_ref", "ee_euler_ref",
                 "reference", "target", "status", "divergence", "joint_units", "rotor_thrust", "rotor_saturation",
                 "rotor_limits")


def figure_files(result) -> tuple[str, ...]:
    """The figures of ``result``'s run directory: :data:`FIGURE_FILES`, and :data:`ROTOR_FIGURE` for a run on rotors."""
    return FIGURE_FILES + ((ROTOR_FIGURE,) if getattr(result, "rotor_thrust", None) is not None else ())
