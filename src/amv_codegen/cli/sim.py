"""``amv-sim`` (``python -m amv_codegen.sim``, ``python -m amv_codegen.cli.sim``): run the paper's simulation.

A thin layer over :func:`amv_codegen.sim.core.run`: parse and check the
options, load the scenario and gains files, run, write the run directory
(:func:`amv_codegen.sim.rundir.write_run`, with the figures of
:mod:`amv_codegen.sim.plots`, then ``replay.html`` by
:func:`amv_codegen.replay.write_replay`) and print a summary table.  The run directory
is complete or holds the marker ``INCOMPLETE``; ``--out`` may name a
previous run's directory (its files are replaced) but never one with other
files (see :mod:`amv_codegen.sim.rundir`).

Exit status (:mod:`amv_codegen.cli.common`)
-------------------------------------------
0
    The run finished (``result.status == "ok"``).
1
    The bundled model has not been generated (``make derive``).
2
    Bad input: an option value, a model, scenario or gains file, an
    ``--out`` that holds files other than a previous run's; a one-line
    message names the option or field and the value.  Nothing is run.  Also
    (after the run) a run directory that cannot be written (permission,
    disk full): one line; it leaves no directory or one holding ``INCOMPLETE``.
3
    The simulation diverged; the message says when and which state.  The
    log, summary and figures up to that point are still written.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import IO, Sequence

import numpy as np

from amv_codegen.cli.common import EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_FAILURE, EXIT_OK, BadInput, Parser, interruptible, parse_command_line, print_error
from amv_codegen.spec import integrators

__all__ = [
    "EXIT_OK",
    "EXIT_FAILURE",
    "EXIT_BAD_INPUT",
    "EXIT_DIVERGED",
    "PROG",
    "BadInput",
    "ProgressBar",
    "build_parser",
    "summary_rows",
    "format_summary",
    "main",
]

PROG = "python -m amv_codegen.sim"

#: The "time until the EE position error stays under" rows: (threshold in m, label, ``Result.summary()`` key).
SETTLE_THRESHOLDS = ((1e-2, "1 cm", "time_below_1cm_s"), (1e-3, "1 mm", "time_below_1mm_s"))


# --------------------------------------------------------------------------- option types


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def _finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m amv_codegen.sim``.

    Returns
    -------
    argparse.ArgumentParser
        Its ``error`` raises :class:`BadInput` instead of exiting.
    """
    p = Parser(
        prog=PROG,
        description=(
            "Simulate the aerial manipulation vehicle under the paper's hierarchical controller "
            "(CLIK -> position/attitude PIDs -> joint PD) and write a run directory with log.npz (the "
            "full-rate log), summary.json, the paper's Figures 4 and 5 (log.csv with --csv) and replay.html (the flight "
            "in 3D with its plots, offline in a browser). With no options: the paper's "
            "scenario on the bundled benchmark (pelican_2dof, 120 s at dt = 1 ms, RK4)."
        ),
        epilog=(
            "Exit status: 0 ok; 2 bad input (the message names the option or field and value; also an --out "
            "that holds other files or cannot be written); "
            "3 the simulation diverged (the log up to that point is still written)."
        ),
    )
    p.add_argument(
        "--model", metavar="DIR|NAME", default=None,
        help="generated model directory (written by `python -m derive MODEL.toml --out DIR`; DIR or "
        "DIR/<name>), or a bundled model's name (pelican_2dof, pelican_2dof_quadx, borinot). Default: the bundled benchmark generated/pelican_2dof. Its [scenario], [gains], "
        "[limits] and [controller] sections are the defaults of the run.",
    )
    p.add_argument(
        "--scenario", metavar="FILE", default=None,
        help="scenario TOML: any of [scenario] (duration, dt, base_position0, ee_position_desired, "
        "ee_euler_desired, integrator, ...), [gains], [limits], [controller]; keys it leaves out keep "
        "the model's values. Default: the model's own sections (the paper's task).",
    )
    p.add_argument(
        "--duration", metavar="S", type=_positive_float, default=None,
        help="simulated time in s (> 0). Default: the scenario's (120 s for the paper).",
    )
    p.add_argument(
        "--dt", metavar="S", type=_positive_float, default=None,
        help="integration step = control period in s (> 0). Default: the scenario's (0.001 s). "
        "Too long a step destabilises the sampled closed loop: the run then stops with exit status 3. "
        "A step above the stable bound (see --check-step) is warned about before the run.",
    )
    p.add_argument(
        "--check-step", action="store_true",
        help="check the step against the stable bound of the sampled closed loop (amv_codegen.cli.stepcheck: "
        "linearised at the target, for the run's integrator and for the plant integrated exactly) "
        "and warn when dt is above it. Done without this option whenever the run is not the model file's own "
        "scenario (gains, target, integrator, control_every) at its own or a shorter step.",
    )
    p.add_argument(
        "--integrator", choices=integrators.NAMES, default=None,
        help="fixed-step integrator, control held over the step. Default: the scenario's (rk4).",
    )
    p.add_argument(
        "--target", metavar="X", nargs="+", type=_finite_float, default=None,
        help="desired end-effector pose 'x y z [yaw pitch roll]': position in m (world frame, z up), "
        "optional ZYX attitude in rad; 3 or 6 numbers. Default: the scenario's "
        "(0.77587 0.5 1.3816, attitude 0 0 0).",
    )
    p.add_argument(
        "--trajectory", metavar="FILE", default=None,
        help="fly a time-varying end-effector reference instead of the set point (eq. (10) with its "
        "feed-forward): a CSV with the header t,x,y,z,yaw,pitch,roll (s, m, rad; optional rate columns "
        "dx,dy,dz,dyaw,dpitch,droll) or a TOML with a [trajectory] table (kind = file, waypoints, circle or "
        "lissajous). Default: the scenario's [trajectory], if any.",
    )
    p.add_argument(
        "--gains", metavar="FILE", default=None,
        help="gains TOML: a [gains] table or its sub-tables ([roll_pitch], [yaw], [xy], [z], [joint], "
        "[clik]) at top level; keys it leaves out keep the model's (the paper's published) gains.",
    )
    p.add_argument(
        "--out", metavar="DIR", default=None,
        help="run directory to write (created if needed): a new or empty directory, or one holding a previous "
        "run of this tool, whose files are then replaced (none of them is kept); a directory holding other "
        "files is refused (exit 2) and left untouched. While it is written it holds a file INCOMPLETE, "
        "removed once every file is in place. Default: runs/<scenario>-<YYYYmmdd-HHMMSS>/ under the current "
        "directory.",
    )
    p.add_argument(
        "--no-replay", action="store_true",
        help="do not write replay.html, the run's 3D replay page (offline, self-contained); "
        "`python -m amv_codegen.replay RUN_DIR` writes it later",
    )
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    p.add_argument(
        "--csv", action="store_true",
        help="also write log.csv, the log as a text table (one header row; floats as repr, flags 0/1), every "
        "control period unless --csv-every says otherwise. Off by default: text is slow and large (the 120 s "
        "run: ~5 s, 115 MB); log.npz always holds the full-rate log.",
    )
    p.add_argument(
        "--csv-every", metavar="N", type=_positive_int, default=None,
        help="write log.csv (implies --csv) with every N-th control period only (rows 0, N, 2N, ...); "
        "default 1. log.npz, the figures and the summary still use every period.",
    )
    p.add_argument(
        "--log-format", choices=("encoded", "plain"), default="encoded",
        help="log.npz's format: encoded (default; lossless, ~7 MB for the 120 s run: integer deltas, byte planes "
        "and zlib, see amv_codegen.sim.logcodec; read it with amv_codegen.sim.read_log) or plain (every array "
        "as it is, ~60 MB, for np.load alone).",
    )
    p.add_argument("--quiet", action="store_true", help="print only errors and warnings (e.g. the stable-step warning): no progress bar, no summary table")
    p.add_argument(
        "--gravity-compensation", action="store_true",
        help="add the arm joints' gravity torques to the joint PD (15). Off by default so the paper is "
        "reproduced as published (its PD then leaves a small steady EE position and pitch error: the arm "
        "sags under gravity; when the run converged, a note of the summary says how large).",
    )
    p.add_argument(
        "--conditions", metavar="FILE", default=None,
        help="TOML with [wind], [drag], [sensing], [motor] and [[fault]] (docs/conditions.md), over the scenario's; "
        "default: the scenario's (none: still air, the true state measured, no fault).",
    )
    p.add_argument(
        "--wind", metavar="V", nargs=3, type=_finite_float, default=None,
        help="a constant wind 'vx vy vz' in m/s (world frame): [wind] kind = \"constant\".",
    )
    p.add_argument(
        "--drag", metavar="C", nargs="+", type=_finite_float, default=None,
        help="quadratic drag of the base in N/(m/s)^2: one coefficient or 'cx cy cz' (body axes): [drag] coefficients.",
    )
    p.add_argument(
        "--noise-seed", metavar="N", type=int, default=None,
        help="seed of the sensing noise and of the Dryden gusts ([sensing] seed, [wind] seed).",
    )
    p.add_argument(
        "--backend", choices=("c", "python"), default="c",
        help="c (default): the generated C controller and integrator, the whole run inside one C call; "
        "python: the readable reference loop (amv_codegen.laws), much slower. Both compute the same "
        "trajectory up to floating-point rounding.",
    )
    p.add_argument(
        "--actuation", choices=("rotors", "ideal"), default=None,
        help="what drives the plant: rotors (default when the model has [[rotor]] tables: the command "
        "allocated to rotor thrusts, saturated and lagged) or ideal (the paper's thrust and moments). "
        "See docs/rotors.md.",
    )
    p.add_argument(
        "--coordinates", choices=("zyx", "freeflyer"), default=None,
        help="the base coordinates the plant integrates (default: the model file's [base] coordinates): zyx "
        "(the paper's Euler angles) or freeflyer (position, quaternion and body twist on SE(3), any attitude).",
    )
    p.add_argument(
        "--batch", metavar="TARGETS", default=None,
        help="run the scenario once per end-effector target listed in TARGETS (one 'x y z [yaw pitch roll]' "
        "per line), all in C over the cores (amv_codegen.sim.run_batch); writes batch.npz and "
        "batch_summary.json (final states) instead of per-run logs and figures.",
    )
    p.add_argument(
        "--threads", metavar="N", type=_positive_int, default=None,
        help="threads for --batch (default: one per core)",
    )
    p.add_argument(
        "--replays", metavar="SEL", default=None,
        help="with --batch: re-run the selected runs alone and write a run directory with log.npz, summary.json and "
        "replay.html for each, beside the batch's (<OUT>-run<i>). SEL is comma-separated run indices (0-based, the "
        "targets' order) and/or worst:N (the N worst: not finished first, then the largest final EE error), "
        "e.g. '0,3' or 'worst:3'.",
    )
    return p


