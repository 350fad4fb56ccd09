"""``python -m amv_codegen.sim``: see :mod:`amv_codegen.sim.cli`."""

import sys

from .cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
