"""``amv-feasibility`` (``python -m amv_codegen.cli.feasibility``): which rotor failures a vehicle can hover through.

The analysis is :mod:`amv_codegen.analysis.feasibility`: the hover wrench with the true centre of mass
and the thrust-margin linear programme, with and without the yaw moment, for no failure, every single
and (``--max-failures 2``, the default) every double rotor failure.  The table (Markdown) goes to
stdout, or to ``--out FILE``; ``--json FILE`` writes the numbers.

Exit status (:mod:`amv_codegen.cli.common`): 0 analysed (whatever the verdicts), 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence

from amv_codegen.cli.common import EXIT_BAD_INPUT, EXIT_OK, BadInput, Parser, parse_command_line, print_error

__all__ = ["PROG", "main", "build_parser"]

PROG = "python -m amv_codegen.cli.feasibility"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``amv-feasibility``."""
    p = Parser(prog=PROG, description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", metavar="DIR", required=True, help="generated model directory with [[rotor]] tables")
    p.add_argument("--q", type=float, nargs="+", metavar="Q",
                   help="the arm's joint coordinates (rad or m); default the model's scenario q0 (zeros)")
    p.add_argument("--max-failures", type=int, default=2, choices=(1, 2), help="single (1) or single and double (2)")
    p.add_argument("--out", metavar="FILE", help="write the Markdown table here instead of stdout")
    p.add_argument("--json", metavar="FILE", help="also write the margins as JSON")
    return p


def _margin_json(m) -> dict:
    return {"s_N": None if m.s == -math.inf else m.s, "feasible": m.feasible,
            "thrusts_N": None if m.thrusts is None else m.thrusts.tolist()}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; the exit status."""
    parser = build_parser()
    args, status = parse_command_line(parser, argv)
    if args is None:
        return status
    from amv_codegen.analysis.feasibility import failure_table, format_table, hover_wrench, vehicle_com
    from amv_codegen.runtime.model import load_model
    from amv_codegen.spec.config import ConfigError, config_from_spec

    try:
        try:
            model = load_model(args.model)
        except (FileNotFoundError, NotADirectoryError, ValueError, KeyError, OSError) as exc:
            raise BadInput(f"--model {args.model}: {exc}") from None
        if not model.rotor_count:
            raise BadInput(f"--model {args.model}: the model has no [[rotor]] tables (nothing to fail)")
        q = args.q
        if q is None:
            try:
                q0 = config_from_spec(model.spec).scenario.q0
            except ConfigError as exc:
                raise BadInput(str(exc)) from None
            q = list(q0) if q0 is not None else None
        elif len(q) != model.n_joints or not all(math.isfinite(v) for v in q):
            raise BadInput(f"--q {' '.join(map(str, q))}: expected {model.n_joints} finite joint coordinates")
        for name in ("out", "json"):
            path = getattr(args, name)
            if path is not None and Path(path).is_dir():
                raise BadInput(f"--{name} {path!r}: is a directory")
    except BadInput as exc:
        print_error(exc)
        return EXIT_BAD_INPUT
    cases = failure_table(model, q, max_failures=args.max_failures)
    com, wrench = vehicle_com(model, q), hover_wrench(model, q)
    text = format_table(cases, model_name=model.name, com=com, wrench=wrench)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
    if args.json:
        doc = {"model": model.name, "q": None if q is None else list(q), "com_m": com.tolist(), "hover_wrench": wrench.tolist(),
               "cases": [{"lost": list(c.lost), "verdict": c.verdict, "with_yaw": _margin_json(c.with_yaw),
                          "without_yaw": _margin_json(c.without_yaw)} for c in cases]}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
