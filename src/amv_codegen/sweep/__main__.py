"""``python -m amv_codegen.sweep SPEC.toml --out DIR``: see :mod:`amv_codegen.cli.sweep`."""

import sys

from amv_codegen.cli.sweep import main

if __name__ == "__main__":  # the guard also keeps Dask's spawned worker processes from starting a sweep
    sys.exit(main())