# --------------------------------------------------------------------------- progress


class ProgressBar:
    """A text progress bar on a stream (stderr), shown only for runs that last.

    Called as ``bar(fraction)`` (the ``progress`` callback of
    :func:`amv_codegen.sim.core.run`).  Nothing is drawn until ``delay``
    seconds of wall time have passed, so short runs stay silent.  On a
    terminal the bar is redrawn in place (at most every ``interval`` s); on a
    pipe or file one line is written per 10 %.

    Parameters
    ----------
    total : float
        Simulated time of the run, s (for the ``t = ... / ... s`` display).
    stream : file-like, optional
        Default ``sys.stderr``.
    delay : float, optional
        Wall time before the bar first appears, s; default 2.
    interval : float, optional
        Minimum wall time between redraws on a terminal, s; default 0.1.
    width : int, optional
        Characters of the bar; default 30.
    """

    def __init__(self, total: float, stream: IO[str] | None = None, *, delay: float = 2.0,
                 interval: float = 0.1, width: int = 30):
        self.total = float(total)
        self.stream = stream if stream is not None else sys.stderr
        self.delay = float(delay)
        self.interval = float(interval)
        self.width = int(width)
        self.start = time.perf_counter()
        self.shown = False
        self._last_draw = -math.inf
        self._last_decile = -1
        try:
            self._tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            self._tty = False

    def __call__(self, fraction: float) -> None:
        """Report progress, ``fraction`` of the run done (clipped to [0, 1])."""
        now = time.perf_counter()
        elapsed = now - self.start
        if elapsed < self.delay:
            return
        frac = float(fraction)
        frac = min(max(frac, 0.0), 1.0) if math.isfinite(frac) else 0.0
        if self._tty:
            if now - self._last_draw < self.interval and frac < 1.0:
                return
            self._last_draw = now
            self.stream.write("\r" + self.line(frac, elapsed))
        else:
            decile = int(frac * 10)
            if decile <= self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(self.line(frac, elapsed) + "\n")
        self.shown = True
        self.stream.flush()

    def line(self, frac: float, elapsed: float) -> str:
        """The bar's text for ``frac`` done after ``elapsed`` s of wall time."""
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        eta = elapsed * (1.0 - frac) / frac if frac > 0 else math.nan
        eta_txt = f"{eta:5.1f} s left" if math.isfinite(eta) else ""
        return f"[{bar}] {100 * frac:5.1f}%  t = {frac * self.total:7.2f} / {self.total:.2f} s  {eta_txt}".rstrip()

    def close(self) -> None:
        """End the bar's line (on a terminal) if it was drawn."""
        if self.shown and self._tty:
            self.stream.write("\n")
            self.stream.flush()


