"""``amv-pil`` / ``python -m amv_codegen.pil`` / ``make pil``: a processor-in-the-loop run into a run directory.

The firmware controller, cross-compiled for the Cortex-M4F, runs under ``qemu-system-arm -M
mps2-an386`` and exchanges one measurement and one command frame with the simulator per control
period over UART0 (docs/pil.md).  The run directory is ``amv-sim``'s (log.npz, summary.json with
its ``processor_in_the_loop`` section, figures, replay.html) plus ``pil.npz``, the link's log per
period.  Exit status: 0 ok, 1 the link or the tools failed (one line says why), 2 bad input,
3 the run diverged.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from amv_codegen.cli.common import EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_FAILURE, EXIT_OK, BadInput, Parser, print_error

PROG = "amv-pil"


def _probability(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1), got {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1), got {text!r}")
    return v


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (v > 0.0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def build_parser() -> Parser:
    p = Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", help="scenario file (TOML); default the model's own scenario")
    p.add_argument("--model", help="generated model directory (default the bundled pelican_2dof)")
    p.add_argument("--duration", type=_positive, help="simulated time, s (default the scenario's)")
    p.add_argument("--out", help="run directory (default runs/<scenario>-pil-<time>)")
    p.add_argument("--timeout", type=_positive, default=2.0,
                   help="seconds to wait for one period's reply before it is lost (default 2)")
    p.add_argument("--max-lost", type=_count, default=10,
                   help="consecutive lost periods that stop the run (default 10)")
    p.add_argument("--drop", type=_probability, default=0.0, help="fault injection: P(a measurement frame is lost)")
    p.add_argument("--corrupt", type=_probability, default=0.0, help="fault injection: P(a measurement frame is corrupted)")
    p.add_argument("--corrupt-reply", type=_probability, default=0.0, help="fault injection: P(a reply is corrupted)")
    p.add_argument("--late", type=_probability, default=0.0, help="fault injection: P(a reply misses its deadline)")
    p.add_argument("--fault-seed", type=int, default=0, help="seed of the fault draws (default 0)")
    p.add_argument("--no-plots", action="store_true", help="no figures")
    p.add_argument("--no-replay", action="store_true", help="no replay.html")
    p.add_argument("--quiet", action="store_true", help="no summary on stdout")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except BadInput as exc:
        print_error(exc, prog=PROG)
        return EXIT_BAD_INPUT


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    from amv_codegen.pil import LinkFaults, PILLinkError, run_pil, write_pil_run
    from amv_codegen.runtime.model import GeneratedModelError, load_model
    from amv_codegen.sim.rundir import RunDirError, check_run_dir, new_run_dir
    from amv_codegen.spec.validate import SpecError

    if args.scenario is not None and not Path(args.scenario).is_file():
        raise BadInput(f"scenario {args.scenario!r}: no such file")
    if args.out is not None:
        try:
            check_run_dir(args.out)
        except RunDirError as exc:
            raise BadInput(f"--out: {exc}") from None
    try:
        model = load_model(args.model)
    except (FileNotFoundError, ValueError, GeneratedModelError) as exc:
        raise BadInput(f"--model {args.model!r}: {exc}") from None
    faults = LinkFaults(drop=args.drop, corrupt=args.corrupt, corrupt_reply=args.corrupt_reply,
                        late=args.late, seed=args.fault_seed)
    try:
        res = run_pil(args.scenario, model=model, duration=args.duration, faults=faults, timeout=args.timeout,
                      max_lost=args.max_lost)
    except SpecError as exc:
        raise BadInput(str(exc)) from None
    except PILLinkError as exc:
        print_error(f"pil link: {exc}", prog=PROG)
        return EXIT_FAILURE
    except RuntimeError as exc:  # the cross compiler missing, a build that failed
        print_error(exc, prog=PROG)
        return EXIT_FAILURE
    out = Path(args.out) if args.out is not None else new_run_dir(f"{res.scenario.name}-pil")
    try:
        write_pil_run(res, out, model=model, figures=not args.no_plots, replay=not args.no_replay)
    except (RunDirError, OSError) as exc:
        raise BadInput(f"--out {str(out)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    if not args.quiet:
        s = res.summary()["processor_in_the_loop"]
        t, b = s["timing"], s["budget"]
        print(f"processor-in-the-loop run of '{res.scenario.name}' on '{model.name}': {res.status}, "
              f"run directory {out}")
        print(f"  {s['step']} on the Cortex-M4F: {t['instructions_per_step_min']} .. {t['instructions_per_step_max']} "
              f"instructions per step (+-{t['resolution_instructions']:g}); {100 * b['load_max']:.1f} % of "
              f"{b['reference_mcu']} at {b['clock_hz'] / 1e6:g} MHz, {b['control_rate_hz']:g} Hz; "
              f"stack high-water {s['stack_high_water_bytes']} B")
        print(f"  link: {s['safe_command_periods']} of {s['periods']} periods flew the safe command "
              f"({', '.join(f'{k} {v}' for k, v in s['link_flag_periods'].items() if v) or 'no faults'})")
    return EXIT_OK if res.status == "ok" else EXIT_DIVERGED


if __name__ == "__main__":
    sys.exit(main())
