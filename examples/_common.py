"""Shared set-up of the example scripts: the output directory, the quick mode and the numbers they report.

Every example takes ``--out DIR`` (default ``runs/examples/<name>/`` under the current
directory, never inside the package) and ``--quick`` (or ``AMV_EXAMPLES_QUICK=1``): shorter
runs for the test suite. It writes its figures into DIR and ``numbers.json``, the figures
the tutorial quotes (``tests/test_docs.py`` compares the page's numbers with them).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def setup(name: str, description: str) -> tuple[Path, bool]:
    """Parse ``--out`` and ``--quick``; the output directory (created) and whether to run short."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", type=Path, default=Path("runs") / "examples" / name, help="output directory")
    p.add_argument("--quick", action="store_true", default=os.environ.get("AMV_EXAMPLES_QUICK") == "1",
                   help="short runs (the test suite's mode; also AMV_EXAMPLES_QUICK=1)")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    import matplotlib

    matplotlib.use("Agg")  # figures go to files, never to a window
    return args.out, args.quick


def report(out: Path, numbers: dict, *, quick: bool) -> None:
    """Write ``numbers.json`` (with the mode) and print the numbers."""
    (out / "numbers.json").write_text(json.dumps({"quick": quick, **numbers}, indent=2) + "\n")
    for k, v in numbers.items():
        print(f"{k}: {v}")
    print(f"figures and numbers.json in {out}")
