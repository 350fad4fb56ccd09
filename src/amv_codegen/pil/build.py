"""The processor-in-the-loop program cross-compiled for the Cortex-M4F (hard float) of ``mps2-an386``.

The sources: the model's firmware C (``generated/<model>/firmware/``, only the files its verified
MANIFEST lists, compiled with its packed API), the target program of this package
(``target/``: startup and vector table, linker script, CMSDK UART driver, ``pil_main.c``) and
``pil_config.h`` written from the contract (:func:`amv_codegen.pil.frame.config_header`).  The
ELF is built once per content in the shared build cache (:func:`amv_codegen.runtime.compiled.build_cached`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

from amv_codegen.contract import names
import amv_codegen.pil.frame as frame
from amv_codegen.runtime.compiled import build_cached, cache_dir
from amv_codegen.runtime.model import verified_manifest

__all__ = ["ARM_CC", "CM4_FLAGS", "TARGET_DIR", "build_program"]

ARM_CC = "arm-none-eabi-gcc"
#: Cortex-M4F, single-precision FPU, hard-float ABI (the firmware's float build)
CM4_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2", "-std=c99",
             "-Wall", "-Wextra", "-Wdouble-promotion", "-Werror", "-ffunction-sections", "-fdata-sections")
TARGET_DIR = Path(__file__).resolve().parent / "target"
TARGET_SOURCES = ("startup.c", "cmsdk_uart.c", "pil_main.c")


def build_program(model) -> Path:
    """The ELF of ``model``'s PIL program (cached by content); raises RuntimeError without the cross compiler.

    Raises
    ------
    GeneratedModelError
        The model directory fails its MANIFEST check.
    RuntimeError
        ``arm-none-eabi-gcc`` is missing or the build failed (its messages included).
    """
    if shutil.which(ARM_CC) is None:
        raise RuntimeError(f"{ARM_CC} not found: run `bash scripts/install-system-tools.sh` "
                           "(Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    manifest = verified_manifest(model.directory)
    fw = Path(model.directory) / "firmware"
    listed = sorted(Path(model.directory) / rel for rel in manifest["files"] if rel.startswith("firmware/"))
    srcs = [f for f in listed if f.suffix == ".c"]
    if not srcs:
        raise RuntimeError(f"{fw}: no firmware C; run `make firmware`")
    headers = [f for f in listed if f.suffix == ".h"]
    text = frame.config_header(model)
    # pil_config.h in a directory named by its content, so the flags (which name it) and the cache key stay stable
    cfg_dir = cache_dir() / f"{model.name}-pil-config-{hashlib.sha256(text.encode()).hexdigest()[:20]}"
    cfg = cfg_dir / "pil_config.h"
    if not (cfg.is_file() and cfg.read_text() == text):
        cfg_dir.mkdir(parents=True, exist_ok=True)
        tmp = cfg.with_name(f".pil_config.h.{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, cfg)
    flags = (*CM4_FLAGS, f"-D{names.macro_prefix(model.name)}PACKED_API", "-I", str(fw), "-I", str(TARGET_DIR),
             "-I", str(cfg_dir), "-nostartfiles", "-T", str(TARGET_DIR / "mps2_an386.ld"), "-Wl,--gc-sections")
    target = [TARGET_DIR / s for s in TARGET_SOURCES]
    return build_cached(ARM_CC, [*map(str, srcs), *map(str, target)], flags, tag=f"{model.name}-pil-cm4",
                        out_name="pil.elf", hash_files=[*headers, cfg, TARGET_DIR / "cmsdk_uart.h",
                                                        TARGET_DIR / "mps2_an386.ld"], what="the PIL program")
