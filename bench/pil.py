"""``python -m bench.pil``: processor-in-the-loop runs of the paper's scenario on both plants.

For pelican_2dof (ideal wrench) and pelican_2dof_quadx (rotors, the firmware's ctrl_step_rotors
thrusts in the plant): the PIL run (the float firmware on the emulated Cortex-M4F) against the host
run of the same float firmware (``run_with_firmware``) and the double-precision simulator (C backend),
the EE deviations, the instructions per step measured on the target (SysTick under -icount) and the
painted-stack high-water mark.  Writes bench/results/pil.json and pil.md (folded into BENCHMARKS.md).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results"
MODELS = ("pelican_2dof", "pelican_2dof_quadx")


def measure(name: str, duration: float) -> dict:
    from amv_codegen.pil import run_pil
    from amv_codegen.pil.run import pil_summary
    from amv_codegen.runtime.model import default_model_dir, load_model
    from amv_codegen.sim import run
    from amv_codegen.sim.firmware import run_with_firmware

    model = load_model(default_model_dir().parent / name)
    rotors = bool(getattr(model, "rotor_count", 0))
    t0 = time.perf_counter()
    rp = run_pil(model=model, duration=duration)
    wall = time.perf_counter() - t0
    rf = run_with_firmware(model=model, duration=duration, rotor_outputs=rotors)
    rc = run(model=model, duration=duration)
    s = pil_summary(rp)
    return {"model": name, "duration_s": duration, "status": rp.status, "rows": int(rp.t.size),
            "ee_dev_vs_host_firmware_m": float(np.linalg.norm(rp.ee_pos - rf.ee_pos, axis=1).max()),
            "ee_dev_vs_double_sim_m": float(np.linalg.norm(rp.ee_pos - rc.ee_pos, axis=1).max()),
            "final_ee_err_m": float(np.linalg.norm(rp.ee_pos_err[-1])),
            "instructions_per_step": s["timing"], "budget": s["budget"],
            "stack_high_water_bytes": s["stack_high_water_bytes"], "wall_s": wall,
            "wall_ms_per_period": 1e3 * s["wall_s_per_period_mean"]}


def render_md(results: list) -> str:
    r0 = results[0]
    lines = [f"The paper's scenario for {r0['duration_s']:g} s at 1 kHz: the float firmware on the emulated Cortex-M4F "
             "(`qemu-system-arm -M mps2-an386`, `-icount shift=0`) in lockstep with the double plant over UART0 "
             "(docs/pil.md), against the host build of the same float firmware in the same plant loop "
             "(`run_with_firmware`; with rotors, `rotor_outputs=True`) and the double-precision simulator (C backend). "
             "Instructions per step: SysTick ticks on the target x 40 (resolution 40; QEMU 7.2 has no DWT cycle counter), "
             "every period of the run. Load: max instructions / 168,000 cycles (STM32F407 at 168 MHz, 1 kHz), "
             "CPI 1 (a lower bound). Stack: painted-stack high-water mark over the whole run. Wall time per period: "
             "the UART round trip (the emulated UART has no FIFO: one byte per emulator main-loop iteration) on this "
             "shared 2-core machine.", "",
             "| model | step | EE dev. vs host float firmware | EE dev. vs double simulator | instructions/step (min / mean / max) "
             "| load at 168 MHz, 1 kHz | stack high-water | wall per period |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        t = r["instructions_per_step"]
        lines.append(f"| {r['model']} ({r['duration_s']:g} s) | {'ctrl_step_rotors' if 'quadx' in r['model'] else 'ctrl_step'} "
                     f"| {r['ee_dev_vs_host_firmware_m']:.2g} m | {r['ee_dev_vs_double_sim_m']:.2g} m "
                     f"| {t['instructions_per_step_min']} / {t['instructions_per_step_mean']:.0f} / {t['instructions_per_step_max']} "
                     f"| {100 * r['budget']['load_max']:.1f} % | {r['stack_high_water_bytes']} B | {r['wall_ms_per_period']:.1f} ms |")
    return "\n".join(lines) + "\n"


def main() -> int:
    """``python -m bench.pil [DURATION]`` (default 20 s); ``--render``: pil.md again from pil.json."""
    if sys.argv[1:] == ["--render"]:
        results = json.loads((OUT / "pil.json").read_text())
    else:
        duration = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
        results = [measure(m, duration) for m in MODELS]
        OUT.mkdir(parents=True, exist_ok=True)
        (OUT / "pil.json").write_text(json.dumps(results, indent=2) + "\n")
    (OUT / "pil.md").write_text(render_md(results))
    print(render_md(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