# --------------------------------------------------------------------------- summary


def summary_rows(result) -> list[tuple[str, str]]:
    """The rows of the summary table, from ``result.summary()`` and the result's arrays.

    Parameters
    ----------
    result : Result

    Returns
    -------
    list of (label, value text)
        Final EE position error (norm and components, m), final EE attitude
        error (yaw, pitch, roll, mrad), time until the EE position error stays
        under 1 cm and 1 mm, peak tilt of the base, peak joint coordinates (rad for
        revolute joints, m for prismatic ones), wall
        time, real-time factor, the status (numerical health) and the task outcome
        (converged or not, with the tolerances used).
    """
    summary = result.summary()
    t = np.asarray(result.t, dtype=float)
    if t.size == 0:
        return [("status", summary["status"]), ("periods", "0")]
    pe, ae = result.ee_pos_err, result.ee_euler_err
    norm = np.linalg.norm(pe, axis=1)
    rows: list[tuple[str, str]] = [("simulated time", f"{t[-1]:.4g} s ({t.size} control periods)")]
    rows.append((
        "final EE position error",
        f"{norm[-1]:.3e} m  (x {pe[-1, 0]:+.2e}, y {pe[-1, 1]:+.2e}, z {pe[-1, 2]:+.2e} m)",
    ))
    rows.append((
        "final EE attitude error",
        f"yaw {1e3 * ae[-1, 0]:+.3f}, pitch {1e3 * ae[-1, 1]:+.3f}, roll {1e3 * ae[-1, 2]:+.3f} mrad",
    ))
    for _, label, key in SETTLE_THRESHOLDS:
        ts = summary[key]
        rows.append((f"EE error stays < {label} from", "not reached" if ts is None else f"{ts:.2f} s"))
    if summary["trajectory"] is not None:
        rows.append((f"EE tracking error ({summary['trajectory']})",
                     f"position RMS {summary['ee_pos_err_rms_m']:.3e} m, max {summary['ee_pos_err_max_m']:.3e} m; "
                     f"attitude RMS {1e3 * summary['ee_euler_err_rms_rad']:.3f} mrad, "
                     f"max {1e3 * summary['ee_euler_err_max_rad']:.3f} mrad"))
        for seg in summary["tracking_segments"]:
            if seg["ee_pos_err_rms_m"] is not None and len(summary["tracking_segments"]) > 1:
                rows.append((f"  {seg['t_from']:.4g}-{seg['t_to']:.4g} s",
                             f"position RMS {seg['ee_pos_err_rms_m']:.3e} m, max {seg['ee_pos_err_max_m']:.3e} m"))
    tilt = summary["peak_tilt_rad"]
    rows.append(("peak tilt", f"{tilt:.4g} rad ({math.degrees(tilt):.3g} deg)"))
    peaks, units = summary["peak_abs_q"], summary["joint_units"]
    if peaks:  # a prismatic joint's coordinate is a length
        label = "peak |joint angle|" if set(units) == {"rad"} else "peak |joint coordinate|"
        rows.append((label, ", ".join(f"q{j + 1} {p:.3g} {u}" for j, (p, u) in enumerate(zip(peaks, units)))))
    wall = summary["wall_time_s"]
    if math.isfinite(wall) and wall > 0:
        rows.append(("wall time", f"{wall:.3f} s"))
        rows.append(("real-time factor", f"{summary['real_time_factor']:.1f}x (simulated s per wall s)"))
    rows.append(("status", summary["status"]))
    tol = summary["convergence_tolerance"]
    rows.append(("task outcome", ("converged" if summary["converged"] else "NOT converged")
                 + f" (EE within {tol['position_m'] * 100:g} cm and {math.degrees(tol['attitude_rad']):g} deg"
                 f" over the last {tol['window']:.0%} of the run)"))
    return rows


