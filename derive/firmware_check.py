"""Build checks of ``generated/<model>/firmware/`` (used by ``make firmware`` and tests/test_firmware.py).

``python -m derive.firmware_check DIR``: compile every ``.c`` of DIR as C99 with
each host compiler found (gcc, clang), float and double, warnings as errors;
with ``arm-none-eabi-gcc`` also for the Cortex-M4F, checking that the float
objects call no soft-double routine (``__aeabi_d*``).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

#: math.h functions the firmware C may call; AMV_<NAME> maps them to the float or double one
#: (derive/closed_loop.py), so none of their double versions may appear in a float build.
FIRMWARE_MATH = ("sin", "cos", "tan", "sqrt", "fabs", "atan2", "asin", "acos", "fmod", "pow", "copysign",
                 "exp", "log", "floor", "ceil")

__all__ = ["FIRMWARE_MATH", "WARN_FLAGS", "ARM_FLAGS", "ARM_CC", "compile_objects", "undefined_symbols", "double_calls", "main"]

#: Host and target warning flags; the float build adds -Wdouble-promotion.
WARN_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Werror")
ARM_CC = "arm-none-eabi-gcc"
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2")


def scalar_flags(double: bool) -> tuple:
    return ("-DAMV_USE_DOUBLE",) if double else ("-Wdouble-promotion",)


def compile_objects(fw_dir: Path, out_dir: Path, *, cc: str, flags: tuple, sources=None) -> list[Path]:
    """Compile each source of ``fw_dir`` to ``out_dir/<stem>.o``; raises RuntimeError with the compiler output."""
    out_dir.mkdir(parents=True, exist_ok=True)
    objs = []
    for src in sources or sorted(Path(fw_dir).glob("*.c")):
        obj = out_dir / (src.stem + ".o")
        r = subprocess.run([cc, *flags, "-I", str(fw_dir), "-c", str(src), "-o", str(obj)], capture_output=True, text=True)
        if r.returncode != 0 or r.stderr.strip():
            raise RuntimeError(f"{cc} {' '.join(flags)} {src.name}:\n{r.stderr}")
        objs.append(obj)
    return objs


def undefined_symbols(objs, nm: str = "nm") -> set[str]:
    """Symbols the objects need from elsewhere (``nm -u``)."""
    r = subprocess.run([nm, "-u", *map(str, objs)], capture_output=True, text=True, check=True)
    out = set()
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[-2] == "U":
            out.add(parts[-1])
    return out


def double_calls(objs, nm: str = "arm-none-eabi-nm") -> list[str]:
    """ARM EABI soft-double helpers (``__aeabi_d*``, ``__aeabi_*2d``...) and double libm calls the objects use."""
    libm_double = set(FIRMWARE_MATH)
    bad = []
    for s in sorted(undefined_symbols(objs, nm)):
        if re.match(r"__aeabi_(d|[a-z0-9]*2d$)", s) or re.match(r"__(add|sub|mul|div|extendsf|truncdf|fix|float)\w*df", s) or s in libm_double:
            bad.append(s)
    return bad


def host_compilers() -> list[str]:
    return [c for c in ("gcc", "clang") if shutil.which(c)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m derive.firmware_check", description=__doc__.splitlines()[0])
    p.add_argument("dir", help="generated/<model>/firmware")
    args = p.parse_args(argv)
    fw = Path(args.dir)
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        for cc in host_compilers():
            for double in (False, True):
                try:
                    compile_objects(fw, Path(tmp) / cc / str(double), cc=cc, flags=(*WARN_FLAGS, "-O2", *scalar_flags(double)))
                    print(f"{cc} {'double' if double else 'float'}: ok")
                except RuntimeError as exc:
                    ok = False
                    print(exc)
        if shutil.which(ARM_CC):
            try:
                objs = compile_objects(fw, Path(tmp) / "arm", cc=ARM_CC, flags=(*WARN_FLAGS, *ARM_FLAGS, *scalar_flags(False)))
                bad = double_calls(objs)
                if bad:
                    ok = False
                    print(f"{ARM_CC} float: double-precision calls remain: {bad}")
                else:
                    print(f"{ARM_CC} float (Cortex-M4F): ok, no double-precision calls")
            except RuntimeError as exc:
                ok = False
                print(exc)
        else:
            print(f"{ARM_CC} not found: target build skipped")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
