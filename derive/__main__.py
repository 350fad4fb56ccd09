"""``python -m derive MODEL.toml [--out DIR]``: write DIR/<model name>/ (C, headers, .casadi, MANIFEST.json)."""

from __future__ import annotations

import argparse
import os
import sys
import time


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m derive",
        description=(
            "Derive the coupled quadrotor + arm model (eq. 1-9 of the paper) from a model file and "
            "generate C code, serialized CasADi functions and MANIFEST.json into OUT/<model name>/. "
            "Invalid model files are reported (file, field, value) with exit status 2 and nothing is written. "
            "OUT/<model name> is replaced only if it is absent, empty or a model derive wrote (its MANIFEST.json); "
            "anything else is refused with exit status 2."
        ),
    )
    p.add_argument("model", help="model TOML file: every section and key with unit, default and range is in "
                   "docs/model-file.md (example: src/amv_codegen/models/pelican_2dof.toml); or a URDF file "
                   "(ROBOT.urdf: its root link is the floating base, the movable joints to the end effector are q)")
    p.add_argument("--out", default="generated", help="output root; files go to OUT/<model name>/ (default: generated)")
    p.add_argument(
        "--parametric-inertia",
        action="store_true",
        help="make every inertial parameter (base and links) a function input 'inertial' instead of baking it in",
    )
    p.add_argument(
        "--no-payload",
        action="store_true",
        help="bake a zero payload into the dynamics (the 'payload' input is kept but ignored): the fully baked variant",
    )
    p.add_argument("--name", help="URDF only: the model name (default: the URDF robot name made an identifier)")
    p.add_argument("--end-effector", metavar="LINK", help="URDF only: the end-effector link, fixed frames included "
                   "(default: the one leaf of the chain)")
    p.add_argument("--lock", metavar="JOINT=VALUE", action="append", default=[],
                   help="URDF only: freeze JOINT at VALUE (rad or m) and merge its subtree (repeatable)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return p


#: import name -> distribution of the modules derive needs beyond the runtime (the ``derive`` extra).
EXTRA_MODULES = {"sympy": "sympy", "jinja2": "jinja2", "yourdfpy": "yourdfpy", "tomli_w": "tomli-w"}


def missing_extra() -> list[str]:
    """The distributions of the ``derive`` extra that are not installed (found without importing them)."""
    import importlib.util

    missing = []
    for mod, dist in EXTRA_MODULES.items():
        try:
            found = importlib.util.find_spec(mod) is not None
        except ImportError:  # an import hook that refuses the module counts as missing too
            found = False
        if not found:
            missing.append(dist)
    return missing


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    missing = missing_extra()
    if missing:  # one line naming the extra, not a ModuleNotFoundError traceback from deep inside derive
        print(f"error: amv-derive needs the optional dependencies of the 'derive' extra (missing: {', '.join(missing)}): "
              "pip install 'amv-codegen[derive]'", file=sys.stderr)
        return 1
    from amv_codegen.spec.config import config_from_spec
    from amv_codegen.spec.validate import SpecError

    from .urdf import load_source, parse_locks

    try:  # validate before anything else (the simulator sections too), so nothing is written on bad input
        lock = parse_locks(args.model, args.lock)
        config_from_spec(load_source(args.model, name=args.name, end_effector=args.end_effector, lock=lock)[0])
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # SymPy's internal set iteration depends on string hashing; fix it so output is byte-identical.
    if os.environ.get("PYTHONHASHSEED") != "0":
        env = dict(os.environ, PYTHONHASHSEED="0")
        argv = sys.argv[1:] if argv is None else list(argv)
        return __import__("subprocess").run([sys.executable, "-m", "derive", *argv], env=env).returncode

    from .pipeline import OutputError, derive_model

    log = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    try:
        if log:
            log(f"derive: {args.model}")
        target = derive_model(args.model, args.out, parametric_inertia=args.parametric_inertia, bake_zero_payload=args.no_payload, log=log,
                              name=args.name, end_effector=args.end_effector, lock=lock)
    except (SpecError, OutputError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system failed mid-write (disk full, permissions changed): the old model is kept
        print(f"error: writing {args.out}: {exc}", file=sys.stderr)
        return 2
    if log:
        log(f"wrote {target} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