def format_summary(result) -> str:
    """The summary table as text (rows of :func:`summary_rows`, then the summary's notes).

    Parameters
    ----------
    result : Result

    Returns
    -------
    str
        Lines ``label : value``; a ``note:`` line for every entry of
        ``result.summary()["notes"]`` (e.g. that the joint PD has no gravity
        compensation).
    """
    rows = summary_rows(result)
    width = max(len(k) for k, _ in rows)
    lines = [f"  {k.ljust(width)} : {v}" for k, v in rows]
    lines.extend(f"  note: {s}" for s in result.summary()["notes"])
    return "\n".join(lines)


# --------------------------------------------------------------------------- main


def _err(message: str) -> None:
    # the sim's error lines have always named the program; the format is cli.common's
    print_error(message, prog=PROG)


def _check_path(option: str, value: str | None, *, directory: bool | None) -> None:
    if value is None:
        return
    p = Path(value)
    if not p.exists():
        raise BadInput(f"{option} {value!r}: no such {'directory' if directory else 'file'}")
    if directory is False and not p.is_file():
        raise BadInput(f"{option} {value!r}: not a file")
    if directory is True and not p.is_dir():
        raise BadInput(f"{option} {value!r}: not a directory")


def _check_out(value: str | None) -> None:
    """Refuse an ``--out`` that cannot be a run directory before anything runs (:func:`~amv_codegen.sim.rundir.check_run_dir`)."""
    if value is None:
        return
    from amv_codegen.sim.rundir import RunDirError, check_run_dir

    try:
        check_run_dir(value)
    except RunDirError as exc:
        raise BadInput(f"--out: {exc}") from None
    except OSError as exc:
        raise BadInput(f"--out {value!r}: cannot read the directory: {exc.strerror or exc}") from None


