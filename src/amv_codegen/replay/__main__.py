"""``python -m amv_codegen.replay``: see :mod:`amv_codegen.cli.replay`."""

import sys

from amv_codegen.cli.replay import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
