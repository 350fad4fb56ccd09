"""``python -m amv_codegen.sim``: see :mod:`amv_codegen.cli.sim`."""

import sys

from amv_codegen.cli.sim import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
