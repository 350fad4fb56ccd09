"""``amv-sweep SPEC.toml --out DIR`` (``python -m amv_codegen.sweep``): a Monte-Carlo or grid study, by chunks, resumable.

Examples::

    amv-sweep study.toml --out runs/study                      # local threads (one per core)
    amv-sweep study.toml --out runs/study --dask local --workers 2   # a LocalCluster of 2 worker processes
    amv-sweep study.toml --out runs/study --scheduler tcp://head:8786  # any running Dask cluster
    amv-sweep study.toml --out runs/study --resume             # after a kill: only the unfinished chunks
    amv-sweep study.toml --only 17 --out runs/run17            # run 17 alone, as amv-sim would (with replay.html)

The specification format is documented in :mod:`amv_codegen.sweep.spec`; the
output directory in :mod:`amv_codegen.sweep.store`.  Progress (runs done,
rate, ETA) goes to stderr, the summary line to stdout, ``summary.json``,
``report.md`` and ``sweep.png`` (unless ``--no-plot``) into the output directory,
and for each worst case of the report a run directory ``worst/run<i>/`` with its
log and ``replay.html`` (unless ``--no-replays``; :mod:`amv_codegen.sweep.worst`).

Exit status: 0 done (whatever fraction of the runs diverged: see the
summary), 1 a failure (a worker's error, the ``sweep`` extra missing), 2 bad
input (the specification, the model, the output directory; nothing is run
or changed), 3 ``--only`` of a run that diverges.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from amv_codegen.cli.common import EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_FAILURE, EXIT_OK, BadInput, Parser, interruptible, parse_command_line, print_error

__all__ = ["main", "build_parser"]

PROG = "amv-sweep"


def build_parser() -> Parser:
    p = Parser(prog=PROG, description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", help="sweep specification (TOML)")
    p.add_argument("--out", required=True, help="output directory (new or empty; or this sweep's, with --resume)")
    p.add_argument("--dask", choices=("local",), help="run on a Dask LocalCluster of worker processes")
    p.add_argument("--workers", type=int, help="threads (default backend) or Dask worker processes; default: the cores")
    p.add_argument("--scheduler", help="run on the Dask cluster of this scheduler address (tcp://HOST:8786)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out: only the unfinished chunks")
    p.add_argument("--only", type=int, metavar="RUN", help="run one run of the sweep alone and write its run directory")
    p.add_argument("--no-plot", action="store_true", help="no sweep.png (success rate and metrics against each parameter)")
    p.add_argument("--no-compact", action="store_true",
                   help="keep metrics.parquet/ as one part per chunk (default: merged into one file at the end and on --resume)")
    p.add_argument("--no-replays", action="store_true",
                   help="do not re-run the report's worst cases alone into worst/run<i>/ (log.npz, summary.json, replay.html)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


class _Printer:
    """Progress on stderr: one rewritten line on a terminal, else a line at most every second."""

    def __init__(self, name: str):
        self.name = name
        self.tty = sys.stderr.isatty()
        self.last = 0.0

    def __call__(self, prog) -> None:
        now = time.monotonic()
        final = prog.done_chunks == prog.total_chunks
        if self.tty:
            print(f"\rsweep {self.name}: {prog.line()}\033[K", end="\n" if final else "", file=sys.stderr, flush=True)
        elif final or now - self.last >= 1.0:
            print(f"sweep {self.name}: {prog.line()}", file=sys.stderr, flush=True)
            self.last = now


def _only(plan, run: int, out: str, quiet: bool) -> int:
    from amv_codegen.sim.rundir import RunDirError, check_run_dir
    from amv_codegen.sweep.worst import run_alone

    if not 0 <= run < plan.n_runs:
        raise BadInput(f"--only {run}: the sweep has runs 0 .. {plan.n_runs - 1}")
    try:
        check_run_dir(out)
    except RunDirError as exc:
        raise BadInput(f"--out: {exc}") from None
    _, res = run_alone(plan, run, out_dir=out)
    if not quiet:
        print(f"run {run} of sweep '{plan.spec.name}' ({plan.run_parameters(run)}): {res.status}, final EE error "
              f"{float(res.ee_pos_err_norm[-1]):.4g} m; run directory {out}")
    return EXIT_OK if res.status == "ok" else EXIT_DIVERGED


@interruptible(PROG)
def main(argv=None) -> int:
    """Entry point of ``amv-sweep``; returns the exit status."""
    parser = build_parser()
    args, status = parse_command_line(parser, argv, prog=PROG)
    if args is None:
        return status
    from amv_codegen.runtime.model import GeneratedModelError
    from amv_codegen.spec.validate import SpecError
    from amv_codegen.sweep import MissingExtra
    from amv_codegen.sweep.plan import plan_sweep
    from amv_codegen.sweep.spec import load_sweep_spec
    from amv_codegen.sweep.store import OutputDirError

    try:
        if args.workers is not None and args.workers < 1:
            raise BadInput(f"--workers must be >= 1, got {args.workers}")
        if args.scheduler is not None and (args.dask or args.workers is not None):
            raise BadInput("--scheduler connects to a running cluster: do not combine it with --dask or --workers")
        if args.scheduler is not None and not args.scheduler.strip():
            raise BadInput("--scheduler: expected an address such as tcp://HOST:8786")
        if args.only is not None and (args.dask or args.scheduler or args.resume):
            raise BadInput("--only runs one run here: do not combine it with --dask, --scheduler or --resume")
        try:
            plan = plan_sweep(load_sweep_spec(args.spec))
        except (GeneratedModelError, FileNotFoundError, NotADirectoryError) as exc:
            raise BadInput(f"{args.spec}: sweep.model: {exc}") from None
        if args.only is not None:
            return _only(plan, args.only, args.out, args.quiet)
        from amv_codegen.sweep.execute import run_sweep

        backend = "dask" if (args.dask or args.scheduler) else "threads"
        summary = run_sweep(plan, args.out, backend=backend, workers=args.workers, scheduler=args.scheduler or "local",
                            resume=args.resume, progress=None if args.quiet else _Printer(plan.spec.name),
                            plot=not args.no_plot, replays=not args.no_replays, compact=not args.no_compact)
    except (BadInput, SpecError, OutputDirError) as exc:
        print_error(exc, prog=PROG)
        return EXIT_BAD_INPUT
    except MissingExtra as exc:
        print_error(exc, prog=PROG)
        return EXIT_FAILURE
    except ConnectionError as exc:  # before anything was written
        print_error(exc, prog=PROG)
        return EXIT_FAILURE
    except (RuntimeError, OSError) as exc:
        print_error(f"the sweep failed: {exc} (finished chunks are kept: rerun with --resume)", prog=PROG)
        return EXIT_FAILURE
    if not args.quiet:
        print(f"sweep '{summary['name']}': {summary['runs']} runs, {summary['ok']} ok, {summary['not_ok']} not ok; "
              f"{summary['chunks_run_this_session']} chunks run on {summary['backend']} in {summary['wall_time_s']:.1f} s; "
              f"results in {Path(args.out) / 'results.zarr'} and {Path(args.out) / 'metrics.parquet'}, "
              f"summary {Path(args.out) / 'summary.json'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
