"""``python -m bench.firmware``: footprint and cost of the firmware controller on a Cortex-M4F.

Writes bench/results/firmware.json and bench/results/firmware.md (a section for
BENCHMARKS.md).  Needs arm-none-eabi-gcc (newlib) and qemu-system-arm.

* Flash / RAM: ``arm-none-eabi-size -A`` of the objects of generated/<model>/firmware/
  (float, ``-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -O2
  -ffunction-sections``), and of what the linker keeps of them in the test
  program (``--gc-sections``: the functions reachable from ctrl_step).
* Stack: ``-fstack-usage`` frames summed along the deepest path of the call graph
  (``-fcallgraph-info=su``) from ctrl_step; the libm functions it calls are not in
  that graph, so the stack is also measured on QEMU by painting 32 kB below main
  and finding the high-water mark after 10 s of the paper's scenario.
* Instructions per step: QEMU ``-singlestep -d exec,nochain`` logs one line per
  executed guest instruction; the lines between the marks step_begin() and
  step_end() around each ctrl_step call (tests/firmware/cm4/qemu_main.c) are the
  instructions of that step, libm included (exact retired-instruction counts;
  cycles on silicon are higher: FP divide/sqrt take 14 cycles, flash wait states).
* Closed loop across the boundary: the paper's 120 s scenario in the Python
  simulator (double plant, RK4) flown by the float firmware build through ctypes
  (:func:`amv_codegen.sim.firmware.run_with_firmware`), against the double C backend
  (``--no-closed-loop`` skips it: the Python loop takes about 2 minutes).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from derive import firmware_check as fc  # noqa: E402

OUT = ROOT / "bench" / "results"
TRACE_STEPS = 50
STACK_STEPS = 10001


def section_sizes(objs) -> dict:
    tot = defaultdict(int)
    for o in objs:
        r = subprocess.run(["arm-none-eabi-size", "-A", str(o)], capture_output=True, text=True, check=True)
        for line in r.stdout.splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
                name = parts[0]
                for key in (".text", ".rodata", ".data", ".bss"):
                    if name == key or name.startswith(key + "."):
                        tot[key] += int(parts[1])
    return dict(tot)


def _parse_ci(paths):
    nodes, edges = {}, defaultdict(set)
    for p in paths:
        text = Path(p).read_text()
        for m in re.finditer(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
            title, label = m.group(1), m.group(2)
            s = re.search(r"(\d+) bytes \((static|dynamic[^)]*)\)", label)
            if s:
                nodes[title] = int(s.group(1))
            else:
                nodes.setdefault(title, None)
        for m in re.finditer(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            edges[m.group(1)].add(m.group(2))
    return nodes, edges


def worst_stack(ci_paths, root: str) -> tuple[int, list, list]:
    """(bytes, path, functions without stack information) of the deepest call path from ``root``."""
    nodes, edges = _parse_ci(ci_paths)
    unknown = sorted({t.split(":")[-1] for t, v in nodes.items() if v is None})
    memo = {}

    def depth(t, seen=()):
        if t in memo:
            return memo[t]
        if t in seen:
            raise RuntimeError(f"recursion through {t}")
        own = nodes.get(t) or 0
        best, path = 0, []
        for c in edges.get(t, ()):
            d, pth = depth(c, seen + (t,))
            if d > best:
                best, path = d, pth
        memo[t] = (own + best, [t.split(":")[-1]] + path)
        return memo[t]

    total, path = depth(root)
    return total, path, unknown


def instructions_per_step(log: Path, by_function: dict | None = None) -> list[int]:
    """Instructions of each ctrl_step call in a QEMU ``-singlestep -d exec,nochain`` log (optionally per function)."""
    counts, inside, n = [], False, 0
    with open(log) as fh:
        for line in fh:
            if not line.startswith("Trace"):
                continue
            sym = line.rsplit("]", 1)[-1].strip()
            if sym == "step_begin":
                inside, n = True, 0
            elif sym == "step_end":
                if inside:
                    counts.append(n)
                inside = False
            elif inside:
                n += 1
                if by_function is not None:
                    by_function[sym] = by_function.get(sym, 0) + 1
    return counts


def main() -> int:
    import test_firmware as tf
    from amv_codegen.runtime.model import load_model

    model = load_model()
    fw = Path(model.directory) / "firmware"
    p = tf._prefix(model)
    res = {"model": model.name, "target": "Cortex-M4F (" + " ".join(fc.ARM_FLAGS) + "), float",
           "compiler": subprocess.run([fc.ARM_CC, "--version"], capture_output=True, text=True).stdout.splitlines()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        flags = (*fc.WARN_FLAGS, *fc.ARM_FLAGS, "-ffunction-sections", "-fdata-sections", "-fstack-usage",
                 "-fcallgraph-info=su")
        objs = fc.compile_objects(fw, tmp / "obj", cc=fc.ARM_CC, flags=flags)
        # -fcallgraph-info and -fstack-usage write beside the object only with -o; they go to the cwd otherwise
        ci = sorted((tmp / "obj").glob("*.ci")) or sorted(Path.cwd().glob("*.ci"))
        sizes_all = section_sizes(objs)
        sizes_ctrl = section_sizes([o for o in objs if o.stem == f"{p}controller"])
        res["objects"] = {"all": sizes_all, "controller_c_only": sizes_ctrl, "count": len(objs)}
        stack, path, unknown = worst_stack(ci, f"{p}ctrl_step")
        res["stack_static_bytes"] = stack
        res["stack_static_path"] = path
        res["stack_not_in_graph"] = unknown
        # QEMU: stack high-water mark over 10 s of the scenario, instruction counts over the first steps
        x_ed, chi, dchi, _ = tf.recorded_trajectory(model, STACK_STEPS)
        elf = tf.build_cm4_program(model, fw, tmp / "long", x_ed, chi, dchi)
        status, text, err = tf.run_qemu(elf)
        assert status == 0, err
        used = int(text.splitlines()[-2].split()[1], 16)
        res["stack_measured_bytes"] = used
        res["stack_measured_steps"] = STACK_STEPS
        nm = subprocess.run(["arm-none-eabi-nm", "-S", "--size-sort", str(elf)], capture_output=True, text=True).stdout
        linked = defaultdict(int)
        for line in nm.splitlines():
            parts = line.split()
            if len(parts) == 4:
                size, kind, name = int(parts[1], 16), parts[2].lower(), parts[3]
                group = "firmware" if name.startswith(p) else ("test program" if name in (
                    "main", "traj_meas", "Reset_Handler", "Default_Handler", "vectors", "semihost_call", "semihost_write0",
                    "semihost_exit", "step_begin", "step_end", "put_hex", "stack_here") else "libm/libc/libgcc")
                linked[f"{group} {'text' if kind in 'tw' else ('rodata' if kind == 'r' else 'data/bss')}"] += size
        res["linked_bytes"] = dict(sorted(linked.items()))
        elf_s = tf.build_cm4_program(model, fw, tmp / "short", x_ed, chi[:TRACE_STEPS], dchi[:TRACE_STEPS])
        log = tmp / "exec.log"
        status, _, err = tf.run_qemu(elf_s, "-singlestep", "-d", "exec,nochain", "-D", str(log))
        assert status == 0, err
        byf: dict = {}
        counts = instructions_per_step(log, byf)
        assert len(counts) == TRACE_STEPS, len(counts)
        top = sorted(byf.items(), key=lambda kv: -kv[1])[:12]
        res["instructions_by_function"] = {k.removeprefix(p): round(v / TRACE_STEPS) for k, v in top}
        res["instructions_per_step"] = {"steps": TRACE_STEPS, "min": min(counts), "mean": float(np.mean(counts)),
                                        "max": max(counts), "first": counts[0]}
        # sizeof of the caller-owned structs on the target
        src = tmp / "sizes.c"
        src.write_text(f'#include "{p}controller.h"\n' + "".join(
            f"unsigned char size_{t}[sizeof({p}{t})];\n" for t in ("params", "ctrl_state", "measurement", "target", "command")))
        so = fc.compile_objects(fw, tmp / "sizes", cc=fc.ARM_CC, flags=(*fc.ARM_FLAGS, "-fno-common"), sources=[src])
        nm = subprocess.run(["arm-none-eabi-nm", "-S", str(so[0])], capture_output=True, text=True, check=True).stdout
        res["struct_bytes"] = {ln.split()[3][5:]: int(ln.split()[1], 16) for ln in nm.splitlines() if len(ln.split()) == 4}
        res["qemu"] = subprocess.run(["qemu-system-arm", "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    if "--no-closed-loop" not in sys.argv:
        res["closed_loop"] = closed_loop(model)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "firmware.json").write_text(json.dumps(res, indent=2) + "\n")
    (OUT / "firmware.md").write_text(render_md(res))
    print((OUT / "firmware.md").read_text())
    return 0


def closed_loop(model) -> dict:
    import time

    from amv_codegen.sim.firmware import run_with_firmware
    from amv_codegen.sim import run

    rd = run(model=model)
    t0 = time.perf_counter()
    rf = run_with_firmware(model=model)
    wall = time.perf_counter() - t0
    ee = np.linalg.norm(rf.ee_pos - rd.ee_pos, axis=1)
    base = np.linalg.norm(rf.chi[:, :3] - rd.chi[:, :3], axis=1)
    return {"duration_s": float(rd.t[-1]), "status": rf.status, "ee_position_max_dev_m": float(ee.max()),
            "ee_position_max_dev_at_s": float(rd.t[int(np.argmax(ee))]), "base_position_max_dev_m": float(base.max()),
            "chi_max_abs_dev": float(np.abs(rf.chi - rd.chi).max()),
            "final_ee_error_m": {"float_firmware": float(rf.ee_pos_err_norm[-1]), "double_c": float(rd.ee_pos_err_norm[-1])},
            "wall_s": wall}


def render_md(r: dict) -> str:
    a, c, ips = r["objects"]["all"], r["objects"]["controller_c_only"], r["instructions_per_step"]
    lk = r["linked_bytes"]
    fw_text = lk.get("firmware text", 0)
    fw_ro = lk.get("firmware rodata", 0)
    lines = [
        "## Firmware: the controller on a Cortex-M4F",
        "",
        f"`generated/{r['model']}/firmware/` (controller + the kernels it calls, float), "
        f"`{r['compiler']}`, `{' '.join(fc.ARM_FLAGS)} -ffunction-sections`; run on `{r['qemu']}`, "
        "`-M mps2-an386`. Reproduce: `python -m bench.firmware` (tests: `tests/test_firmware.py`).",
        "",
        "| quantity | value | how |",
        "|---|---|---|",
        f"| flash `.text`, all firmware objects | {a.get('.text', 0):,} B (+ {a.get('.rodata', 0):,} B `.rodata`) | `arm-none-eabi-size -A` of the {r['objects'].get('count', '')} objects |",
        f"| flash `.text`, controller.c alone | {c.get('.text', 0):,} B | same |",
        f"| flash kept by the linker (reachable from `ctrl_step`) | {fw_text:,} B text + {fw_ro:,} B rodata; libm/libc/libgcc: {lk.get('libm/libc/libgcc text', 0):,} B | `--gc-sections`, `nm -S` of the test program |",
        f"| RAM `.data + .bss` | {a.get('.data', 0) + a.get('.bss', 0)} B | no global state; all memory is the caller's structs and the stack |",
        "| caller's structs | " + ", ".join(f"{k} {v} B" for k, v in r["struct_bytes"].items()) + " | `sizeof` on the target |",
        f"| worst-case stack of `ctrl_step` (static) | {r['stack_static_bytes']:,} B | `-fstack-usage` along the deepest `-fcallgraph-info` path: {' > '.join(r['stack_static_path'])}; without {', '.join(r['stack_not_in_graph'])} |",
        f"| stack measured | {r['stack_measured_bytes']:,} B | painted stack high-water mark on QEMU over {r['stack_measured_steps']:,} steps (incl. libm) |",
        f"| instructions per controller step | min {ips['min']:,}, mean {ips['mean']:,.0f}, max {ips['max']:,} | QEMU `-singlestep -d exec,nochain`, one log line per executed instruction between marks around `ctrl_step`, {ips['steps']} steps of the paper's scenario, libm included |",
        f"| at 168 MHz | {ips['max'] / 168e6 * 1e6:.0f} us per step at 1 instruction/cycle | the target was < 20,000 instructions (well under 1 ms) |",
        *([f"| closed loop, float firmware vs double, {r['closed_loop']['duration_s']:.0f} s | "
            f"EE position within {r['closed_loop']['ee_position_max_dev_m'] * 1e3:.2g} mm "
            f"(max at t = {r['closed_loop']['ee_position_max_dev_at_s']:.1f} s), base within "
            f"{r['closed_loop']['base_position_max_dev_m'] * 1e3:.2g} mm | Python simulator (double plant, RK4, 1 ms) "
            "flown by the float build through ctypes (`amv_codegen.sim.firmware.run_with_firmware`) vs the double C backend |"]
          if "closed_loop" in r else []),
        "",
        "Instructions per step by function (mean over the traced steps; `amv_<model>_` dropped): "
        + ", ".join(f"{k} {v:,}" for k, v in r.get("instructions_by_function", {}).items()) + ".",
        "",
        "The float objects call no soft-double routine (`__aeabi_d*`), and neither does the linked test program with",
        "newlib's `sinf`/`cosf`/`sqrtf`... (checked in `tests/test_firmware.py`).",
        "",
        "Instruction counts are retired instructions, not cycles: on silicon single-precision divide and square root take",
        "14 cycles, loads from flash add wait states (run the kernels from RAM/CCM or enable the ART cache).",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