def _model_dir(value: str) -> Path:
    """The generated model directory named by ``--model`` (a file inside one names its directory; a bare name a bundled model)."""
    p = Path(value)
    if len(p.parts) == 1 and not p.exists():
        return p  # a bundled model's name (``--model borinot``): load_model resolves it, or names the bundled ones
    if not p.exists():
        raise BadInput(f"--model {value!r}: no such directory")
    if p.is_file():
        if (p.parent / "MANIFEST.json").exists():
            return p.parent
        raise BadInput(
            f"--model {value!r}: expected a generated model directory (write one with "
            f"`python -m derive {value} --out DIR`, then pass DIR)"
        )
    return p


@interruptible(PROG)
def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` by default, which
        also means "called as the program" (``amv-sim``, ``python -m``): the
        process exits next, so the objects left are frozen for the garbage
        collector (:func:`gc.freeze`) before returning.  The interpreter's
        last collections would otherwise walk matplotlib's figures and every
        module's objects again, ~0.2 s of the 1.5 s of ``make sim``.

    Returns
    -------
    int
        :data:`EXIT_OK`, :data:`EXIT_BAD_INPUT` or :data:`EXIT_DIVERGED`
        (``--help`` returns 0; a missing bundled model :data:`EXIT_FAILURE`).
    """
    started: list = []  # the figure worker, if one was started: stopped on every way out
    try:
        return _main(argv, started)
    finally:
        for worker in started:
            worker.close()
        if argv is None:
            import gc

            gc.freeze()


def _main(argv: Sequence[str] | None, started: list) -> int:
    parser = build_parser()
    args, status = parse_command_line(parser, argv, prog=PROG)
    if args is None:
        return status

    worker = prefetch = None
    if not args.no_plots and args.batch is None:
        # matplotlib (~0.3 s) is imported by a forked worker on the other core while this process runs
        # (figures.FigureWorker; it draws the figures later); where it cannot fork, by a thread meanwhile
        from amv_codegen.sim.figures import FigureWorker

        worker = FigureWorker()
        started.append(worker)
        if not worker.alive:
            prefetch = _prefetch("amv_codegen.sim.plots")

    from amv_codegen.spec import config as cfgmod
    from amv_codegen.spec.model import ModelFileError

    try:
        if args.target is not None and len(args.target) not in (3, 6):
            raise BadInput(
                f"argument --target: expected 3 numbers (x y z) or 6 (x y z yaw pitch roll), "
                f"got {len(args.target)}: " + " ".join(repr(v) for v in args.target)
            )
        model_dir = None if args.model is None else _model_dir(args.model)
        _check_path("--scenario", args.scenario, directory=False)
        _check_path("--gains", args.gains, directory=False)
        _check_path("--trajectory", args.trajectory, directory=False)
        if args.trajectory is not None and args.target is not None:
            raise BadInput("--trajectory and --target both give the end-effector reference: use one")
        _check_out(args.out)
        batch_targets = None
        if args.batch is not None:
            from amv_codegen.cli.batch import read_targets

            _check_path("--batch", args.batch, directory=False)
            if args.trajectory is not None:
                raise BadInput("--batch runs set points: do not combine it with --trajectory")
            if args.target is not None or args.backend != "c":
                raise BadInput("--batch runs its own targets in C: do not combine it with --target or --backend python")
            batch_targets = read_targets(args.batch)
            if args.csv or args.csv_every is not None or args.log_format != "encoded":
                raise BadInput("--csv, --csv-every and --log-format apply to single runs: --batch writes no per-run logs")
        elif args.threads is not None:
            raise BadInput("--threads applies to --batch only")
        elif args.replays is not None:
            raise BadInput("--replays applies to --batch only (a single run writes its replay.html itself)")
        if args.replays is not None:
            from amv_codegen.replay.entries import parse_selection

            try:
                parse_selection(args.replays)
            except ValueError as exc:
                raise BadInput(f"--replays: {exc}") from None
            if args.no_replay:
                raise BadInput("--replays writes replay pages: do not combine it with --no-replay")
        model = _load_model(model_dir)
        setup = _prepare(args, model, cfgmod)
    except BadInput as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    except _NoBundledModel as exc:
        _err(str(exc))
        return EXIT_FAILURE
    except (cfgmod.ConfigError, ModelFileError, ValueError) as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT

    from amv_codegen.sim.rundir import RUNS_ROOT, RunDirError, new_run_dir

    if batch_targets is not None:
        from amv_codegen.cli.batch import run_batch_cli

        try:
            return run_batch_cli(batch_targets, model=model, setup=setup, threads=args.threads, actuation=args.actuation,
                                 out_dir=None if args.out is None else Path(args.out), quiet=args.quiet,
                                 replays=args.replays)
        except RunDirError as exc:  # checked before the run; something else wrote into it meanwhile
            _err(f"--out: {exc}")
            return EXIT_BAD_INPUT
        except (cfgmod.ConfigError, ModelFileError, ValueError) as exc:
            _err(str(exc))
            return EXIT_BAD_INPUT
        except OSError as exc:
            _err(f"--out {str(args.out or RUNS_ROOT)!r}: cannot write the run directory: {exc.strerror or exc}")
            return EXIT_BAD_INPUT

    from amv_codegen.cli.stepcheck import warn_step
    from amv_codegen.sim.core import run

    warn_step(model, setup, force=args.check_step)
    scenario = setup["scenario"]
    bar = None if args.quiet else ProgressBar(scenario.duration)
    try:
        result = run(setup["config"], model=model, progress=bar, backend=args.backend, actuation=args.actuation,
                     coordinates=args.coordinates)
    except (cfgmod.ConfigError, ModelFileError) as exc:
        # a value the command line set is reported under its option, not the file it overrode
        given = {"scenario.duration": ("--duration", args.duration), "scenario.dt": ("--dt", args.dt)}
        option, value = given.get(getattr(exc, "field", ""), (None, None))
        _err(f"{option} {value!r}: {exc.problem}" if value is not None else str(exc))
        return EXIT_BAD_INPUT
    finally:
        if bar is not None:
            bar.close()

    from amv_codegen.sim.rundir import write_run

    if prefetch is not None:  # done by now; a process without other threads may draw the figures in parallel
        prefetch.join()
    # The replay page's text is built on a thread while write_run encodes the log (zlib releases the GIL) and
    # waits for the figure worker, instead of after them; only with the worker, since write_run forks its own
    # figure children only in a process without other threads.
    page = None if args.no_replay else _ReplayPage(result, model, csv=args.csv or args.csv_every is not None,
                                                   background=worker is not None and worker.alive)
    out_dir = None if args.out is None else Path(args.out)
    try:
        if out_dir is None:  # made only now: a run that never started leaves no directory behind
            out_dir = new_run_dir(scenario.name)
        write_run(result, out_dir, figures=not args.no_plots, csv=args.csv or args.csv_every is not None,
                  csv_every=args.csv_every or 1, log_format=args.log_format, figure_worker=worker)
    except RunDirError as exc:  # checked before the run; something else wrote into it meanwhile
        _err(f"--out: {exc}")
        return EXIT_BAD_INPUT
    except OSError as exc:
        _err(f"--out {str(out_dir or RUNS_ROOT)!r}: cannot write the run directory: {exc.strerror or exc}")
        return EXIT_BAD_INPUT
    if page is not None:  # the 3D replay page, added to the finished run directory
        try:
            page.write(out_dir)
        except (RunDirError, OSError) as exc:
            _err(f"{str(out_dir)!r}: cannot write replay.html: {getattr(exc, 'strerror', None) or exc}")
            return EXIT_BAD_INPUT

    if not args.quiet:
        print(f"scenario '{scenario.name}' on model '{getattr(model, 'name', '?')}': run directory {out_dir}")
        print(format_summary(result))
    if result.status == "diverged":
        t = np.asarray(result.t, dtype=float)
        detail = result.divergence or (f"t = {t[-1]:.6g} s" if t.size else "in the first period")
        _err(f"the simulation diverged: {detail}; log up to that point written to {out_dir}")
        return EXIT_DIVERGED
    return EXIT_OK


class _ReplayPage:
    """``replay.html`` of a run just simulated, its text built on a thread (``background``) or when written.

    What :func:`amv_codegen.replay.write_replay` does, split so that the page's
    text (~0.1 s of numpy, base64 and JSON for the 120 s run) is made while
    :func:`~amv_codegen.sim.rundir.write_run` runs; the page names the log file
    ``write_run`` writes (``log.npz``, always).
    """

    def __init__(self, result, model, *, csv: bool, background: bool):
        import threading

        from amv_codegen.replay.run import LOG_FILES

        written = {"log.npz", "log.csv"} if csv else {"log.npz"}
        self._args = (result, model)
        self._log_name = next(f for f in LOG_FILES if f in written)
        self._html: str | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._build, daemon=True) if background else None
        if self._thread is not None:
            self._thread.start()

    def _build(self) -> None:
        from amv_codegen.replay.page import replay_html

        try:
            self._html = replay_html(*self._args, log_name=self._log_name)
        except BaseException as exc:  # raised again in write(), in the main thread
            self._error = exc

    def write(self, out_dir: Path) -> Path:
        """Write the page into the finished run directory ``out_dir``, recorded in its ``RUN.json``."""
        from amv_codegen.replay.page import REPLAY_FILE, is_replay
        from amv_codegen.sim.rundir import add_run_file

        if self._thread is not None:
            self._thread.join()
        else:
            self._build()
        if self._error is not None:
            raise self._error
        html = self._html

        def writer(path: Path) -> None:
            with open(path, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(html)

        return add_run_file(out_dir, REPLAY_FILE, writer, ours=is_replay)


def _prefetch(module: str):
    """Import ``module`` in a background thread (a daemon: it never delays the exit); returns the thread.

    matplotlib takes ~0.4 s to import, as long as the whole 120 s run in C, which
    releases the GIL: importing it meanwhile on another core takes that time off
    ``make sim``.  A module's ``warm_up()``, if it has one, is called too
    (:func:`amv_codegen.sim.plots.warm_up`).  The import lock makes the later ``import`` wait for this one; an
    error here is ignored, and raised by that import instead.
    """
    import importlib
    import threading

    def load() -> None:
        try:
            loaded = importlib.import_module(module)
            warm = getattr(loaded, "warm_up", None)  # plots: the mathtext parser, once for every forked figure
            if warm is not None:
                warm()
        except Exception:  # noqa: BLE001 - the foreground import reports it
            pass

    thread = threading.Thread(target=load, name=f"prefetch-{module}", daemon=True)
    thread.start()
    return thread


class _NoBundledModel(Exception):
    """The bundled model has not been generated (``make derive``)."""


def _load_model(model_dir: Path | None):
    """Load the runtime model; a bad ``--model`` is :class:`BadInput`."""
    from amv_codegen.runtime.model import load_model

    if model_dir is None:
        try:
            return load_model()
        except FileNotFoundError as exc:
            raise _NoBundledModel(str(exc)) from None
    try:
        return load_model(model_dir)
    except FileNotFoundError as exc:
        raise BadInput(f"--model {str(model_dir)!r}: {exc}") from None
    except ValueError as exc:
        raise BadInput(f"--model {str(model_dir)!r}: {exc}") from None


def _prepare(args, model, cfgmod) -> dict:
    """Load the configuration files and apply the command-line overrides.

    Parameters
    ----------
    args : argparse.Namespace
    model : Model
        Its ``[scenario]``, ``[gains]``, ``[limits]``, ``[controller]`` are the defaults.
    cfgmod : module
        :mod:`amv_codegen.spec.config`.

    Returns
    -------
    dict
        ``scenario``, ``gains``, ``limits``, ``options`` and ``config`` (all of them as one
        :class:`~amv_codegen.spec.config.SimConfig`, with the file they came from).

    Raises
    ------
    ConfigError, ModelFileError
        Bad file or value (the message names file, field and value).
    BadInput
        A command-line override the scenario rejects.
    """
    cfg = cfgmod.config_from_spec(model.spec)
    if args.scenario is not None:
        cfg = cfgmod.load_config(args.scenario, base=cfg)
    gains = cfg.gains if args.gains is None else cfgmod.load_gains(args.gains, base=cfg.gains)

    changes = {}
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.dt is not None:
        changes["dt"] = args.dt
    if args.integrator is not None:
        changes["integrator"] = args.integrator
    if args.target is not None:
        changes["ee_position_desired"] = tuple(args.target[:3])
        if len(args.target) == 6:
            changes["ee_euler_desired"] = tuple(args.target[3:])
    scenario = cfg.scenario
    if changes:
        try:
            scenario = dataclasses.replace(scenario, **changes)
        except cfgmod.ConfigError as exc:
            field = exc.field.split(".")[-1].split("[")[0]
            option = {
                "duration": "--duration", "dt": "--dt", "integrator": "--integrator",
                "ee_position_desired": "--target", "ee_euler_desired": "--target",
            }.get(field, exc.field)
            raise BadInput(f"{option} {exc.value!r}: {exc.problem}") from None
    options = cfg.options
    if args.gravity_compensation:
        options = dataclasses.replace(options, gravity_compensation=True)
    # the whole configuration, remembering the file it came from: errors found against the model
    # (a q0 of the wrong length, a tilted start) then name that file
    config = dataclasses.replace(cfg, scenario=scenario, gains=gains, options=options,
                                 conditions=_conditions(args, cfg.conditions, cfgmod))
    if args.trajectory is not None:
        from amv_codegen.spec.trajectory import load_trajectory

        config = dataclasses.replace(config, trajectory=load_trajectory(args.trajectory))
    return {"scenario": scenario, "gains": gains, "limits": cfg.limits, "options": options, "config": config}


def _conditions(args, base, cfgmod):
    """The run's conditions: the scenario's, then --conditions FILE, then --wind, --drag, --noise-seed."""
    from amv_codegen.spec.conditions import conditions_from_dict

    cond = base
    if getattr(args, "conditions", None) is not None:
        data = cfgmod._read_toml(args.conditions)
        for k in data:
            if k not in ("wind", "drag", "sensing", "motor", "fault"):
                raise cfgmod.ConfigError(args.conditions, k, data[k],
                                         "unknown section (allowed: wind, drag, sensing, motor, fault)")
        cond = conditions_from_dict(data, source=args.conditions, base=cond)
    over = {}
    if getattr(args, "wind", None) is not None:
        over["wind"] = {"kind": "constant", "velocity": list(args.wind)}
    if getattr(args, "drag", None) is not None:
        if len(args.drag) not in (1, 3) or any(c < 0 for c in args.drag):
            raise BadInput(f"--drag {' '.join(map(str, args.drag))}: expected 1 or 3 coefficients >= 0")
        over["drag"] = {"coefficients": args.drag[0] if len(args.drag) == 1 else list(args.drag)}
    if getattr(args, "noise_seed", None) is not None:
        if args.noise_seed < 0:
            raise BadInput(f"--noise-seed {args.noise_seed}: expected an integer >= 0")
        over.setdefault("wind", {})["seed"] = args.noise_seed
        over["sensing"] = {"seed": args.noise_seed}
    if over:
        try:
            cond = conditions_from_dict(over, source="<arguments>", base=cond)
        except cfgmod.ConfigError as exc:
            raise BadInput(f"{exc.field} {exc.value!r}: {exc.problem}") from None
    return cond


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
